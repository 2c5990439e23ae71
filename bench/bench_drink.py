"""Benchmark of the drink flow in the sim: success count, time per drink (median and p90 of sim time,
and wall time), ml drunk and spilled per sip, and the mouth error under cup occlusion.

    .venv/bin/python bench/bench_drink.py --runs 13 --seed 20 [--json]

The drinks run as ``feedd demo --flow drink --runs N --seed S`` does (the demo is the person; run i is
a fresh sim world seeded S + i). The mouth error: every estimate the flow's own occluded-mouth
estimator makes (feedd/vision/occluded_mouth.py, the forehead/cheek plane shifted by u) is compared
with the sim's true mouth (evaluation only), over the frames in which the cup or the hand hides the
mouth: the depth image at the true mouth's pixel is more than 1 cm nearer than the true mouth. The
true mouth is read when the estimate is made, at most one control tick after the frame (the head
drifts at most about 2 cm/s: under 1 mm). Counted too: how many hidden-mouth frames gave no estimate.
The farthest-off estimates are listed with the seed, the flow's state, whether the face was detected
in that frame or found again by its patches, the plane's triple and the face box.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import statistics
import sys
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from feedd.config import load_config
from feedd.demos import drink as demo
from feedd.drivers.protocol import Frame
from feedd.vision.geometry import base_to_camera, project

HIDDEN_NEARER_M = 0.01  # the depth at the true mouth's pixel this much nearer: something hides it
WORST_KEPT = 5  # the farthest-off hidden-mouth estimates reported with their face box and plane triple


def _percentiles(values: list[float], scale: float = 1.0) -> dict[str, float | int | None]:
    if not values:
        return {"n": 0, "median": None, "p90": None, "max": None}
    arr = np.array(values) * scale
    return {
        "n": len(values),
        "median": round(float(np.median(arr)), 1),
        "p90": round(float(np.percentile(arr, 90)), 1),
        "max": round(float(np.max(arr)), 1),
    }


def mouth_hidden(frame: Frame, mouth: np.ndarray) -> bool | None:
    """Whether something stands in front of the true ``mouth`` in ``frame`` (None: out of view)."""
    if frame.depth is None:
        return None
    in_camera = base_to_camera(mouth, frame.camera_pose)
    if float(in_camera[2]) <= 0.0:
        return None
    pixel = project(in_camera, frame.intrinsics)
    u, v = round(pixel[0]), round(pixel[1])
    height, width = frame.depth.shape
    if not (0 <= u < width and 0 <= v < height):
        return None
    seen = float(frame.depth[v, u])
    return bool(np.isfinite(seen) and seen < float(in_camera[2]) - HIDDEN_NEARER_M)


async def main(runs: int, seed: int) -> dict[str, Any]:
    config = load_config(
        overrides={
            "driver": {"realtime": False, "seed": seed, "settings": {}},
            # the watchdog at its longest: a benchmark on a shared machine measures the flow, not the load
            "control": {"watchdog_s": 1.0},
            "inputs": {"udp": {"enabled": False}, "lsl": {"enabled": False}},
        }
    )
    hidden_errors: list[float] = []
    visible_errors: list[float] = []
    hidden_without_estimate = [0]
    worst: list[dict[str, Any]] = []  # the hidden-mouth estimates farthest off, with what made them
    original = demo._one_drink

    async def measured(daemon: Any, sub: Any, run_index: int) -> dict[str, Any]:
        truth = daemon.driver.truth
        flow = next(f for f in daemon.controller.flows if f.name == "drink")
        estimator = flow.sensing.occluded  # the flow's own (CameraSensing)
        estimate = estimator.estimate

        def measured_estimate(frame: Frame) -> Any:
            result = estimate(frame)
            mouth = np.asarray(truth.mouth_position(), dtype=float)
            hidden = mouth_hidden(frame, mouth)
            if hidden and result is None:
                hidden_without_estimate[0] += 1
            elif result is not None and hidden is not None:
                error = float(np.linalg.norm(result.position - mouth))
                (hidden_errors if hidden else visible_errors).append(error)
                if hidden:
                    worst.append(
                        {
                            "error_mm": round(1000.0 * error, 1),
                            "seed": daemon.config.driver.seed,
                            "stamp_s": round(result.stamp, 2),
                            "state": str(daemon.controller.state),
                            "detected": result.detected,
                            "triple": result.triple,
                            "face_box": [result.face.x, result.face.y, result.face.width, result.face.height],
                        }
                    )
                    worst.sort(key=lambda w: -w["error_mm"])
                    del worst[WORST_KEPT:]
            return result

        estimator.estimate = measured_estimate
        return await original(daemon, sub, run_index)

    demo._one_drink = measured
    try:
        summary = await demo.run(config, argparse.Namespace(runs=runs))
    finally:
        demo._one_drink = original
    per_run = summary["per_run"]
    ok = [r for r in per_run if r["ok"]]
    sips = sum(r["sips"] for r in per_run)
    drink_s = [r["duration_s"] for r in ok]
    wall_s = [r["wall_s"] for r in ok]
    return {
        "runs": runs,
        "seeds": summary["seeds"],
        "succeeded": summary["succeeded"],
        "failed": {
            r["seed"]: r.get("stopped")
            or r.get("faults")
            or r.get("refused")
            or ({"knocked_mm": r["knocked_mm"]} if r.get("knocked_mm") else None)
            for r in per_run
            if not r["ok"]
        },
        "drink_sim_s": {
            "median": round(statistics.median(drink_s), 1) if drink_s else None,
            "p90": round(float(np.percentile(drink_s, 90)), 1) if drink_s else None,
        },
        "drink_wall_s": {
            "median": round(statistics.median(wall_s), 1) if wall_s else None,
            "p90": round(float(np.percentile(wall_s, 90)), 1) if wall_s else None,
        },
        "sips": sips,
        "ml_per_sip": round(sum(r["ml"] for r in per_run) / max(1, sips), 1),
        "spilled_ml_per_sip": round(sum(r["spilled_ml"] for r in per_run) / max(1, sips), 1),
        "per_run": [
            {
                k: r.get(k)
                for k in (
                    "seed",
                    "ok",
                    "sips",
                    "ml",
                    "spilled_ml",
                    "duration_s",
                    "wall_s",
                    "faults",
                    "knocked_mm",
                )
            }
            for r in per_run
        ],
        "mouth_error_mm_mouth_hidden": _percentiles(hidden_errors, 1000.0),
        "mouth_hidden_frames_without_estimate": hidden_without_estimate[0],
        "mouth_hidden_worst": worst,
        "mouth_error_mm_mouth_visible": _percentiles(visible_errors, 1000.0),
        "wall_s": summary["wall_s"],
    }


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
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
