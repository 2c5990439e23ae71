"""Motion benchmark: median cost of one gradient-planner step and one Motion.step on the 7-DOF Panda.

Run: .venv/bin/python bench/bench_motion.py
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable

import numpy as np

from feedd.motion.delivery import stand_off_pose, tracking_goal
from feedd.motion.motion import Motion, MotionParams
from feedd.motion.panda_model import PANDA_READY, PandaKinematics
from feedd.motion.planner import GradientPlanner

DT = 1.0 / 60.0
MOUTH = np.array([0.72, 0.10, 0.40])


def median_us(work: Callable[[int], object], repeats: int) -> float:
    samples = []
    for i in range(repeats):
        start = time.perf_counter()
        work(i)
        samples.append(time.perf_counter() - start)
    return statistics.median(samples) * 1e6


def main() -> None:
    model = PandaKinematics()
    rng = np.random.default_rng(0)
    postures = PANDA_READY + rng.normal(scale=0.2, size=(2000, 7))
    print(f"tool_pose           {median_us(lambda i: model.tool_pose(postures[i]), 2000):8.1f} us")
    print(f"jacobian            {median_us(lambda i: model.jacobian(postures[i]), 2000):8.1f} us")

    planner = GradientPlanner(model, preferred_posture=PANDA_READY)
    goal_p, goal_q = stand_off_pose(MOUTH)

    def plan(i: int) -> object:
        return planner.step(postures[i], goal_p, goal_q, translation_step=0.0025, rotation_step=0.01, dt=DT)

    print(f"planner step        {median_us(plan, 2000):8.1f} us")

    # A whole approach with a moving mouth and the face speed profile, ticked like the controller does.
    def mouth(now: float) -> np.ndarray:
        return MOUTH + np.array([0.0, 0.03 * np.sin(now), 0.0])

    motion_samples: list[float] = []
    ticks = 0
    for _ in range(5):
        motion = Motion(
            "approach",
            model,
            tracking_goal(mouth, 0.05),
            face=mouth,
            preferred_posture=PANDA_READY,
            params=MotionParams(timeout=20.0),
        )
        q, t = PANDA_READY.copy(), 0.0
        while True:
            start = time.perf_counter()
            step = motion.step(q, t)
            motion_samples.append(time.perf_counter() - start)
            q, t = step.q_command, t + DT
            ticks += 1
            if step.done:
                break
    print(
        f"Motion.step         {statistics.median(motion_samples) * 1e6:8.1f} us  "
        f"(median of {ticks} ticks of 5 approaches; result {step.result}, {step.elapsed:.2f} s of motion)"
    )


if __name__ == "__main__":
    main()
