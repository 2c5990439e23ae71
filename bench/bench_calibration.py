"""The workspace camera's three-point calibration in the sim: its error against the sim's true pose.

    .venv/bin/python bench/bench_calibration.py [--seeds 1 2 3] [--points 3] [--json]
    .venv/bin/python bench/bench_calibration.py --scene [--seeds 100 ... 119] [--poses 10]

With ``--scene``: the calibrations of sim/calibration_scene.py (the feeding paper's ball, the wrist
camera's hand-eye on an ArUco board, three points marked by the ball), each against the scene's
truth, on held-out seeds (the scene's settings were chosen on seeds 0-4); prints per method the
median and the worst error in mm and degrees and the median wall time of one calibration.

Without it:

One daemon per seed (the real give flow's calibration, lockstep sim, the arm at its top speed), as
the dashboard's **Calibrate camera** runs it. Prints per seed the fit's residual, its rotation and
position error against the camera pose the sim renders from (evaluation only: the daemon never reads
it), the error of the fit at the table's centre, and per point how far the measured point, taken
through the true pose, lands from the point the arm says it was at; then the medians. Asserts nothing.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import statistics
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from feedd.config import load_config
from feedd.flows.give import calibrate_workspace_camera


async def one(seed: int, points: int, data_dir: str) -> dict[str, Any]:
    from feedd.daemon import Daemon

    overrides: dict[str, Any] = {
        "driver": {"realtime": False, "seed": seed},
        "store": {"data_dir": data_dir},
        "inputs": {"udp": {"enabled": False}, "lsl": {"enabled": False}},
        "control": {"watchdog_s": 1.0},  # a shared, loaded 2-core machine: 0.5 s trips
        "meal": {"speed_far_mps": 0.25, "speed_near_mps": 0.15},
        "vision": {"scene_rate_hz": 0.0},
    }
    daemon = Daemon(load_config(None, overrides=overrides))
    wall0 = time.perf_counter()
    await daemon.start()
    try:
        result = await calibrate_workspace_camera(daemon.controller, points=points)
        if not result.get("ok") and daemon.controller.fault_message:
            result["reason"] = f"{result.get('reason')} (fault: {daemon.controller.fault_message})"
    finally:
        await daemon.stop()
    result["wall_s"] = round(time.perf_counter() - wall0, 1)
    return result


HELD_OUT_SEEDS = list(range(100, 120))


def scene_figures(seeds: list[int], poses: int) -> dict[str, dict[str, float]]:
    from sim.calibration_scene import run_ball, run_hand_eye, run_three_point

    methods = {
        "ball": lambda seed: run_ball(seed, poses),
        "hand-eye": lambda seed: run_hand_eye(seed, poses),
        "three-point": run_three_point,
    }
    figures = {}
    for name, run in methods.items():
        mm, deg, wall = [], [], []
        for seed in seeds:
            start = time.perf_counter()
            result = run(seed)
            wall.append(time.perf_counter() - start)
            assert result.truth_error is not None
            mm.append(1000 * result.truth_error.translation_m)
            deg.append(result.truth_error.rotation_deg)
        figures[name] = {
            "median_mm": round(statistics.median(mm), 2),
            "max_mm": round(max(mm), 2),
            "median_deg": round(statistics.median(deg), 3),
            "max_deg": round(max(deg), 3),
            "median_wall_s": round(statistics.median(wall), 2),
        }
    return figures


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=None)
    parser.add_argument("--points", type=int, default=3, help="3 (the paper's) or more, up to 6")
    parser.add_argument("--scene", action="store_true", help="ball, hand-eye, three-point in their scene")
    parser.add_argument("--poses", type=int, default=10, help="--scene: arm poses per calibration")
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--data-dir", default="/tmp/feedd-bench-calibration")
    args = parser.parse_args()
    if args.scene:
        seeds = args.seeds or HELD_OUT_SEEDS
        figures = scene_figures(seeds, args.poses)
        if args.json:
            print(json.dumps({"seeds": seeds, "poses": args.poses, "figures": figures}, indent=1))
            return
        print(f"against the scene's truth, seeds {seeds[0]}-{seeds[-1]} ({len(seeds)}), {args.poses} poses:")
        for name, f in figures.items():
            print(
                f"  {name:12s} median {f['median_mm']:5.2f} mm {f['median_deg']:6.3f} deg, "
                f"worst {f['max_mm']:5.2f} mm {f['max_deg']:6.3f} deg, {f['median_wall_s']:.2f} s each"
            )
        return
    args.seeds = args.seeds or [1, 2, 3]
    results = []
    for seed in args.seeds:
        result = asyncio.run(one(seed, args.points, args.data_dir))
        results.append(result)
        if args.json:
            continue
        if not result.get("ok"):
            print(f"seed {seed}: failed ({result.get('code')}): {result.get('reason')}")
            continue
        print(
            f"seed {seed}: residual {result['residual_rms_mm']:5.1f} mm rms, "
            f"rotation {result['rotation_error_deg']:5.2f} deg, "
            f"position {result['translation_error_mm']:5.1f} mm, "
            f"at the table {result['error_at_table_mm']:5.1f} mm  ({result['wall_s']} s wall)"
        )
        errors = result.get("point_errors_mm") or []
        print(
            f"    per point, the camera's (through the true pose) to the arm's: {errors} mm; "
            f"headings used {result['headings_used']}"
        )
    good = [r for r in results if r.get("ok")]
    summary = {
        key: round(statistics.median(float(r[key]) for r in good), 2)
        for key in ("residual_rms_mm", "rotation_error_deg", "translation_error_mm", "error_at_table_mm")
        if good
    }
    if args.json:
        print(json.dumps({"runs": results, "median": summary, "ok": len(good), "of": len(results)}, indent=1))
    else:
        print(f"median over {len(good)} of {len(results)} seeds: {summary}")


if __name__ == "__main__":
    main()
