"""s3-occlusion: the drinking paper's Table I, recall and MAE of the mouth when a rectangle around it
is masked, over six simulated people (their head motions), at 4 Hz.

A run is one person: a fresh sim world (the sim's ``pybullet`` driver, found by its entry point) whose
head moves as one of the sim's six head motions, seeded seed + i. The scene camera renders at the
paper's 4 Hz with the arm at home; the first frame (unoccluded) calibrates the per-user offset u
(feedd/vision/occluded_mouth.py), then every frame has a rectangle of MASK_W x MASK_H around the true
mouth blacked out, in colour and in depth (no return), as a cup at the lips would leave it, and the
estimator's mouth is compared with the sim's true mouth. Recall: the share of frames with a mouth.

Three estimators see the same masked frames:
- plane: the drinking paper's (feedd/vision/occluded_mouth.py), the mouth on the face plane;
- icp: the feeding paper's head tracker (feedd/vision/head_tracker.py) with a model of the head built
  from the calibration frame, registered by ICP frame to frame;
- do: the same tracker with Discriminative Optimization and the model its maps were learned on
  (feedd/data/head_do_maps.npz, bench/fit_head_do.py), posed on the calibration frame.
"""

from __future__ import annotations

import asyncio
import dataclasses
import math
import statistics
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from feedd.errors import BadInput
from feedd.eval.registry import EvalOptions, Evaluation, Report, RunKwargs, RunResult, Table
from feedd.eval.report import fmt

MOTIONS = ("still", "drift", "look_around", "lean_in", "nod", "turn_away")
FRAME_HZ = 4.0  # the paper's reduced frame rate
FRAMES = 60  # per person: 15 s of head motion (the paper: about 2 min each, 381-448 frames)
MASK_W, MASK_H = 0.07, 0.045  # m at the mouth: a cup's rim, as in the paper's Fig. 5
# "a+b": a's mouth, b's where a has none (its time: the two's, the same frame's work)
ESTIMATORS = ("plane", "icp", "do", "plane+icp", "plane+do")
PAPER = {  # subject: (frames, recall %, MAE cm, its std)
    "P1": (430, 99.8, 0.26, 0.21),
    "P2": (381, 86.6, 0.94, 0.94),
    "P3": (434, 97.7, 0.50, 0.39),
    "P4": (448, 92.9, 0.35, 0.28),
    "P5": (444, 96.4, 0.35, 0.30),
    "P6": (384, 98.2, 0.70, 0.61),
}


def plan(options: EvalOptions) -> list[RunKwargs]:
    return [
        {"seed": options.seed + i, "motion": MOTIONS[i % len(MOTIONS)], "frames": FRAMES}
        for i in range(options.runs)
    ]


def mask_mouth(rgb: np.ndarray, depth: np.ndarray, pixel: np.ndarray, half_px: tuple[int, int]) -> None:
    """Black out (and remove the depth of) the rectangle of half sizes ``half_px`` around ``pixel``."""
    u, v = round(pixel[0]), round(pixel[1])
    hw, hh = half_px
    top, bottom = max(0, v - hh), min(rgb.shape[0], v + hh + 1)
    left, right = max(0, u - hw), min(rgb.shape[1], u + hw + 1)
    rgb[top:bottom, left:right] = 0
    depth[top:bottom, left:right] = 0.0


@dataclass
class _Score:
    """One estimator on one person: frames without a mouth, errors of the others (and when: s after
    the calibration frame), compute time per frame."""

    missed: int = 0
    errors_m: list[float] = field(default_factory=list)
    times_s: list[float] = field(default_factory=list)
    ms: list[float] = field(default_factory=list)


