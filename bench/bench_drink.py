"""Benchmark of the drink flow in the sim: time per drink (median over runs), ml drunk and spilled per
sip, and the mouth error under cup occlusion.

    .venv/bin/python bench/bench_drink.py --runs 3 --seed 1 [--json]

The drinks run as ``feedd demo --flow drink`` does (the demo is the person). The mouth error: during
each drink, every scene frame taken while the cup is at or near the lips (the rim within 10 cm of the
true mouth) goes to a second OccludedMouth (calibrated on the first unoccluded frame of the run) and
its estimate is compared with the sim's true mouth (evaluation only). The depth image at the mouth
pixel is reported too: what a depth-only reading would have given (it sees the cup).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from feedd.config import load_config
from feedd.demos import drink as demo
from feedd.drivers.protocol import ToolName
from feedd.motion.tools import with_tool
from feedd.vision.face import mouth_pixel
from feedd.vision.geometry import camera_to_base, pixel_ray, robust_depth
from feedd.vision.occluded_mouth import OccludedMouth

NEAR_LIPS_M = 0.10


def _percentiles(values: list[float]) -> dict[str, float | None]:
    if not values:
        return {"n": 0, "median_cm": None, "p90_cm": None, "max_cm": None}
    arr = np.array(values) * 100
    return {
        "n": len(values),
        "median_cm": round(float(np.median(arr)), 2),
        "p90_cm": round(float(np.percentile(arr, 90)), 2),
        "max_cm": round(float(np.max(arr)), 2),
    }


async def main(runs: int, seed: int) -> dict[str, Any]:
    config = load_config(
        overrides={
            "driver": {"realtime": False, "seed": seed, "settings": {}},
            # the watchdog at its longest: a benchmark on a shared machine measures the flow, not the load
            "control": {"watchdog_s": 1.0},
            "inputs": {"udp": {"enabled": False}, "lsl": {"enabled": False}},
        }
    )
    plane_errors: list[float] = []
    depth_errors: list[float] = []
    original = demo._one_drink

    async def measured(daemon: Any, sub: Any, run_index: int) -> dict[str, Any]:
        estimator = OccludedMouth()
        camera = daemon.driver.cameras["scene"]
        truth = daemon.driver.truth
        rim = with_tool(daemon.driver.arm.kinematics, daemon.driver.info.tools[ToolName.CUP_RIM])
        seen = {"seq": -1}

        async def watch() -> None:
            while True:
                await asyncio.sleep(0.02)
                frame = camera.latest()
                if frame is None or frame.sequence == seen["seq"] or frame.depth is None:
                    continue
                seen["seq"] = frame.sequence
                mouth = truth.mouth_position()
                at = rim.tool_pose(daemon.driver.arm.joint_state().positions)[:3, 3]
                near = float(np.linalg.norm(at - mouth)) < NEAR_LIPS_M
                try:
                    if estimator.offset is None:
                        if not near:
                            estimator.calibrate(frame)
                        continue
                    if not near:
                        continue
                    estimate = estimator.estimate(frame)
                except Exception:
                    continue
                if estimate is None:
                    continue
                plane_errors.append(float(np.linalg.norm(estimate.position - mouth)))
                z = robust_depth(frame.depth, mouth_pixel(estimate.face), 3)
                if z is not None:
                    point = camera_to_base(
                        pixel_ray(mouth_pixel(estimate.face), frame.intrinsics) * z, frame.camera_pose
                    )
                    depth_errors.append(float(np.linalg.norm(point - mouth)))

        task = asyncio.create_task(watch())
        try:
            return await original(daemon, sub, run_index)
        finally:
            task.cancel()

    demo._one_drink = measured
    try:
        summary = await demo.run(config, argparse.Namespace(runs=runs))
    finally:
        demo._one_drink = original
    per_run = summary["per_run"]
    sips = [s for r in per_run for s in range(r["sips"])]
    ml = [r["ml"] for r in per_run]
    spilled = [r["spilled_ml"] for r in per_run]
    return {
        "runs": runs,
        "succeeded": summary["succeeded"],
        "median_drink_s": summary["median_duration_s"],
        "drink_s": [r["duration_s"] for r in per_run],
        "sips": len(sips),
        "ml_per_run": ml,
        "spilled_ml_per_run": spilled,
        "ml_per_sip": round(sum(ml) / max(1, len(sips)), 1),
        "spilled_ml_per_sip": round(sum(spilled) / max(1, len(sips)), 1),
        "mouth_error_under_cup_plane": _percentiles(plane_errors),
        "mouth_error_under_cup_depth_only": _percentiles(depth_errors),
        "wall_s": summary["wall_s"],
        "seed": seed,
    }


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    result = asyncio.run(main(args.runs, args.seed))
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        for key, value in result.items():
            print(f"{key}: {value}")
