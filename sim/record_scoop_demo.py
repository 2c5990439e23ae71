"""Record the demonstrated scoop in the sim: ``python -m sim.record_scoop_demo [--out PATH]``.

A scripted demonstration: the spoon is moved with IK through the keyframes of sim/scoop_demo.py
(above the bowl, tip down into the grains, drag, rotate back to level, lift) at demonstration
speed, and the tool pose the arm actually reached is recorded at 50 Hz, relative to the scoop point
on the food surface at the bowl's centre. Cameras are off: only the arm and the food matter here.
"""

from __future__ import annotations

import argparse
import asyncio
import math
from pathlib import Path

import numpy as np

from feedd.drivers.protocol import DriverOptions, FloatArray
from feedd.motion.rotations import matrix_to_quat
from feedd.motion.scoop import DEFAULT_DEMO_PATH, DEMO_FRAME, ScoopDemo
from sim import operations, world
from sim.driver import create_driver, sim_handle
from sim.engine import SimEngine
from sim.ik import solve_pose
from sim.scoop_demo import DEMO_RATE_HZ, KEYFRAMES, keyframe_pose, move_to_pose

CAMERAS_OFF = {"scene_camera": {"rate_hz": 0.0}, "spoon_camera": {"rate_hz": 0.0}}


async def bowl_scoop_point(engine: SimEngine, xy: FloatArray | None = None) -> FloatArray:
    """The scoop point on the food surface above ``xy`` (default: the bowl's centre)."""
    where = world.BOWL_CENTRE[:2] if xy is None else np.asarray(xy, dtype=float)
    height = await engine.run(operations.surface_height, where)
    return np.array([where[0], where[1], height])


async def record(seed: int = 0) -> tuple[ScoopDemo, float]:
    """Run the demonstration; returns the recording and the grams it scooped (at full speed)."""
    driver = await create_driver(DriverOptions(seed=seed, settings=CAMERAS_OFF))
    try:
        engine = sim_handle(driver).engine
        await driver.arm.enable()
        scoop_point = await bowl_scoop_point(engine)
        tick = 1.0 / DEMO_RATE_HZ
        start = keyframe_pose(KEYFRAMES, 0.0)
        start[:3, 3] += scoop_point
        q = await move_to_pose(driver, start, duration=2.0, tick=tick)
        kinematics = driver.arm.kinematics
        times, positions, quaternions = [], [], []
        steps = math.ceil(KEYFRAMES[-1].t / tick)
        for k in range(steps + 1):
            reached = kinematics.tool_pose(driver.arm.joint_state().positions)
            times.append(k * tick)
            positions.append(reached[:3, 3] - scoop_point)
            quaternions.append(matrix_to_quat(reached[:3, :3]))
            target = keyframe_pose(KEYFRAMES, (k + 1) * tick)
            target[:3, 3] += scoop_point
            q = solve_pose(kinematics, target, q, max_iterations=30, strict=False)
            driver.arm.command_joints(q)
            await driver.clock.advance(tick)
        for _ in range(25):
            await driver.clock.advance(tick)
        grams = driver.truth.grams_on_spoon() if driver.truth is not None else math.nan
        demo = ScoopDemo(
            times=np.array(times),
            positions=np.array(positions),
            quaternions=np.array(quaternions),
            rate_hz=DEMO_RATE_HZ,
            frame=DEMO_FRAME,
        )
        return demo, grams
    finally:
        await driver.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=DEFAULT_DEMO_PATH)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    demo, grams = asyncio.run(record(args.seed))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(demo.to_text())
    print(
        f"wrote {len(demo.times)} samples ({demo.duration:.2f} s) to {args.out}; scooped {grams:.1f} g at 1x"
    )


if __name__ == "__main__":
    main()
