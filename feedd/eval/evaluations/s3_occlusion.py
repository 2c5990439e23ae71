"""s3-occlusion: the drinking paper's Table I, recall and MAE of the mouth when a rectangle around it
is masked, over six simulated people (their head motions), at 4 Hz.

A run is one person: a fresh sim world (the sim's ``pybullet`` driver, found by its entry point) whose
head moves as one of the sim's six head motions, seeded seed + i. The scene camera renders at the
paper's 4 Hz with the arm at home; the first frame (unoccluded) calibrates the per-user offset u
(feedd/vision/occluded_mouth.py), then every frame has a rectangle of MASK_W x MASK_H around the true
mouth blacked out, in colour and in depth (no return), as a cup at the lips would leave it, and the
estimator's mouth is compared with the sim's true mouth. Recall: the share of frames with a mouth.
"""

from __future__ import annotations

import asyncio
import statistics
from pathlib import Path

import numpy as np

from feedd.eval.registry import EvalOptions, Evaluation, Report, RunKwargs, RunResult, Table
from feedd.eval.report import fmt

MOTIONS = ("still", "drift", "look_around", "lean_in", "nod", "turn_away")
FRAME_HZ = 4.0  # the paper's reduced frame rate
FRAMES = 60  # per person: 15 s of head motion (the paper: about 2 min each, 381-448 frames)
MASK_W, MASK_H = 0.07, 0.045  # m at the mouth: a cup's rim, as in the paper's Fig. 5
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


async def _person(seed: int, motion: str, frames: int) -> RunResult:
    from feedd.drivers.protocol import DriverOptions, Frame
    from feedd.drivers.registry import load_driver_factory
    from feedd.errors import BadInput
    from feedd.vision.geometry import base_to_camera, project
    from feedd.vision.occluded_mouth import OccludedMouth

    settings = {"head_motion": motion, "scene_camera": {"rate_hz": 0.0}, "spoon_camera": {"rate_hz": 0.0}}
    driver = await load_driver_factory("pybullet")(
        DriverOptions(realtime=False, seed=seed, settings=settings)
    )
    truth = driver.truth
    assert truth is not None, "the sim driver gives ground truth"
    camera = driver.cameras["scene"]
    estimator = OccludedMouth()
    errors: list[float] = []
    missed = 0
    calibrated = False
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
                    estimator.calibrate(frame)
                    calibrated = True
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
            estimate = estimator.estimate(masked)
            taken += 1
            if estimate is None:
                missed += 1
            else:
                errors.append(float(np.linalg.norm(estimate.position - mouth)))
    finally:
        camera.set_rate(0.0)
        await driver.close()
    return {"frames": taken, "missed": missed, "errors_m": errors, "calibrated": calibrated}


def run(seed: int, motion: str, frames: int) -> RunResult:
    return asyncio.run(_person(seed, motion, frames))


def report(options: EvalOptions, plan_: list[RunKwargs], results: list[RunResult]) -> Report:
    rows = []
    figures: dict[str, object] = {}
    for i, (k, r) in enumerate(zip(plan_, results, strict=True)):
        subject = f"P{i + 1}"
        recall = 100.0 * (r["frames"] - r["missed"]) / r["frames"] if r["frames"] else None
        cm = [100.0 * e for e in r["errors_m"]]
        mae = f"{statistics.mean(cm):.2f} ± {statistics.pstdev(cm):.2f}" if cm else "n/a"
        paper = PAPER.get(subject)
        rows.append(
            (
                subject,
                k["motion"].replace("_", " "),
                str(r["frames"]),
                fmt(recall, 1),
                mae,
                "n/a" if paper is None else f"{paper[0]} / {paper[1]:.1f} / {paper[2]:.2f} ± {paper[3]:.2f}",
            )
        )
        figures[subject] = {
            "motion": k["motion"],
            "recall_pct": recall,
            "mae_cm": statistics.mean(cm) if cm else None,
        }
    table = Table(
        (
            "subject",
            "sim head motion",
            "frames",
            "sim recall (%)",
            "sim MAE (cm)",
            "paper: frames / recall % / MAE cm",
        ),
        tuple(rows),
    )

    def plot(path: Path) -> None:
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(7, 3.8))
        data = [[100.0 * e for e in r["errors_m"]] or [float("nan")] for r in results]
        ax.boxplot(data, tick_labels=[f"P{i + 1}\n{k['motion']}" for i, k in enumerate(plan_)])
        ax.set_ylabel("mouth error under the mask (cm)")
        ax.set_title("Mouth under a masked rectangle, per simulated person (as Table I)")
        fig.tight_layout()
        fig.savefig(path, dpi=110)
        plt.close(fig)

    notes = (
        f"{FRAMES} frames per person at {FRAME_HZ:g} Hz after one unoccluded calibration frame; a "
        f"{100 * MASK_W:.0f} cm x {100 * MASK_H:.1f} cm rectangle around the true mouth is blacked out "
        "in colour and depth. Error: 3-D distance to the sim's true mouth (the paper: to the unoccluded "
        "detection).",
        "The six people share the sim's one face photograph; they differ in head motion and seed.",
    )
    return Report((("Mouth under occlusion", table),), plot, notes, figures)


EVALUATION = Evaluation(
    name="s3-occlusion",
    title="mouth recall and MAE under a masked rectangle, six simulated people",
    source="autonomous robotic assistant for drinking, Table I",
    default_runs=6,
    plan=plan,
    run=run,
    report=report,
)
