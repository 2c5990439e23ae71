"""The mouth estimate at the moment the spoon arrives, under every head motion: old estimate vs new.

    .venv/bin/python bench/bench_tracking.py [--seeds 41 42] [--arrivals 6] [--scene-hz 5]
                                             [--motions still drift look_around lean_in]

The real sim (lockstep, DIRECT), its scene camera, the real MouthFinder, and the real motion
(feedd.motion.motion.Motion toward feedd.motion.delivery.tracking_goal, 60 Hz ticks) bring the spoon
from the stand-off to ``distance_to_mouth`` in front of the tracked mouth, again and again, with a pause
of a random length at the stand-off so the arrivals fall on every phase of the head's motion. At each
arrival (the motion reached its goal) it records the distance from the sim's true mouth of:

- new: the estimate the approach aims at (the track predicted to the tick: MouthFinder.predicted);
- old: the estimate the runtime gave before it (an alpha-beta filter of the same frames' mouths, at its
  frame's time, not moved forward by its age: feedd.vision.track_filter).

The spoon follows the new estimate; the old one is scored at the same moments. A detection is applied
``--latency`` s of sim time after its frame (the finder runs off the loop). The seeds here are not the
ones the tracker's defaults were chosen on (those were synthetic tracks in tests/); pass others.

It also prints the scene camera's cost (wall seconds per sim second, with the arm moving), mouth
estimates per second the approach could read (one per tick with a fresh estimate) and detections per
second. Medians and worst per head motion.
"""

from __future__ import annotations

import argparse
import asyncio
import dataclasses
import math
import statistics
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from feedd.config import Config, load_config
from feedd.drivers.protocol import Driver, DriverOptions, FloatArray, Frame
from feedd.motion.delivery import DeliveryGeometry, pose_in_front, tracking_goal
from feedd.motion.limits import SpeedProfile, Workspace
from feedd.motion.motion import Motion, MotionParams, MotionResult, fixed_goal
from feedd.runtime.perception import tracker_params
from feedd.vision.mouth_finder import MouthFinder, MouthFinderParams
from feedd.vision.mouth_tracker import MouthTracker, MouthTrackerParams
from feedd.vision.track_filter import AlphaBetaFilter
from sim.driver import create_driver

MOTIONS = ("still", "drift", "look_around", "lean_in")


@dataclass
class Run:
    new_errors: list[float] = field(default_factory=list)  # m, at each arrival
    old_errors: list[float] = field(default_factory=list)
    spoon_to_mouth: list[float] = field(default_factory=list)  # m, tool point to the true mouth
    failed: list[str] = field(default_factory=list)  # approaches that did not reach (why)
    sim_s: float = 0.0
    wall_s: float = 0.0
    estimate_ticks: int = 0  # ticks with a fresh predicted estimate
    detections: int = 0
    frames: int = 0
    gated: int = 0
    tried: dict[str, list[float]] = field(default_factory=dict)  # --try tracker settings: errors at arrival


