"""Head registration against the sim's truth: ICP (the baseline) and Discriminative Optimization.

    .venv/bin/python bench/bench_registration.py [--seeds 101 102] [--frames 30] [--hz 10]
        [--motions still drift look_around lean_in nod turn_away] [--sizes 320x240 640x480]
        [--maps feedd/data/head_do_maps.npz] [--basin-frames 2] [--basin-starts 6]

The real sim (lockstep, DIRECT) renders the scene camera with depth while the person's head moves
(sim/person.py); the arm stays home. Per seed, head motion and frame size, on the same frames:

- icp:        a head model built from the first frame (feedd.vision.head_model), ICP frame to frame;
- icp(do's):  ICP with DO's stored model (the same model as DO: a like-for-like comparison);
- do:         DO with the stored model and maps (bench/fit_head_do.py), started from the face
              landmarks on the first frame (the paper's Eq. 2) and then frame to frame.

A frame whose registration does not converge re-starts from the face landmarks of that frame (the
paper's initialisation); the count is reported. Errors, in cm against the sim's true mouth:

- mouth:  the registered model's mouth (its mouth placed from the face box and depth at capture);
- track:  the same with the mouth's constant offset at the first frame taken out, i.e. how well the
          registration follows the head's motion, apart from where the model put the mouth;
- ms:     median per frame: the scene crop (feedd.vision.head_tracker.head_scene) and the registration.

Basin: on --basin-frames frames per run, from the method's reference pose there (its tracked pose
refined by a long ICP, kept only if its track error is < 0.5 cm), starts moved by 1, 2, 4, 8 cm in a
random direction or turned by 5, 10, 20, 30 degrees about a random axis through the head; a start
converges if it reports converged and its track error ends < 1 cm (also printed: < 2 cm, since DO's
precision is a few mm and a 1 cm bar counts some of its precision as divergence).

The DO maps were fitted on seed 7 (bench/fit_head_do.py, the default); seeds 1 and 8 were used for
the fitting choices; report on other seeds (101, 102). The
sim's head is the same shape at every seed: held out here are the head motions and frames.
"""

from __future__ import annotations

import argparse
import asyncio
import math
import statistics
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from feedd.drivers.protocol import DriverOptions, FloatArray, Frame
from feedd.motion.rotations import rotation_vector_to_matrix
from feedd.vision.face import detect_faces
from feedd.vision.geometry import base_to_camera
from feedd.vision.head_model import HeadModel, build_head_model
from feedd.vision.head_registration import (
    DEFAULT_DO_MAPS,
    IcpParams,
    Registration,
    icp,
    load_do_maps,
)
from feedd.vision.head_tracker import (
    HeadTracker,
    Register,
    do_registrar,
    head_scene,
    icp_register,
)
from sim.driver import create_driver

MOTIONS = ("still", "drift", "look_around", "lean_in", "nod", "turn_away")
TRANSLATION_STARTS = (0.01, 0.02, 0.04, 0.08)  # m
ROTATION_STARTS = (5.0, 10.0, 20.0, 30.0)  # degrees


@dataclass(frozen=True)
class Shot:
    frame: Frame
    mouth_in_camera: FloatArray  # the sim's truth at the frame's time


async def capture(seed: int, motion: str, frames: int, hz: float, width: int, height: int) -> list[Shot]:
    """``frames`` scene frames at ``hz`` of sim time, each with the true mouth at its stamp."""
    settings = {
        "head_motion": motion,
        "grain_count": 1,
        "spoon_camera": {"rate_hz": 0.0},
        "scene_camera": {"rate_hz": hz, "width": width, "height": height},
    }
    driver = await create_driver(DriverOptions(realtime=False, seed=seed, settings=settings))
    assert driver.truth is not None
    shots: list[Shot] = []
    try:
        while len(shots) < frames:
            await driver.clock.advance(1.0 / hz)
            frame = driver.cameras["scene"].latest()
            # The truth must be of the frame's moment: the camera renders on the step it is due.
            if frame is None or abs(frame.stamp - driver.clock.now()) > 1e-6:
                continue
            mouth = driver.truth.mouth_position()
            shots.append(Shot(frame, base_to_camera(mouth, frame.camera_pose)))
    finally:
        await driver.close()
    return shots


