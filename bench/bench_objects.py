"""The table's objects in the sim's workspace camera: segmentation time, centroid error, calibration.

    .venv/bin/python bench/bench_objects.py [--layout two_red_jars] [--repeats 20] [--threads 1]

Prints the median segmentation time per frame (ms), each object's centroid error against the sim's
truth (cm) with its class and colours, and the three-point camera-to-robot calibration's error
against the sim's true camera pose (three objects' known placements as the paper's three points;
then every object, as a least-squares fit).
"""

from __future__ import annotations

import argparse
import asyncio
import statistics
import sys
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from feedd.drivers.protocol import DriverOptions, Frame
from feedd.vision.calibration import fit_rigid_transform, pose_error, three_point_calibration
from feedd.vision.geometry import camera_to_base
from feedd.vision.objects import segment_objects
from sim.driver import create_driver
from sim.objects import ObjectTruth

CALIBRATION_POINTS = ("bottle", "thermometer", "bowl of peas")  # well spread over the table


async def _shoot(layout: str, seed: int) -> tuple[Frame, tuple[ObjectTruth, ...], float]:
    settings = {
        "objects": layout,
        "cup": False,  # the drinking cup is not one of these objects (its pour is mid-air at 0.3 s)
        "grain_count": 40,
        "scene_camera": {"rate_hz": 0},
        "spoon_camera": {"rate_hz": 0},
        "workspace_camera": {"rate_hz": 5},
    }
    driver = await create_driver(DriverOptions(settings=settings, seed=seed))
    try:
        started = time.perf_counter()
        await driver.clock.advance(0.3)
        advance_s = time.perf_counter() - started
        frame = driver.cameras["workspace"].latest()
        assert frame is not None and frame.depth is not None
        return frame, driver.truth.objects(), advance_s  # type: ignore[attr-defined]
    finally:
        await driver.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--layout", default="two_red_jars", choices=("default", "two_red_jars"))
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args()
    cv2.setNumThreads(args.threads)
    frame, truth, _ = asyncio.run(_shoot(args.layout, args.seed))
    assert frame.depth is not None
    times = []
    for _ in range(args.repeats):
        started = time.perf_counter()
        segmentation = segment_objects(frame.rgb, frame.depth, frame.intrinsics)
        times.append(time.perf_counter() - started)
    w, h = frame.intrinsics.width, frame.intrinsics.height
    print(
        f"segmentation {w}x{h}: median {statistics.median(times) * 1000:.1f} ms per frame "
        f"({args.repeats} runs)"
    )
    print(
        f"table plane: {segmentation.plane.inlier_fraction:.0%} of readings, "
        f"rms {segmentation.plane.rms * 1000:.2f} mm"
    )
    print(f"{'object':14s} {'class':12s} {'colours':22s} {'error cm':>8s}")
    matched: dict[str, tuple[np.ndarray, ObjectTruth]] = {}
    errors = []
    for candidate in segmentation.candidates:
        position = camera_to_base(candidate.centre_in_camera, frame.camera_pose)
        nearest = min(truth, key=lambda o: float(np.linalg.norm(o.centre - position)))
        error = float(np.linalg.norm(nearest.centre - position))
        errors.append(error)
        matched[f"{nearest.name}#{nearest.body}"] = (candidate.centre_in_camera, nearest)
        print(f"{nearest.name:14s} {candidate.kind:12s} {','.join(candidate.colours):22s} {error * 100:8.2f}")
    missed = [o.name for o in truth if f"{o.name}#{o.body}" not in matched]
    print(
        f"found {len(segmentation.candidates)} of {len(truth)} objects; missed: {', '.join(missed) or 'none'}"
    )
    print(f"centroid error: mean {np.mean(errors) * 100:.2f} cm, max {np.max(errors) * 100:.2f} cm")

    def report(
        label: str, camera_points: list[np.ndarray], base_points: list[np.ndarray], three: bool
    ) -> None:
        fit = (three_point_calibration if three else fit_rigid_transform)(
            np.array(camera_points), np.array(base_points)
        )
        error = pose_error(fit.base_from_camera, frame.camera_pose)
        # What a grasp feels: every object's detected centre mapped with the fit vs with the true pose.
        cams = np.array([c for c, _ in matched.values()])
        on_table = np.linalg.norm(
            camera_to_base(cams, fit.base_from_camera) - camera_to_base(cams, frame.camera_pose), axis=1
        )
        print(
            f"{label}: rotation {error.rotation_deg:.2f} deg, "
            f"camera position {error.translation_m * 1000:.1f} mm, "
            f"residual rms {fit.rms * 1000:.1f} mm, at the objects max {on_table.max() * 1000:.1f} mm"
        )

    three = [matched[k] for k in matched if k.split("#")[0] in CALIBRATION_POINTS]
    report(
        f"3-point calibration ({', '.join(CALIBRATION_POINTS)})",
        [c for c, _ in three],
        [o.centre for _, o in three],
        three=True,
    )
    report(
        f"least squares on all {len(matched)} objects",
        [c for c, _ in matched.values()],
        [o.centre for _, o in matched.values()],
        three=False,
    )


if __name__ == "__main__":
    main()
