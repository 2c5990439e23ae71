"""Lip landmarks on the sim's rendered scene camera: per-frame cost, and how well the opening separates
an open mouth from a closed one.

    .venv/bin/python bench/bench_lips.py [--frames 40] [--threads 1]
    .venv/bin/python bench/bench_lips.py --separation [--seeds 1 2 3] [--frames 40] [--size 320x240]

The first prints the median per-frame time (one run, ``--frames`` frames of the still head rendered by
the sim at 320x240 and 640x480) of: Haar face detection alone; Haar and the golden-ratio mouth pixel;
Haar and dlib's 68 landmarks; dlib's HOG detector and the landmarks; with ratios to Haar alone.

``--separation`` runs each head motion for ``--frames`` scene frames (5 Hz) per seed, the mouth opened
and closed on alternate frames (sim/operations.py set_mouth_open), and prints per motion: how often the
face and lips were found, the opening's range for closed and open frames, and the lip centroid's and
the golden-ratio pixel's distance from the true mouth pixel. Needs the lips extra (dlib).
"""

from __future__ import annotations

import argparse
import asyncio
import statistics
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from feedd.drivers.protocol import Driver, DriverOptions, Frame
from feedd.vision.face import detect_faces, mouth_pixel, plausible_faces
from feedd.vision.geometry import base_to_camera, project
from feedd.vision.lips import detect_faces_hog, lip_landmarks
from sim import operations
from sim.driver import create_driver, sim_handle

SIZES = ((320, 240), (640, 480))
MOTIONS = ("still", "drift", "look_around", "lean_in", "nod", "turn_away")
SCENE_PERIOD = 0.2  # s: the scene camera's default 5 Hz


def _options(seed: int, head_motion: str, size: tuple[int, int]) -> DriverOptions:
    # Nothing on the table but the person (one grain: the food needs one): the face is what is measured.
    settings = {
        "head_motion": head_motion,
        "grain_count": 1,
        "cup": False,
        "objects": "none",
        "spoon_camera": {"rate_hz": 0.0},
        "scene_camera": {"width": size[0], "height": size[1]},
    }
    return DriverOptions(realtime=False, seed=seed, settings=settings)


async def _frame(driver: Driver) -> Frame:
    await driver.clock.advance(SCENE_PERIOD)
    frame = driver.cameras["scene"].latest()
    assert frame is not None
    return frame


def true_mouth_pixel(driver: Driver, frame: Frame) -> tuple[float, float]:
    assert driver.truth is not None
    uv = project(base_to_camera(driver.truth.mouth_position(), frame.camera_pose), frame.intrinsics)
    return float(uv[0]), float(uv[1])


# --- cost ------------------------------------------------------------------------------------------


def _haar(rgb: np.ndarray) -> object:
    return detect_faces(rgb)


def _haar_golden(rgb: np.ndarray) -> object:
    faces = detect_faces(rgb)
    return mouth_pixel(faces[0]) if faces else None


def _haar_landmarks(rgb: np.ndarray) -> object:
    faces = detect_faces(rgb)
    return lip_landmarks(rgb, faces[0]) if faces else None


def _hog_landmarks(rgb: np.ndarray) -> object:
    faces = detect_faces_hog(rgb)
    return lip_landmarks(rgb, faces[0]) if faces else None


PIPELINES: tuple[tuple[str, Callable[[np.ndarray], object]], ...] = (
    ("Haar face detection", _haar),
    ("Haar + golden-ratio mouth", _haar_golden),
    ("Haar + dlib 68 landmarks", _haar_landmarks),
    ("dlib HOG + 68 landmarks", _hog_landmarks),
)


async def _frames(size: tuple[int, int], count: int) -> list[np.ndarray]:
    driver = await create_driver(_options(1, "still", size))
    try:
        return [(await _frame(driver)).rgb for _ in range(count)]
    finally:
        await driver.close()


def bench_cost(frames: int) -> None:
    _haar_landmarks((asyncio.run(_frames((320, 240), 1)))[0])  # loads the model once, outside the timing
    print(f"median ms per frame over {frames} rendered frames (still head), one run")
    print(f"{'pipeline':28s} " + " ".join(f"{w}x{h:<14d}" for w, h in SIZES))
    rows: dict[str, list[float]] = {name: [] for name, _ in PIPELINES}
    for size in SIZES:
        images = asyncio.run(_frames(size, frames))
        for name, run in PIPELINES:
            run(images[0])
            times = []
            for image in images:
                start = time.perf_counter()
                run(image)
                times.append(time.perf_counter() - start)
            rows[name].append(1000.0 * statistics.median(times))
    base = rows[PIPELINES[0][0]]
    for name, values in rows.items():
        cells = " ".join(f"{v:6.2f} ms ({v / b:4.2f}x)   " for v, b in zip(values, base, strict=True))
        print(f"{name:28s} {cells}")