@dataclass
class Result:
    mouth: list[float] = field(default_factory=list)  # m per frame
    track: list[float] = field(default_factory=list)
    ms: list[float] = field(default_factory=list)
    restarts: int = 0
    lost: int = 0  # frames with no converged pose even after a restart
    basin: dict[str, list[float]] = field(default_factory=dict)  # final track error (m) per start


def track(
    model: HeadModel,
    register: Register,
    shots: list[Shot],
    start: tuple[FloatArray, FloatArray] | None,
    rng: np.random.Generator,
    basin_frames: int,
    basin_starts: int,
) -> Result:
    """Register ``model`` on each shot from the previous pose (``start``: the first frame's, or None to
    register the first frame from its landmarks)."""
    result = Result()
    result.basin = {f"{100 * d:g} cm": [] for d in TRANSLATION_STARTS} | {
        f"{a:g} deg": [] for a in ROTATION_STARTS
    }
    tracker = HeadTracker(model, register, start)
    pose = start
    offset: FloatArray | None = None  # model mouth minus true mouth at the first frame
    basin_at = set(np.linspace(1, len(shots) - 1, basin_frames + 2).round().astype(int)[1:-1])
    for index, shot in enumerate(shots):
        first = index == 0
        if first and start is not None:
            rotation, translation = start  # the model was built on this frame, posed there
        else:
            began = time.perf_counter()
            fix = tracker.update(shot.frame)
            if not first:
                result.ms.append(1000 * (time.perf_counter() - began))
            if fix is None:
                result.lost += 1
                continue
            rotation, translation = fix.pose
        pose = (rotation, translation)
        mouth = model.mouth_at(rotation, translation)
        if offset is None:
            offset = mouth - shot.mouth_in_camera
        if first:
            continue
        result.mouth.append(float(np.linalg.norm(mouth - shot.mouth_in_camera)))
        track_error = float(np.linalg.norm(mouth - offset - shot.mouth_in_camera))
        result.track.append(track_error)
        if index in basin_at:
            _basin(model, register, shot, pose, offset, rng, basin_starts, result)
    result.restarts = tracker.restarts
    return result


def _basin(
    model: HeadModel,
    register: Register,
    shot: Shot,
    pose: tuple[FloatArray, FloatArray],
    offset: FloatArray,
    rng: np.random.Generator,
    starts: int,
    result: Result,
) -> None:
    scene = head_scene(model, shot.frame, pose[1])
    reference = icp(model.points, scene, *pose, IcpParams(max_iterations=200, tolerance=1e-6))
    rotation, translation = reference.rotation, reference.translation

    def track_error(r: FloatArray, t: FloatArray) -> float:
        return float(np.linalg.norm(model.mouth_at(r, t) - offset - shot.mouth_in_camera))

    def final_error(got: Registration) -> float:
        return track_error(got.rotation, got.translation) if got.converged else math.inf

    if track_error(rotation, translation) > 0.005:
        return
    for _ in range(starts):
        direction = rng.normal(size=3)
        direction /= np.linalg.norm(direction)
        for distance in TRANSLATION_STARTS:
            got = register(model, scene, rotation, translation + distance * direction)
            result.basin[f"{100 * distance:g} cm"].append(final_error(got))
        for angle in ROTATION_STARTS:
            turned = rotation_vector_to_matrix(math.radians(angle) * direction) @ rotation
            got = register(model, scene, turned, translation)
            result.basin[f"{angle:g} deg"].append(final_error(got))


def merge(results: list[Result]) -> Result:
    total = Result()
    total.basin = {key: [] for key in results[0].basin}
    for r in results:
        total.mouth += r.mouth
        total.track += r.track
        total.ms += r.ms
        total.restarts += r.restarts
        total.lost += r.lost
        for key, values in r.basin.items():
            total.basin[key] += values
    return total