async def _person(seed: int, motion: str, frames: int) -> RunResult:
    import time

    from feedd.drivers.protocol import DriverOptions, FloatArray, Frame
    from feedd.drivers.registry import load_driver_factory
    from feedd.vision.geometry import base_to_camera, project
    from feedd.vision.head_registration import load_do_maps
    from feedd.vision.head_tracker import HeadTracker, do_registrar
    from feedd.vision.occluded_mouth import OccludedMouth

    settings = {"head_motion": motion, "scene_camera": {"rate_hz": 0.0}, "spoon_camera": {"rate_hz": 0.0}}
    driver = await load_driver_factory("pybullet")(
        DriverOptions(realtime=False, seed=seed, settings=settings)
    )
    truth = driver.truth
    assert truth is not None, "the sim driver gives ground truth"
    camera = driver.cameras["scene"]
    plane = OccludedMouth()
    maps = load_do_maps()
    trackers: dict[str, HeadTracker] = {}
    scores = {name: _Score() for name in ESTIMATORS}
    calibrated = False
    calibrated_at = 0.0
    try:
        camera.set_rate(FRAME_HZ)
        taken = 0
        last = -1.0
        while taken < frames:
            await driver.clock.advance(1.0 / FRAME_HZ)
            frame = camera.latest()
            if frame is None or frame.depth is None or frame.stamp <= last:
                continue
            last = frame.stamp
            mouth = truth.mouth_position()
            if not calibrated:
                try:
                    plane.calibrate(frame)
                    trackers["icp"] = HeadTracker.from_frame(frame)
                    trackers["do"] = HeadTracker(maps.model, do_registrar(maps))
                    if trackers["do"].update(frame) is None:  # posed from this frame's landmarks
                        raise BadInput("DO did not converge on the calibration frame")
                    calibrated, calibrated_at = True, frame.stamp
                except BadInput:
                    pass  # no face yet (the head turned away): the next frame
                continue
            in_camera = base_to_camera(mouth, frame.camera_pose)
            pixel = project(in_camera, frame.intrinsics)
            scale = frame.intrinsics.fx / float(in_camera[2])
            half = (max(1, round(scale * MASK_W / 2)), max(1, round(scale * MASK_H / 2)))
            rgb, depth = frame.rgb.copy(), frame.depth.copy()
            mask_mouth(rgb, depth, pixel, half)
            masked = Frame(rgb, depth, frame.stamp, frame.intrinsics, frame.camera_pose, frame.sequence)
            taken += 1
            found_by: dict[str, FloatArray | None] = {}
            for name in ESTIMATORS:  # the parts of "a+b" come before it
                score = scores[name]
                began = time.perf_counter()
                if "+" in name:
                    first, second = name.split("+")
                    position = found_by[first] if found_by[first] is not None else found_by[second]
                    score.ms.append(scores[first].ms[-1] + scores[second].ms[-1])
                else:
                    if name == "plane":
                        found = plane.estimate(masked)
                        position = None if found is None else found.position
                    else:
                        fix = trackers[name].update(masked)
                        position = None if fix is None else fix.mouth
                    score.ms.append(1000.0 * (time.perf_counter() - began))
                found_by[name] = position
                if position is None:
                    score.missed += 1
                else:
                    score.errors_m.append(float(np.linalg.norm(position - mouth)))
                    score.times_s.append(round(frame.stamp - calibrated_at, 3))
    finally:
        camera.set_rate(0.0)
        await driver.close()
    return {
        "frames": taken,
        "calibrated": calibrated,
        "estimators": {name: dataclasses.asdict(score) for name, score in scores.items()},
    }


def run(seed: int, motion: str, frames: int) -> RunResult:
    return asyncio.run(_person(seed, motion, frames))


def _recall_mae(frames: int, score: dict[str, Any]) -> tuple[float | None, float | None, str]:
    """Recall (%), MAE (cm) and the cell "recall % / MAE ± std cm" of one estimator on one person."""
    recall = 100.0 * (frames - score["missed"]) / frames if frames else None
    cm = [100.0 * e for e in score["errors_m"]]
    mae = statistics.mean(cm) if cm else None
    cell = f"{fmt(recall, 1)} / " + (f"{mae:.2f} ± {statistics.pstdev(cm):.2f}" if cm else "n/a")
    return recall, mae, cell


