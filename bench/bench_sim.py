"""Benchmark of the PyBullet sim: ``python bench/bench_sim.py``. Prints figures, asserts nothing.

- physics step (240 Hz) with the food in the bowl, resting (asleep) and while the spoon scoops (awake)
- scene (RGB-D) and spoon (RGB) render times at their default sizes
- real-time factor of Clock.advance() at the default camera rates, idle and while scooping
- how long the event loop is held up by the physics thread (PyBullet keeps the GIL during a call)
"""

from __future__ import annotations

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
from sim.record_scoop_demo import bowl_scoop_point
from sim.scoop_demo import replay_demo

TICK = 0.02  # s, a 50 Hz control ticker


def _ms(values: list[float]) -> str:
    if not values:
        return "n/a"
    arr = np.array(values) * 1000
    return f"median {np.median(arr):6.2f} ms  p90 {np.percentile(arr, 90):6.2f} ms  (n={len(arr)})"


async def _loop_stalls(stop: asyncio.Event, gaps: list[float]) -> None:
    """Wake every millisecond; the lateness of each wake-up is how long the loop was held."""
    while not stop.is_set():
        before = time.perf_counter()
        await asyncio.sleep(0.001)
        gaps.append(time.perf_counter() - before - 0.001)


async def main() -> None:
    driver = await create_driver(DriverOptions(seed=0))
    engine = sim_handle(driver).engine
    await driver.arm.enable()
    await engine.run(operations.start_cost)

    # Idle: arm at home, grains resting, cameras at their default rates.
    seconds = 5.0
    started = time.perf_counter()
    for _ in range(round(seconds / TICK)):
        await driver.clock.advance(TICK)
    idle_wall = time.perf_counter() - started
    idle = await engine.run(operations.take_cost)
    idle_physics, idle_renders = idle.physics, idle.renders

    # Scooping: the recorded demo at 1/5 speed (the grains are awake while the spoon is in them).
    stop, gaps = asyncio.Event(), list[float]()
    watcher = asyncio.create_task(_loop_stalls(stop, gaps))
    scoop_point = await bowl_scoop_point(engine)
    sim_before, started = driver.clock.now(), time.perf_counter()
    await replay_demo(driver, load_scoop_demo(), scoop_point, slowdown=5.0, tick=TICK)
    scoop_wall, scoop_sim = time.perf_counter() - started, driver.clock.now() - sim_before
    stop.set()
    await watcher
    cost = await engine.run(operations.take_cost)
    grams = driver.truth.grams_on_spoon() if driver.truth is not None else float("nan")
    await driver.close()

    # Real time (a person watching): the physics thread sleeps between substeps, so the loop waits less.
    realtime = await create_driver(DriverOptions(seed=0, realtime=True))
    stop, realtime_gaps = asyncio.Event(), list[float]()
    watcher = asyncio.create_task(_loop_stalls(stop, realtime_gaps))
    for _ in range(round(3.0 / TICK)):
        await realtime.clock.advance(TICK)
    stop.set()
    await watcher
    await realtime.close()

    print("feedd sim benchmark (PyBullet DIRECT, TinyRenderer, 240 Hz physics, 50 Hz ticker)")
    print(f"  physics step, food resting   {_ms(idle_physics)}")
    print(f"  physics step, while scooping {_ms(cost.physics)}")
    for name in ("scene", "spoon"):
        frames = idle_renders.get(name, []) + cost.renders.get(name, [])
        print(f"  render {name:5s}                 {_ms(frames)}")
    for label, sim_s, wall_s in (("idle", seconds, idle_wall), ("scooping", scoop_sim, scoop_wall)):
        print(
            f"  real-time factor, {label:10s} {sim_s / wall_s:5.2f}x  ({sim_s:.1f} s sim in {wall_s:.2f} s)"
        )
    print(f"  scooped at 1/5 speed          {grams:.2f} g of rice")
    for label, samples in (("fast mode, scooping", gaps), ("real time, idle", realtime_gaps)):
        late = sorted(samples)
        print(
            f"  event loop held up, {label:19s} median {statistics.median(late) * 1000:.2f} ms  "
            f"p99 {late[int(0.99 * (len(late) - 1))] * 1000:.1f} ms  max {late[-1] * 1000:.1f} ms"
        )


if __name__ == "__main__":
    asyncio.run(main())