class Bench:
    """One sim world, one tracker, the approach repeated."""

    def __init__(
        self, driver: Driver, config: Config, latency: float, seed: int, tries: dict[str, MouthTrackerParams]
    ) -> None:
        self.driver = driver
        self.config = config
        self.latency = latency
        self.rng = np.random.default_rng(seed)
        self.finder = MouthFinder(MouthFinderParams(tracking=tracker_params(config)))
        self.old = AlphaBetaFilter()
        self.old_position: FloatArray | None = None
        self.pending: list[Frame] = []
        self.last_sequence = -1
        self.dt = 1.0 / config.control.tick_hz
        self.run = Run()
        # Other tracker settings fed the same measurements, scored at the same arrivals (the spoon
        # follows the configured one).
        self.tries = {name: MouthTracker(params) for name, params in tries.items()}
        self.run.tried = {name: [] for name in tries}
        s = config.meal
        self.geometry = DeliveryGeometry(stand_off=s.stand_off_m, distance_to_mouth=s.distance_to_mouth_m)
        self.speed = SpeedProfile(
            far_speed=s.speed_far_mps, near_speed=s.speed_near_mps, far_distance=s.near_face_m
        )
        self.workspace = Workspace(
            lower=config.safety.workspace_min,
            upper=config.safety.workspace_max,
            base_keepout_radius=config.safety.base_keep_away_m,
        )
        self.home_q = np.array(config.poses.home_joints, dtype=float)

    def now(self) -> float:
        return self.driver.clock.now()

    def _perceive(self) -> None:
        camera = self.driver.cameras["scene"]
        frame = camera.latest()
        if frame is not None and frame.sequence != self.last_sequence:
            self.last_sequence = frame.sequence
            self.pending.append(frame)
            self.run.frames += 1
        while self.pending and self.pending[0].stamp + self.latency <= self.now():
            frame = self.pending.pop(0)
            estimate = self.finder.update(frame)
            if estimate is not None:
                measured = estimate.measured_position
                self.old_position = self.old.update(measured, estimate.stamp)[0]
                for tracker in self.tries.values():
                    tracker.update(measured, estimate.stamp)
                self.run.gated += estimate.outlier
                self.run.detections += not estimate.outlier
        if self.finder.predicted(self.now(), max_age=self.config.safety.mouth_max_age_s) is not None:
            self.run.estimate_ticks += 1

    def mouth(self, now: float) -> FloatArray | None:
        found = self.finder.predicted(
            now, max_age=self.config.safety.mouth_max_age_s, lead=self.config.vision.mouth_tracker.lead_s
        )
        if found is None:
            if self.finder.latest(now, max_age=math.inf) is None:
                return np.array(self.config.poses.delivery_fallback)  # never seen: the taught mouth
            return None
        return found[0].position

    async def move(self, motion: Motion) -> MotionResult | None:
        arm = self.driver.arm
        while not motion.done:
            self._perceive()
            step = motion.step(arm.joint_state().positions, self.now())
            if step.done:
                arm.heartbeat()
            else:
                arm.command_joints(step.q_command)
            await self.driver.clock.advance(self.dt)
        return motion.result

    def motion(self, name: str, goal: object, lost_grace: float = 5.0) -> Motion:
        return Motion(
            name,
            self.driver.arm.kinematics,
            goal,  # type: ignore[arg-type]
            workspace=self.workspace,
            speed=self.speed,
            params=MotionParams(
                timeout=self.config.safety.motion_timeout_s,
                stall_window=self.config.safety.stall_s,
                goal_lost_grace=lost_grace,
                control_period=self.dt,
            ),
            face=lambda _now: self.mouth(self.now()),
            preferred_posture=self.home_q,
        )

    async def hold(self, seconds: float) -> None:
        end = self.now() + seconds
        while self.now() < end:
            self._perceive()
            self.driver.arm.heartbeat()
            await self.driver.clock.advance(self.dt)

    async def arrivals(self, count: int) -> Run:
        assert self.driver.truth is not None
        await self.driver.arm.enable()
        start_wall, start_sim = time.perf_counter(), self.now()
        await self.hold(1.0)  # the first frames start the track
        for _ in range(count):
            s = self.config.meal
            result = await self.move(
                self.motion("to_standoff", tracking_goal(self.mouth, s.stand_off_m, self.geometry))
            )
            if result is not MotionResult.REACHED:
                self.run.failed.append(f"to_standoff {result}")
                continue
            await self.hold(float(self.rng.uniform(0.0, 3.0)))
            result = await self.move(
                self.motion("approach", tracking_goal(self.mouth, s.distance_to_mouth_m, self.geometry))
            )
            truth = self.driver.truth.mouth_position()
            if result is not MotionResult.REACHED:
                self.run.failed.append(f"approach {result}")
            else:
                new = self.finder.predicted(self.now(), max_age=math.inf)
                tool = self.driver.arm.kinematics.tool_pose(self.driver.arm.joint_state().positions)[:3, 3]
                if new is not None and self.old_position is not None:
                    self.run.new_errors.append(float(np.linalg.norm(new[0].position - truth)))
                    self.run.old_errors.append(float(np.linalg.norm(self.old_position - truth)))
                    self.run.spoon_to_mouth.append(float(np.linalg.norm(tool - truth)))
                    for name, tracker in self.tries.items():
                        tried = tracker.predict(self.now(), self.config.vision.mouth_tracker.lead_s)
                        if tried is not None:
                            self.run.tried[name].append(float(np.linalg.norm(tried.position - truth)))
            await self.hold(0.3)
            back = pose_in_front(truth, s.stand_off_m, self.geometry)
            await self.move(self.motion("back_off", fixed_goal(*back)))
        self.run.sim_s = self.now() - start_sim
        self.run.wall_s = time.perf_counter() - start_wall
        return self.run


