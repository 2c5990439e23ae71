"""Per-frame cost of the perception, on synthetic frames: prints medians (ms) at 640x480 and 320x240.

    .venv/bin/python bench/bench_vision.py [--repeats 40] [--threads 1]

``--threads`` sets OpenCV's worker threads (0 leaves OpenCV's default); the feeding paper's figure is
for one core.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from collections.abc import Callable
from functools import partial
from pathlib import Path

import cv2

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from feedd.vision.face import detect_faces
from feedd.vision.mouth_finder import MouthFinder
from feedd.vision.overlay import draw_mouth_overlay, draw_spoon_overlay
from feedd.vision.spoon import calibrate_spoon, check_spoon
from feedd.vision.synthetic import Head, Occluder, face_scene, spoon_image

SIZES = ((640, 480), (320, 240))


def median_ms(run: Callable[[], object], repeats: int) -> float:
    run()  # warm up: first calls load the cascade and allocate
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        run()
        times.append(time.perf_counter() - start)
    return 1000.0 * statistics.median(times)


def bench(repeats: int) -> None:
    print(f"OpenCV {cv2.__version__}, {cv2.getNumThreads()} thread(s); medians of {repeats} runs, ms")
    header = f"{'':34}" + "".join(f"{w}x{h:<8}" for w, h in SIZES)
    print(header)
    rows: dict[str, list[float]] = {}
    for width, height in SIZES:
        empty = spoon_image(width, height, seed=0).rgb
        cal = calibrate_spoon(empty)
        full = spoon_image(width, height, seed=1, rice=4 * width, peanuts=width // 2).rgb
        check = check_spoon(cal, full)
        scene = face_scene([Head((0.0, 0.0, 0.6))], width=width, height=height)
        occluded = face_scene([Head((0.0, 0.0, 0.6), occluder=Occluder())], width=width, height=height)
        finder = MouthFinder()
        finder.calibrate(scene.frame)
        estimate = finder.update(scene.frame)

        cases: dict[str, Callable[[], object]] = {
            "spoon calibration": partial(calibrate_spoon, empty),
            "spoon check": partial(check_spoon, cal, full),
            "face detection": partial(detect_faces, scene.frame.rgb),
            "mouth finder update (depth)": partial(finder.update, scene.frame),
            "mouth finder update (plane)": partial(finder.update, occluded.frame),
            "spoon overlay": partial(draw_spoon_overlay, full, cal, check),
            "mouth overlay": partial(draw_mouth_overlay, scene.frame.rgb, estimate, age=0.1),
        }
        for name, run in cases.items():
            rows.setdefault(name, []).append(median_ms(run, repeats))
    for name, values in rows.items():
        print(f"{name:34}" + "".join(f"{v:<12.2f}" for v in values))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=40)
    parser.add_argument("--threads", type=int, default=0, help="OpenCV threads; 0 keeps the default")
    args = parser.parse_args()
    if args.threads > 0:
        cv2.setNumThreads(args.threads)
    bench(args.repeats)


if __name__ == "__main__":
    main()
