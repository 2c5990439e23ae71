"""``feedd eval NAME``: plan the runs, run them in parallel, write the page."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from feedd.errors import BadInput
from feedd.eval.registry import EvalOptions, Evaluation, RunKwargs, RunResult, evaluations, get_evaluation
from feedd.eval.report import Checkpoint, saved_runs, write_report
from feedd.eval.runner import run_plan

DEFAULT_OUT = Path("docs/results")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("name", nargs="?", help="which evaluation; none: list them")
    parser.add_argument("--runs", type=int, default=None, help="runs (each evaluation says what a run is)")
    parser.add_argument("--seed", type=int, default=1, help="first seed; run i uses seed + i")
    parser.add_argument(
        "--out", type=Path, default=DEFAULT_OUT, help="folder for NAME.md, NAME.png, NAME.json"
    )
    parser.add_argument("--workers", type=int, default=2, help="worker processes (0: in this process)")
    parser.add_argument("--ray", default=None, help="a Ray cluster's address (or FEEDD_RAY_ADDRESS)")
    parser.add_argument(
        "--resume",
        action="store_true",
        help="keep the runs of the same plan already in OUT/NAME.partial.jsonl (each run is written there "
        "as it ends) and make only the rest",
    )
    parser.add_argument(
        "--report-only",
        action="store_true",
        help="make no runs: write NAME.md and NAME.png again from the runs in OUT/NAME.json (the same "
        "--runs and --seed), e.g. after the report's code changed",
    )


def _run_with_checkpoint(
    evaluation: Evaluation, plan: list[RunKwargs], options: EvalOptions, checkpoint: Checkpoint, resume: bool
) -> list[RunResult]:
    kept = checkpoint.start(resume)
    todo = [i for i in range(len(plan)) if i not in kept]
    if kept:
        print(f"feedd eval: {len(kept)} of {len(plan)} runs kept from {checkpoint.path}", file=sys.stderr)
    fresh = run_plan(
        evaluation.run,
        [plan[i] for i in todo],
        options.workers,
        options.ray_address,
        evaluation.name,
        on_result=lambda j, result: checkpoint.add(todo[j], result),
    )
    kept.update(zip(todo, fresh, strict=True))
    return [kept[i] for i in range(len(plan))]


def run_eval(args: argparse.Namespace) -> int:
    if not args.name:
        for name, e in sorted(evaluations().items()):
            print(f"{name:16s} {e.title} ({e.source}; default --runs {e.default_runs})")
        return 0
    try:
        evaluation = get_evaluation(args.name)
        options = EvalOptions(
            runs=evaluation.default_runs if args.runs is None else args.runs,
            seed=args.seed,
            out=args.out,
            workers=args.workers,
            ray_address=args.ray,
        )
        plan = evaluation.plan(options)
        checkpoint = Checkpoint(evaluation, options, plan)
        if args.report_only:
            results = saved_runs(evaluation, options, plan)
        else:
            results = _run_with_checkpoint(evaluation, plan, options, checkpoint, resume=args.resume)
        paths = write_report(evaluation, options, plan, results, evaluation.report(options, plan, results))
        if not args.report_only:
            checkpoint.remove()  # the page and NAME.json hold them now
    except BadInput as err:
        print(f"feedd eval: {err.message}", file=sys.stderr)
        return 2
    for path in paths:
        print(path)
    return 0