async def one_run(
    motion: str,
    seed: int,
    scene_hz: float,
    arrivals: int,
    latency: float,
    tries: dict[str, MouthTrackerParams],
) -> Run:
    config = load_config()  # FEEDD_VISION__MOUTH_TRACKER__* variables change the tracker the spoon follows
    settings = {
        "head_motion": motion,
        "grain_count": 1,  # the bowl is not visited: one grain (none is refused) to step
        "spoon_camera": {"rate_hz": 0.0},
        "scene_camera": {"rate_hz": scene_hz},
    }
    driver = await create_driver(DriverOptions(realtime=False, seed=seed, settings=settings))
    try:
        return await Bench(driver, config, latency, seed, tries).arrivals(arrivals)
    finally:
        await driver.close()


def cm(values: list[float], how: str) -> str:
    if not values:
        return "   -  "
    value = statistics.median(values) if how == "median" else max(values)
    return f"{100 * value:5.2f}"


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--seeds", type=int, nargs="+", default=[41, 42])
    parser.add_argument("--arrivals", type=int, default=6, help="approaches per seed and head motion")
    parser.add_argument("--scene-hz", type=float, nargs="+", default=[5.0])
    parser.add_argument("--motions", nargs="+", default=list(MOTIONS))
    parser.add_argument("--latency", type=float, default=0.03, help="s of sim time from frame to estimate")
    parser.add_argument(
        "--try",
        dest="tries",
        nargs="*",
        default=[],
        metavar="ACCEL:EXTRAP",
        help="also score trackers with this acceleration std (m/s^2) and max extrapolation (s)",
    )
    args = parser.parse_args()
    base = tracker_params(load_config())
    tries = {
        t: dataclasses.replace(
            base, acceleration_std_mps2=float(t.split(":")[0]), max_extrapolation_s=float(t.split(":")[1])
        )
        for t in args.tries
    }
    print(
        f"seeds {args.seeds}, {args.arrivals} arrivals each, latency {1000 * args.latency:.0f} ms; "
        "estimate error at arrival, cm (median / worst); spoon = tool point to the true mouth"
    )
    print(
        f"{'scene Hz':>8} {'head motion':12} {'n':>3} {'old med':>7} {'old max':>7} {'new med':>7} "
        f"{'new max':>7} {'spoon med':>9} {'wall/sim':>8} {'est/s':>6} {'det/s':>6} {'gated':>5} failed"
    )
    for hz in args.scene_hz:
        for motion in args.motions:
            runs = [
                asyncio.run(one_run(motion, seed, hz, args.arrivals, args.latency, tries))
                for seed in args.seeds
            ]
            new = [e for r in runs for e in r.new_errors]
            old = [e for r in runs for e in r.old_errors]
            spoon = [e for r in runs for e in r.spoon_to_mouth]
            sim_s = sum(r.sim_s for r in runs)
            wall_s = sum(r.wall_s for r in runs)
            failed = [f for r in runs for f in r.failed]
            print(
                f"{hz:8g} {motion:12} {len(new):3d} {cm(old, 'median'):>7} {cm(old, 'max'):>7} "
                f"{cm(new, 'median'):>7} {cm(new, 'max'):>7} {cm(spoon, 'median'):>9} "
                f"{wall_s / sim_s:8.2f} {sum(r.estimate_ticks for r in runs) / sim_s:6.1f} "
                f"{sum(r.detections for r in runs) / sim_s:6.1f} {sum(r.gated for r in runs):5d} "
                f"{', '.join(failed) or '-'}",
                flush=True,
            )
            for name in tries:
                errors = [e for r in runs for e in r.tried[name]]
                print(
                    f"{'':8} {'  try ' + name:12} {len(errors):3d} {'':15} "
                    f"{cm(errors, 'median'):>7} {cm(errors, 'max'):>7}"
                )


if __name__ == "__main__":
    main()
