"""``feedd demo --flow drink --runs N --seed S``: N runs, each from a reset (a fresh world seeded S + i),
and the summary's contract keys. The drink itself is the sim test's (tests/test_drink_sim.py); here a
run is replaced, to check the bookkeeping of many."""

from __future__ import annotations

import argparse
from typing import Any

import pytest

from feedd.config import Config, load_config
from feedd.demos import drink as demo


async def test_runs_are_seeded_one_after_another_and_a_failed_run_does_not_stop_the_rest(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    seen: list[tuple[int, int]] = []

    async def one_run(config: Config, run_index: int) -> dict[str, Any]:
        seed = config.driver.seed
        seen.append((run_index, seed))
        ok = seed != 22  # the third run faults
        return {
            "sips": 1 if ok else 0,
            "ml": 12.0 if ok else 0.0,
            "spilled_ml": 3.0 if ok else 0.0,
            "duration_s": 100.0 + seed,
            "ok": ok,
            "stopped": None if ok else "fault: the driver stopped the arm",
            "seed": seed,
            "wall_s": 1.0,
        }

    monkeypatch.setattr(demo, "_one_run", one_run)
    config = load_config(overrides={"driver": {"seed": 20}})
    summary = await demo.run(config, argparse.Namespace(runs=4))
    assert seen == [(1, 20), (2, 21), (3, 22), (4, 23)], "run i is a fresh world seeded S + i"
    assert summary["runs"] == 4 and summary["succeeded"] == 3 and summary["seeds"] == [20, 21, 22, 23]
    assert [set(r) >= {"sips", "ml", "spilled_ml", "duration_s"} for r in summary["per_run"]] == [True] * 4
    assert summary["median_duration_s"] == 121.0, "over the runs that succeeded"
    assert not demo.succeeded(summary)
    assert config.driver.seed == 20, "the caller's config is not changed"


def test_an_object_the_arm_moved_more_than_a_centimetre_is_reported_knocked() -> None:
    import numpy as np

    before = {"bottle#0": np.array([0.20, -0.57, 0.08]), "apple#1": np.array([0.02, -0.43, 0.04])}
    after = {"bottle#0": np.array([0.31, -0.62, 0.03]), "apple#1": np.array([0.024, -0.43, 0.04])}
    knocked = demo._knocked(before, after)
    assert list(knocked) == ["bottle"] and knocked["bottle"] == pytest.approx(131.2, abs=0.5)
    assert demo._knocked(before, before) == {}
