"""Freezing the grains far from the spoon (sim/food.py), measured against simulating every grain:
``python bench/bench_freeze.py [--runs N] [--seed S] [--food rice|peanuts]``. Prints figures, asserts
nothing.

Each run scoops once, with the recorded demo at 1/5 speed, at a random point near the bowl's centre
of a freshly settled pile (seed S, S+1, ...), in two worlds side by side that differ only in
``freeze_far_grains``; both share the machine's load, so the ratio of their costs is fair. What a
scoop carries must not move: the paired grams on the spoon are printed with their differences.
"""

from __future__ import annotations

import argparse
import asyncio
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from feedd.drivers.protocol import DriverOptions
from feedd.motion.scoop import load_scoop_demo
from sim import operations
from sim.driver import create_driver, sim_handle
from sim.record_scoop_demo import CAMERAS_OFF, bowl_scoop_point
from sim.scoop_demo import replay_demo
from sim.world import BOWL_CENTRE

TICK = 0.02


async def scoop(seed: int, food: str, xy: np.ndarray, freeze: bool) -> tuple[float, float, float]:
    """(grams on the spoon, median physics step in ms, wall s) of one scoop at ``xy``."""
    settings = {**CAMERAS_OFF, "food": food, "freeze_far_grains": freeze}
    driver = await create_driver(DriverOptions(seed=seed, settings=settings))
    try:
        engine = sim_handle(driver).engine
        await driver.arm.enable()
        point = await bowl_scoop_point(engine, xy)
        await engine.run(operations.start_cost)
        started = time.perf_counter()
        await replay_demo(driver, load_scoop_demo(), point, slowdown=5.0, tick=TICK)
        wall = time.perf_counter() - started
        cost = await engine.run(operations.take_cost)
        truth = driver.truth
        grams = truth.grams_on_spoon() if truth is not None else float("nan")
        return grams, statistics.median(cost.physics) * 1000, wall
    finally:
        await driver.close()


async def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=8)
    parser.add_argument("--seed", type=int, default=900)
    parser.add_argument("--food", choices=("rice", "peanuts"), default="rice")
    args = parser.parse_args()
    rows = []
    for k in range(args.runs):
        seed = args.seed + k
        xy = BOWL_CENTRE[:2] + np.random.default_rng(seed).uniform(-0.015, 0.015, size=2)
        off, on = await asyncio.gather(scoop(seed, args.food, xy, False), scoop(seed, args.food, xy, True))
        rows.append((seed, off, on))
        print(
            f"seed {seed}: every grain {off[0]:5.2f} g, step {off[1]:5.2f} ms, {off[2]:5.1f} s | "
            f"far grains frozen {on[0]:5.2f} g, step {on[1]:5.2f} ms, {on[2]:5.1f} s",
            flush=True,
        )
    grams_off = np.array([r[1][0] for r in rows])
    grams_on = np.array([r[2][0] for r in rows])
    step_ratio = [r[1][1] / r[2][1] for r in rows]
    wall_ratio = [r[1][2] / r[2][2] for r in rows]
    last = args.seed + args.runs - 1
    print(f"\n{args.food}, {args.runs} scoops (seeds {args.seed}-{last}), the demo at 1/5 speed")
    print(
        f"  grams on the spoon, every grain:      median {np.median(grams_off):.2f}  "
        f"mean {grams_off.mean():.2f}  sd {grams_off.std(ddof=1):.2f}"
    )
    print(
        f"  grams on the spoon, far grains frozen: median {np.median(grams_on):.2f}  "
        f"mean {grams_on.mean():.2f}  sd {grams_on.std(ddof=1):.2f}"
    )
    diff = grams_on - grams_off
    print(f"  paired difference (frozen - every):   mean {diff.mean():+.2f} g  sd {diff.std(ddof=1):.2f}")
    print(
        f"  physics step while scooping, every / frozen: median ratio {statistics.median(step_ratio):.2f}x;"
        f"  scoop wall time ratio {statistics.median(wall_ratio):.2f}x"
    )


if __name__ == "__main__":
    asyncio.run(main())
