"""Runs an evaluation's runs in parallel worker processes (or on Ray), with a progress bar.

The sim starts its physics process by the forkserver start method; the workers use the same, so a
worker imports the evaluation's module by name (``Evaluation.run`` is module-level) and never
inherits the parent's state. Ray is imported only when an address is given (``--ray`` or
FEEDD_RAY_ADDRESS): one machine never needs it.
"""

from __future__ import annotations

import multiprocessing
import os
from collections.abc import Callable
from concurrent.futures import Future, ProcessPoolExecutor, as_completed
from typing import Any

from feedd.errors import BadInput
from feedd.eval.registry import RunKwargs, RunResult

RAY_ADDRESS_VARIABLE = "FEEDD_RAY_ADDRESS"


def _bar(total: int, desc: str) -> Any:
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="run", dynamic_ncols=True)


OnResult = Callable[[int, RunResult], None]


def _ignore(_index: int, _result: RunResult) -> None:
    return None


def run_local(
    run: Callable[..., RunResult],
    plan: list[RunKwargs],
    workers: int,
    desc: str = "runs",
    on_result: OnResult = _ignore,
) -> list[RunResult]:
    """Each run in a worker process (at most ``workers`` at once); 0 workers: in this process, one
    after the other (for debugging). Results in the order of ``plan``; ``on_result(i, result)`` as
    each one ends (the checkpoint)."""
    results: list[RunResult | None] = [None] * len(plan)
    with _bar(len(plan), desc) as bar:
        if workers == 0:
            for i, kwargs in enumerate(plan):
                results[i] = result = run(**kwargs)
                on_result(i, result)
                bar.update(1)
        elif plan:
            context = multiprocessing.get_context("forkserver")
            with ProcessPoolExecutor(max_workers=min(workers, len(plan)), mp_context=context) as pool:
                futures: dict[Future[RunResult], int] = {
                    pool.submit(run, **kw): i for i, kw in enumerate(plan)
                }
                for future in as_completed(futures):
                    i = futures[future]
                    results[i] = result = future.result()
                    on_result(i, result)
                    bar.update(1)
    return [r for r in results if r is not None]


def run_ray(
    run: Callable[..., RunResult],
    plan: list[RunKwargs],
    address: str,
    desc: str = "runs",
    on_result: OnResult = _ignore,
) -> list[RunResult]:
    """The same runs as Ray tasks on the cluster at ``address`` (``pip install 'feedd[ray]'``); every
    node needs feedd installed, as the workers import the evaluation by name."""
    try:
        import ray
    except ImportError:
        raise BadInput(f"--ray {address}: Ray is not installed (pip install 'feedd[ray]')") from None
    ray.init(address=address, ignore_reinit_error=True)
    remote = ray.remote(run)
    pending = {remote.remote(**kw): i for i, kw in enumerate(plan)}
    results: list[RunResult | None] = [None] * len(plan)
    with _bar(len(plan), desc) as bar:
        waiting = list(pending)
        while waiting:
            done, waiting = ray.wait(waiting, num_returns=1)
            for ref in done:
                results[pending[ref]] = result = ray.get(ref)
                on_result(pending[ref], result)
                bar.update(1)
    return [r for r in results if r is not None]


def ray_address(explicit: str | None) -> str | None:
    return explicit or os.environ.get(RAY_ADDRESS_VARIABLE) or None


def run_plan(
    run: Callable[..., RunResult],
    plan: list[RunKwargs],
    workers: int,
    address: str | None = None,
    desc: str = "runs",
    on_result: OnResult = _ignore,
) -> list[RunResult]:
    address = ray_address(address)
    if address:
        return run_ray(run, plan, address, desc, on_result)
    return run_local(run, plan, workers, desc, on_result)
