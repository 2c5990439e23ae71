"""Fit portion control's f2D and f3D (food area / volume at the stop -> grams) on real sim scoops.

    .venv/bin/python bench/fit_portion.py [--food rice] [--scoops 24] [--seeds 11 12] [--speed 0.015]
                                          [--save trials.json | --load trials.json] [--write]

The paper's procedure (Sec. 5): scoop at Eq. 3's constant speed V, stop when the estimate passes a
threshold, lift, weigh; f is the curve from the measure at the stop to the grams weighed. Here each
scoop is the demonstrated scoop (feedd/data/scoop_demo.json) re-timed to V (feedd.motion.scoop's
``constant_speed_demo``, as the feed flow does), followed with the sim's IK at 60 Hz with the spoon
camera's RGB-D at the flow's portion rate. Every frame gets both measures (2D food area, 3D food
volume against pcd_init of the empty spoon); half the scoops stop on an area threshold and half on a
volume threshold, each drawn uniformly up to what a whole scoop reached. A stopped scoop lifts as the
flow lifts it (``lift_after_stop``), then the true grams on the spoon are read above the bowl and the
spoon is tipped out over the bowl. Scoops that ran to their end without reaching the threshold are
reported and left out of the fit (they are the flow's "ended short").

Both measures at every stop go into both fits (the volume at an area-triggered stop is still a volume
at a stop). ``fit_monotone`` refuses a curve whose grams fall with the measure, with the reason; the
held-out check fits on the even trials and reports the odd ones. ``--write`` stores the fit in
feedd/data/portion_<food>.json, with the seeds: check it on other seeds (feedd demo --portion 2d).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from feedd.config import load_config
from feedd.drivers.protocol import Driver, DriverOptions, Frame
from feedd.errors import BadInput
from feedd.motion.rotations import pose_matrix
from feedd.motion.scoop import (
    ScoopReplay,
    StoppableScoopGoal,
    collection_window,
    constant_speed_demo,
    level_drag_demo,
    lift_after_stop,
    load_scoop_demo,
)
from feedd.vision.portion import (
    cylinder_in_camera,
    empty_spoon_cloud,
    fit_monotone,
    food_area,
    food_volume,
    spoon_head_mask,
)
from feedd.vision.portion.stored import calibration_path

TICK_S = 1.0 / 60.0  # the control loop's tick


@dataclass
class Trial:
    seed: int
    index: int
    trigger: str  # "2d" or "3d": which measure the threshold was on; "run" for a whole scoop
    threshold: float
    stopped: bool
    area_px: float  # at the stop (or the largest seen, when it ran to its end)
    volume_cm3: float
    grams: float  # true grams on the lifted spoon above the bowl
    stop_s: float  # s into the scoop


async def _capture(driver: Driver, after: float) -> Frame:
    camera = driver.cameras["spoon"]
    while True:
        frame = camera.latest()
        if frame is not None and frame.stamp > after:
            return frame
        await driver.clock.advance(TICK_S)


async def scoops_on_seed(
    food: str,
    count: int,
    seed: int,
    speed: float,
    rate_hz: float,
    whole_first: bool,
    series: list[tuple[float, float, float, float, float]] | None = None,
) -> list[Trial]:
    from sim.driver import create_driver
    from sim.ik import solve_pose
    from sim.scoop_demo import move_to_pose
    from sim.spoon_dataset import check_poses, collector_settings, hold, scoop_point, tipped

    config = load_config(environ={})
    portion = config.vision.portion
    poses, _ = check_poses(food)
    driver = await create_driver(DriverOptions(realtime=False, seed=seed, settings=collector_settings(food)))
    rng = np.random.default_rng(seed)
    demo = constant_speed_demo(level_drag_demo(load_scoop_demo()), speed)
    kin = driver.arm.kinematics
    camera = driver.cameras["spoon"]
    trials: list[Trial] = []
    try:
        await driver.arm.enable()
        await move_to_pose(driver, poses.above_bowl, 1.5)
        await hold(driver, 0.3)
        camera.set_rate(rate_hz)
        empty = await _capture(driver, driver.clock.now())
        camera.set_rate(0.0)
        assert empty.depth is not None, "the sim's spoon camera gives depth"
        tool = kin.tool_pose(driver.arm.joint_state().positions)
        camera_in_tool = np.linalg.inv(tool) @ empty.camera_pose
        cylinder = cylinder_in_camera(
            portion.cylinder_center_in_tool,
            (0.0, 0.0, 1.0),
            portion.cylinder_radius_m,
            portion.cylinder_height_m,
            camera_in_tool,
        )
        head = spoon_head_mask(empty.rgb)
        cloud = empty_spoon_cloud(empty.depth, empty.intrinsics, cylinder)
        armed_from, armed_until = collection_window(demo)
        # Thresholds are drawn between the least and the most a whole scoop showed once it was past its
        # insertion (the flow stops no scoop before that: PortionWatch.armed_from_s).
        ranges = {"2d": (0.3 * head.tool_area_px, 0.9 * head.tool_area_px), "3d": (0.5, 6.0)}
        for index in range(count):
            whole = whole_first and index == 0
            trigger = "run" if whole else ("2d" if index % 2 == 0 else "3d")
            threshold = math.inf if whole else float(rng.uniform(*ranges[trigger]))
            armed_areas: list[float] = []
            armed_volumes: list[float] = []

            point = scoop_point(poses, rng)
            replay = ScoopReplay(demo, point, 1.0)
            goal = StoppableScoopGoal(replay)
            q = await move_to_pose(driver, pose_matrix(*replay.start_pose()), 1.5)
            camera.set_rate(rate_hz)
            start = driver.clock.now()
            goal(start)
            last_stamp = start
            best_area = best_volume = 0.0
            stop_area = stop_volume = math.nan
            while not goal.finished(driver.clock.now()):
                position, quaternion = goal(driver.clock.now())
                q = solve_pose(kin, pose_matrix(position, quaternion), q, max_iterations=30, strict=False)
                driver.arm.command_joints(q)
                await driver.clock.advance(TICK_S)
                frame = camera.latest()
                if frame is None or frame.stamp <= last_stamp or frame.depth is None:
                    continue
                last_stamp = frame.stamp
                area = float(food_area(frame.rgb, head))
                try:
                    volume = food_volume(frame.depth, cloud)
                except BadInput:
                    volume = math.nan
                armed = armed_from <= goal.schedule_time(frame.stamp) <= armed_until
                if armed:
                    armed_areas.append(area)
                    armed_volumes.append(float(np.nan_to_num(volume)))
                best_area, best_volume = max(best_area, area), max(best_volume, np.nan_to_num(volume))
                if series is not None and whole and driver.truth is not None:
                    tilt = float(np.degrees(np.arccos(np.clip(kin.tool_pose(q)[2, 2], -1, 1))))
                    series.append((frame.stamp - start, area, volume, driver.truth.grams_on_spoon(), tilt))
                measure = area if trigger == "2d" else volume
                if armed and not goal.stopped and measure >= threshold:
                    goal.stop(driver.clock.now(), "threshold")
                    stop_area, stop_volume = area, volume
            camera.set_rate(0.0)
            if goal.stopped:
                tool = kin.tool_pose(driver.arm.joint_state().positions)
                turn, rise = lift_after_stop(tool[:3, 3], demo)
                await move_to_pose(driver, pose_matrix(*turn), 1.0)
                await move_to_pose(driver, pose_matrix(*rise), 1.0)
            else:
                stop_area, stop_volume = best_area, best_volume
            await move_to_pose(driver, poses.above_bowl, 1.0)
            await hold(driver, 0.5)
            grams = float(driver.truth.grams_on_spoon()) if driver.truth is not None else math.nan
            if whole and armed_areas:
                ranges = {
                    "2d": (min(armed_areas), max(armed_areas)),
                    "3d": (min(armed_volumes), max(armed_volumes)),
                }
                print(f"  thresholds drawn in: {ranges}")
            stop_s = (goal.stopped_at - start) if goal.stopped_at is not None else replay.duration
            trial = Trial(
                seed, index, trigger, threshold, goal.stopped, stop_area, stop_volume, grams, stop_s
            )
            trials.append(trial)
            print(
                f"  seed {seed} scoop {index:2d} {trigger:3s} threshold {threshold:7.2f}: "
                f"{'stopped' if goal.stopped else 'ran out'} at {stop_s:5.2f} s, area {stop_area:6.0f} px, "
                f"volume {stop_volume:5.2f} cm3 -> {grams:5.2f} g",
                flush=True,
            )
            await move_to_pose(driver, tipped(poses.above_bowl), 1.0)
            await hold(driver, 0.6)
            await move_to_pose(driver, poses.above_bowl, 1.0)
    finally:
        camera.set_rate(0.0)
        await driver.close()
    return trials


def fit_report(trials: list[Trial]) -> dict[str, object]:
    """Fit f2D and f3D on the stopped trials; the held-out error on every other trial."""
    used = [t for t in trials if t.stopped and math.isfinite(t.volume_cm3) and math.isfinite(t.grams)]
    grams = np.array([t.grams for t in used])
    out: dict[str, object] = {"trials": len(trials), "stopped": len(used)}
    for key, unit, values in (
        ("f2d", "px", np.array([t.area_px for t in used])),
        ("f3d", "cm3", np.array([t.volume_cm3 for t in used])),
    ):
        try:
            full = fit_monotone(values, grams, unit=unit)
            half = fit_monotone(values[::2], grams[::2], unit=unit)
        except BadInput as exc:
            print(f"  {key}: refused: {exc.message}")
            out[key] = None
            continue
        predicted = np.array([half.grams(v) for v in values[1::2]])
        truth = np.maximum(
            grams[1::2], 0.5
        )  # relative to at least half a gram: an empty stop is not infinitely off
        error = np.abs(predicted - grams[1::2]) / truth
        r = float(np.corrcoef(values, grams)[0, 1]) if len(used) > 2 else math.nan
        print(
            f"  {key}: {len(used)} stops, r {r:.3f}; fitted on the even, the odd: mean |error| "
            f"{100 * error.mean():.1f} %, worst {100 * error.max():.1f} %; knots "
            f"{np.round(full.knots_x, 2).tolist()} -> {np.round(full.knots_grams, 2).tolist()}"
        )
        out[key] = {
            **full.as_config(),
            "held_out_mean_error": round(float(error.mean()), 4),
            "held_out_worst_error": round(float(error.max()), 4),
            "r": round(r, 4),
        }
    out["capacity_grams"] = round(float(grams.max()), 3) if used else 0.0
    return out


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--food", default="rice")
    parser.add_argument("--scoops", type=int, default=24, help="scoops per seed (the first runs whole)")
    parser.add_argument("--seeds", type=int, nargs="+", default=[11, 12])
    parser.add_argument("--speed", type=float, default=None, help="Eq. 3's V, m/s (default: the config's)")
    parser.add_argument("--save", default=None, help="write the trials to this JSON file")
    parser.add_argument("--load", default=None, help="refit trials saved with --save")
    parser.add_argument("--series", action="store_true", help="print the first (whole) scoop frame by frame")
    parser.add_argument(
        "--write", action="store_true", help="store the fit in feedd/data/portion_<food>.json"
    )
    args = parser.parse_args()
    config = load_config(environ={})
    speed = args.speed or config.meal.portion_speed_mps
    started = time.perf_counter()
    if args.load:
        trials = [Trial(**row) for row in json.loads(Path(args.load).read_text())["trials"]]
    else:
        trials = []
        series: list[tuple[float, float, float, float, float]] | None = [] if args.series else None
        for seed in args.seeds:
            trials += asyncio.run(
                scoops_on_seed(
                    args.food, args.scoops, seed, speed, config.vision.portion.rate_hz, True, series
                )
            )
        for t, area, volume, grams, tilt in series or []:
            print(
                f"  t {t:5.2f} s  area {area:5.0f} px  volume {volume:5.2f} cm3  {grams:5.2f} g  "
                f"tilt {tilt:4.1f}"
            )
    wall = time.perf_counter() - started
    print(f"{len(trials)} scoops of {args.food} at {1000 * speed:.0f} mm/s in {wall:.0f} s")
    if args.save:
        Path(args.save).write_text(json.dumps({"trials": [asdict(t) for t in trials]}, indent=1))
    report = fit_report(trials)
    if not args.write:
        return
    if report.get("f2d") is None:
        raise SystemExit("f2D was refused: nothing written")
    seeds = sorted({t.seed for t in trials})
    document = {
        "food": args.food,
        "camera": [160, 120],
        "speed_mps": speed,
        "capacity_grams": report["capacity_grams"],
        "f2d": report["f2d"],
        "f3d": report["f3d"],
        "fit": {
            "command": f"python bench/fit_portion.py --food {args.food} --scoops {args.scoops} "
            f"--seeds {' '.join(map(str, seeds))} --write",
            "seeds": seeds,
            "scoops": report["trials"],
            "stopped": report["stopped"],
            "note": "stops at thresholds drawn up to a whole scoop's measure; measure at the stop -> true "
            "grams on the lifted spoon (the sim's ground truth)",
        },
    }
    path = calibration_path(args.food)
    path.write_text(json.dumps(document, indent=1) + "\n")
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