def report(options: EvalOptions, plan_: list[RunKwargs], results: list[RunResult]) -> Report:
    for r in results:
        missing = [name for name in ESTIMATORS if name not in r.get("estimators", {})]
        if missing:  # saved by an older s3-occlusion (--report-only or --resume)
            raise BadInput(
                f"saved s3-occlusion runs lack the estimators {missing}: make the runs again "
                "(without --report-only or --resume)"
            )
    rows = []
    figures: dict[str, Any] = {}
    for i, (k, r) in enumerate(zip(plan_, results, strict=True)):
        subject = f"P{i + 1}"
        cells = []
        figures[subject] = {"motion": k["motion"], "frames": r["frames"]}
        for name in ESTIMATORS:
            recall, mae, cell = _recall_mae(r["frames"], r["estimators"][name])
            cells.append(cell)
            figures[subject][name] = {"recall_pct": recall, "mae_cm": mae}
        paper = PAPER.get(subject)
        rows.append(
            (
                subject,
                k["motion"].replace("_", " "),
                str(r["frames"]),
                *cells,
                "n/a" if paper is None else f"{paper[0]} / {paper[1]:.1f} / {paper[2]:.2f} ± {paper[3]:.2f}",
            )
        )
    table = Table(
        (
            "subject",
            "sim head motion",
            "frames",
            *(f"{name}: recall % / MAE cm" for name in ESTIMATORS),
            "paper: frames / recall % / MAE cm",
        ),
        tuple(rows),
    )
    overall_rows = []
    frames = sum(r["frames"] for r in results)
    for name in ESTIMATORS:
        score: dict[str, Any] = {
            "missed": sum(r["estimators"][name]["missed"] for r in results),
            "errors_m": [e for r in results for e in r["estimators"][name]["errors_m"]],
        }
        recall, mae, cell = _recall_mae(frames, score)
        errors = sorted(100.0 * e for e in score["errors_m"])
        worst = f"{errors[-1]:.2f}" if errors else "n/a"
        ms = [m for r in results for m in r["estimators"][name]["ms"]]
        median_ms = statistics.median(ms) if ms else None
        overall_rows.append((name, str(frames), cell, worst, fmt(median_ms, 1)))
        figures[name] = {"recall_pct": recall, "mae_cm": mae, "median_ms": median_ms}
    overall = Table(
        ("estimator", "frames", "recall % / MAE cm", "worst (cm)", "median ms a frame"), tuple(overall_rows)
    )

    def plot(path: Path) -> None:
        import matplotlib.pyplot as plt

        # Above: the spread per person and estimator (as Table I); below: the error over time, per person.
        fig = plt.figure(figsize=(11, 7.5))
        grid = fig.add_gridspec(2, max(1, len(results)), height_ratios=(1.3, 1.0))
        ax = fig.add_subplot(grid[0, :])
        width = 0.8 / len(ESTIMATORS)
        for j, name in enumerate(ESTIMATORS):
            data = [[100.0 * e for e in r["estimators"][name]["errors_m"]] or [float("nan")] for r in results]
            positions = [i + (j - (len(ESTIMATORS) - 1) / 2) * width for i in range(len(results))]
            box = ax.boxplot(data, positions=positions, widths=0.9 * width, patch_artist=True)
            for patch in box["boxes"]:
                patch.set_facecolor(f"C{j}")
            ax.plot([], [], color=f"C{j}", linewidth=6, label=name)
        ax.set_xticks(range(len(results)), [f"P{i + 1}\n{k['motion']}" for i, k in enumerate(plan_)])
        ax.set_ylabel("mouth error under the mask (cm)")
        ax.set_title("Mouth under a masked rectangle, per simulated person (as Table I)")
        ax.legend(ncol=len(ESTIMATORS), fontsize="small")
        first = None
        for i, (k, r) in enumerate(zip(plan_, results, strict=True)):
            over_time = fig.add_subplot(grid[1, i], sharey=first)
            first = first or over_time
            for j, name in enumerate(ESTIMATORS):
                score = r["estimators"][name]
                times: list[float] = []
                errors: list[float] = []
                for t, e in zip(score.get("times_s", []), score["errors_m"], strict=False):
                    if times and t - times[-1] > 1.5 / FRAME_HZ:  # frames without a mouth: a gap
                        times.append(math.nan)
                        errors.append(math.nan)
                    times.append(t)
                    errors.append(100.0 * e)
                over_time.plot(times, errors, color=f"C{j}", linewidth=0.9)
            over_time.set_title(f"P{i + 1} {k['motion']}", fontsize="small")
            over_time.set_xlabel("s", fontsize="small")
            over_time.tick_params(labelsize="small")
        if first is not None:
            first.set_ylabel("error over time (cm)")
        fig.tight_layout()
        fig.savefig(path, dpi=110)
        plt.close(fig)

    notes = (
        f"{FRAMES} frames per person at {FRAME_HZ:g} Hz after one unoccluded calibration frame; a "
        f"{100 * MASK_W:.0f} cm x {100 * MASK_H:.1f} cm rectangle around the true mouth is blacked out "
        "in colour and depth. Error: 3-D distance to the sim's true mouth (the paper: to the unoccluded "
        "detection).",
        "plane: the drinking paper's face plane (its Table I method); icp: the feeding paper's head "
        "tracker with the head modelled on the calibration frame, ICP frame to frame; do: the same with "
        "Discriminative Optimization and its learned maps' model; plane+icp, plane+do: the plane's mouth, "
        "the tracker's in the frames where the plane has none. A tracker that loses the head restarts "
        "from the face landmarks, which need the mouth's depth: under the mask it cannot.",
        "The six people share the sim's one face photograph; they differ in head motion and seed.",
    )
    return Report(
        (("Mouth under occlusion, per person", table), ("Per estimator, all people", overall)),
        plot,
        notes,
        figures,
    )


EVALUATION = Evaluation(
    name="s3-occlusion",
    title="mouth recall and MAE under a masked rectangle, six simulated people",
    source="autonomous robotic assistant for drinking, Table I",
    default_runs=6,
    plan=plan,
    run=run,
    report=report,
)