# --- separation ---------------------------------------------------------------------------------


@dataclass
class MotionTally:
    frames: int = 0
    faces: int = 0
    lips: int = 0
    closed: list[float] = field(default_factory=list)
    opened: list[float] = field(default_factory=list)
    centroid_px: list[float] = field(default_factory=list)
    golden_px: list[float] = field(default_factory=list)


async def _run_motion(seed: int, motion: str, size: tuple[int, int], frames: int, tally: MotionTally) -> None:
    driver = await create_driver(_options(seed, motion, size))
    engine = sim_handle(driver).engine
    try:
        for index in range(frames):
            mouth_open = index % 2 == 1
            await engine.run(operations.set_mouth_open, mouth_open)
            frame = await _frame(driver)
            tally.frames += 1
            # As the mouth finder does: a box no face's metric width has is not the face (the Haar
            # detector finds one 2.5 times the face now and then, around her hair and shoulders).
            assert frame.depth is not None
            faces = plausible_faces(detect_faces(frame.rgb), frame.depth, frame.intrinsics)
            if not faces:
                continue
            tally.faces += 1
            lips = lip_landmarks(frame.rgb, faces[0])
            if lips is None:
                continue
            tally.lips += 1
            (tally.opened if mouth_open else tally.closed).append(lips.opening)
            true = np.array(true_mouth_pixel(driver, frame))
            tally.centroid_px.append(float(np.linalg.norm(np.array(lips.centroid) - true)))
            tally.golden_px.append(float(np.linalg.norm(np.array(mouth_pixel(faces[0])) - true)))
    finally:
        await driver.close()


def _range(values: list[float]) -> str:
    if not values:
        return "       -          "
    return f"{min(values):.3f}-{max(values):.3f} ({statistics.median(values):.3f})"


def bench_separation(seeds: list[int], frames: int, size: tuple[int, int]) -> None:
    print(
        f"{size[0]}x{size[1]}, seeds {seeds}, {frames} frames a motion and seed (5 Hz), mouth open on odd "
        "frames"
    )
    print(
        f"{'motion':12s} {'face':>5s} {'lips':>5s}  {'closed min-max (median)':24s} "
        f"{'open min-max (median)':24s} {'centroid px med/max':>20s} {'golden px med/max':>18s}"
    )
    every = MotionTally()
    for motion in MOTIONS:
        tally = MotionTally()
        for seed in seeds:
            asyncio.run(_run_motion(seed, motion, size, frames, tally))
        for name in ("frames", "faces", "lips"):
            setattr(every, name, getattr(every, name) + getattr(tally, name))
        for name in ("closed", "opened", "centroid_px", "golden_px"):
            getattr(every, name).extend(getattr(tally, name))
        _print_row(motion, tally)
    _print_row("all", every)
    if every.closed and every.opened:
        gap = min(every.opened) - max(every.closed)
        print(f"gap between the largest closed and the smallest open opening: {gap:+.3f}")


def _print_row(motion: str, tally: MotionTally) -> None:
    def med_max(values: list[float]) -> str:
        return f"{statistics.median(values):.1f}/{max(values):.1f}" if values else "-"

    print(
        f"{motion:12s} {tally.faces / tally.frames:5.0%} {tally.lips / tally.frames:5.0%}  "
        f"{_range(tally.closed):24s} {_range(tally.opened):24s} {med_max(tally.centroid_px):>20s} "
        f"{med_max(tally.golden_px):>18s}"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, default=40)
    parser.add_argument("--threads", type=int, default=1, help="OpenCV threads (0: its default)")
    parser.add_argument("--separation", action="store_true")
    parser.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    parser.add_argument("--size", default="320x240", help="scene camera WxH for --separation")
    args = parser.parse_args()
    if args.threads:
        cv2.setNumThreads(args.threads)
    if args.separation:
        width, height = (int(v) for v in args.size.split("x"))
        bench_separation(args.seeds, args.frames, (width, height))
    else:
        bench_cost(args.frames)


if __name__ == "__main__":
    main()