def _cm(values: list[float], how: str) -> str:
    if not values:
        return "-"
    return f"{100 * (statistics.median(values) if how == 'median' else max(values)):.2f}"


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--seeds", type=int, nargs="+", default=[101, 102])
    parser.add_argument("--frames", type=int, default=80, help="8 s at 10 Hz: every motion's first event")
    parser.add_argument("--hz", type=float, default=10.0, help="scene frames per second of sim time")
    parser.add_argument("--motions", nargs="+", default=list(MOTIONS))
    parser.add_argument("--sizes", nargs="+", default=["320x240", "640x480"])
    parser.add_argument("--maps", type=Path, default=DEFAULT_DO_MAPS)
    parser.add_argument("--basin-frames", type=int, default=2)
    parser.add_argument("--basin-starts", type=int, default=6)
    args = parser.parse_args()
    maps = load_do_maps(args.maps)
    fitted = maps.provenance.get("fit_seeds")
    if isinstance(fitted, list) and set(fitted) & set(args.seeds):
        print(f"warning: seeds {sorted(set(fitted) & set(args.seeds))} were used to fit the DO maps")
    print(
        f"DO maps {args.maps} fitted on seeds {fitted}; reporting seeds {args.seeds}, {args.frames} frames "
        f"at {args.hz:g} Hz per run; errors in cm (median / worst), ms per frame median"
    )
    do = do_registrar(maps)
    methods = ("icp", "icp(do's)", "do")
    keys = [f"{100 * d:g} cm" for d in TRANSLATION_STARTS] + [f"{a:g} deg" for a in ROTATION_STARTS]
    for size in args.sizes:
        width, height = (int(v) for v in size.split("x"))
        per_method: dict[str, list[Result]] = {m: [] for m in methods}
        print(f"\n{size}")
        print(
            f"{'head motion':12} {'method':10} {'n':>4} {'mouth med':>9} {'mouth max':>9} {'track med':>9} "
            f"{'track max':>9} {'ms med':>7} {'restarts':>8} {'lost':>4}"
        )
        for motion in args.motions:
            runs: dict[str, list[Result]] = {m: [] for m in methods}
            for seed in args.seeds:
                shots = asyncio.run(capture(seed, motion, args.frames, args.hz, width, height))
                first = shots[0]
                faces = detect_faces(first.frame.rgb)
                if not faces or first.frame.depth is None:
                    print(f"{motion:12} seed {seed}: no face in the first frame, skipped")
                    continue
                own = build_head_model(first.frame.depth, first.frame.intrinsics, faces[0])
                rng = np.random.default_rng(seed)
                runs["icp"].append(
                    track(
                        own,
                        icp_register(),
                        shots,
                        (np.eye(3), own.centroid),
                        rng,
                        args.basin_frames,
                        args.basin_starts,
                    )
                )
                rng = np.random.default_rng(seed)
                runs["icp(do's)"].append(
                    track(maps.model, icp_register(), shots, None, rng, args.basin_frames, args.basin_starts)
                )
                rng = np.random.default_rng(seed)
                runs["do"].append(
                    track(maps.model, do, shots, None, rng, args.basin_frames, args.basin_starts)
                )
            for method in methods:
                if not runs[method]:
                    continue
                r = merge(runs[method])
                per_method[method].append(r)
                ms = f"{statistics.median(r.ms):.1f}" if r.ms else "-"
                print(
                    f"{motion:12} {method:10} {len(r.mouth):4d} {_cm(r.mouth, 'median'):>9} "
                    f"{_cm(r.mouth, 'max'):>9} {_cm(r.track, 'median'):>9} {_cm(r.track, 'max'):>9} "
                    f"{ms:>7} {r.restarts:8d} {r.lost:4d}",
                    flush=True,
                )
        for limit in (0.01, 0.02):
            print(f"\nbasin at {size}: fraction of starts converged to < {100 * limit:g} cm (track error)")
            print(f"{'method':10} " + " ".join(f"{k:>7}" for k in keys) + "   starts")
            for method in methods:
                if not per_method[method]:
                    continue
                total = merge(per_method[method])
                cells = [
                    f"{np.mean(np.array(total.basin[k]) < limit):7.2f}" if total.basin[k] else "      -"
                    for k in keys
                ]
                print(f"{method:10} " + " ".join(cells) + f"   {len(total.basin[keys[0]])} per offset")
        for method in methods:
            if per_method[method]:
                total = merge(per_method[method])
                fps = 1000.0 / statistics.median(total.ms) if total.ms else float("nan")
                print(
                    f"{method:10} all motions: mouth {_cm(total.mouth, 'median')} / "
                    f"{_cm(total.mouth, 'max')} cm, "
                    f"track {_cm(total.track, 'median')} / {_cm(total.track, 'max')} cm, "
                    f"{statistics.median(total.ms):.1f} ms per frame ({fps:.0f} FPS, one core)"
                )


if __name__ == "__main__":
    main()
