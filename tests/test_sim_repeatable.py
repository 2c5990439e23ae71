"""Fast (lockstep) mode is repeatable: the same seed and config give the same meal, bit for bit,
whatever the machine's load (issue 10). The second meal runs while two processes burn both cores."""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pytest

from feedd.cli import run_demo
from feedd.config import Config
from tests.test_meal_sim import FAST_MEAL, FAST_SIM, sim_config

pytestmark = pytest.mark.sim


@contextmanager
def cores_busy(count: int = 2) -> Iterator[None]:
    # At nice 10: they take every idle moment of both cores, which is what shifts a thread's speed
    # against the loop's; at nice 0 they starve the loop itself past the driver's 1 s watchdog (wall
    # time), a fault that is right on a loaded machine and not what this test is about.
    burners = [
        subprocess.Popen(["nice", "-n", "10", sys.executable, "-c", "while True: pass"]) for _ in range(count)
    ]
    try:
        yield
    finally:
        for burner in burners:
            burner.kill()
            burner.wait()


def _meal_facts(summary: dict[str, Any]) -> dict[str, Any]:
    """Everything a meal did in sim time; wall time and the log's path differ by design."""
    return {k: v for k, v in summary.items() if k not in ("wall_time_s", "real_time_factor", "meal_log")} | {
        "control_tick_median_ms": None
    }


def _config(data_dir: Path) -> Config:
    # Peanuts: the fewest grains, the quickest meal. The watchdog is not what this test is about (it has
    # its own tests): with both cores burning, a 0.5 s silence of the loop is no fault of the sim.
    return sim_config(data_dir, settings={**FAST_SIM, "food": "peanuts"}, meal=FAST_MEAL, watchdog_s=1.0)


@pytest.mark.timeout(900)
async def test_the_same_seed_gives_the_same_meal_under_load(tmp_path: Path) -> None:
    # One bite each (scoop, check, deliver, bite, return): the start race this test found came in the
    # first tick, and a second bite doubled its time in CI without a path the first does not take.
    quiet = await run_demo(_config(tmp_path / "quiet"), 1)
    with cores_busy():
        loaded = await run_demo(_config(tmp_path / "loaded"), 1)
    assert quiet["bites"] == 1 and quiet["scoops"] >= 1
    assert _meal_facts(quiet) == _meal_facts(loaded)
