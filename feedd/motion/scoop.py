"""The demonstrated scoop, replayed (vision-augmented robot feeding, "Learning from Demonstration").

The demo is the tool pose recorded while scooping, relative to the scoop point on the food surface.
The replay offsets it by the chosen scoop point, slows it down (the paper: to 1/5 of the demonstration
speed) and feeds it to the gradient planner as a goal that moves in time.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from feedd.errors import ConfigError
from feedd.motion.limits import SpeedProfile
from feedd.motion.rotations import quat_normalize, quat_to_matrix, slerp

FloatArray = NDArray[np.float64]

DEFAULT_DEMO_PATH = Path(__file__).resolve().parent.parent / "data" / "scoop_demo.json"
PAPER_SPEED_FACTOR = 0.2  # the paper replays the demonstration at one fifth of its speed
# What a demo file's "frame" says of its samples (the sim's recorder writes it; the reader only keeps it).
DEMO_FRAME = "relative to the scoop point on the food surface; base-frame axes"


@dataclass(frozen=True, eq=False)
class ScoopDemo:
    """Tool poses in demonstration time: ``positions`` relative to the scoop point (base-frame axes),
    ``quaternions`` (x, y, z, w) of the tool in the base frame, sign-continuous for interpolation."""

    times: FloatArray  # s, from 0, strictly increasing
    positions: FloatArray  # (N, 3) m
    quaternions: FloatArray  # (N, 4)
    rate_hz: float
    frame: str = ""

    @property
    def duration(self) -> float:
        return float(self.times[-1])

    def pose_at(self, t: float) -> tuple[FloatArray, FloatArray]:
        """Position (relative to the scoop point) and quaternion at demo time ``t``, held at the ends."""
        times = self.times
        if t <= times[0]:
            return self.positions[0].copy(), self.quaternions[0].copy()
        if t >= times[-1]:
            return self.positions[-1].copy(), self.quaternions[-1].copy()
        i = int(np.searchsorted(times, t, side="right")) - 1
        fraction = float((t - times[i]) / (times[i + 1] - times[i]))
        position = self.positions[i] + fraction * (self.positions[i + 1] - self.positions[i])
        return position, slerp(self.quaternions[i], self.quaternions[i + 1], fraction)

    def peak_speed(self) -> float:
        """Fastest tool-point speed between samples (m/s of demonstration time)."""
        steps = np.linalg.norm(np.diff(self.positions, axis=0), axis=1)
        return float(np.max(steps / np.diff(self.times)))

    def peak_angular_speed(self) -> float:
        """Fastest rotation between samples (rad/s of demonstration time)."""
        a, b = self.quaternions[:-1], self.quaternions[1:]
        # Rotation angle between unit quaternions (their 4-D angle is half of it, and atan2 of the chord
        # and the sum gives half of that), precise at small angles; neighbours share a hemisphere.
        angles = 4.0 * np.arctan2(np.linalg.norm(a - b, axis=1), np.linalg.norm(a + b, axis=1))
        return float(np.max(angles / np.diff(self.times)))

    def to_json(self) -> dict[str, object]:
        """The document ``parse_scoop_demo`` reads, every value rounded to 6 decimals (a micrometre)."""
        return {
            "rate_hz": int(self.rate_hz) if float(self.rate_hz).is_integer() else self.rate_hz,
            "frame": self.frame,
            "samples": [
                {
                    "t": round(float(t), 6),
                    "position": [round(float(v), 6) for v in p],
                    "quaternion": [round(float(v), 6) for v in q],
                }
                for t, p, q in zip(self.times, self.positions, self.quaternions, strict=True)
            ],
        }

    def to_text(self) -> str:
        """The JSON document with one sample per line: small, and diffs of a re-recording stay readable."""
        data = self.to_json()
        samples = data.pop("samples")
        assert isinstance(samples, list)
        head = json.dumps(data)[:-1]
        lines = ",\n  ".join(json.dumps(sample) for sample in samples)
        return f'{head},\n "samples": [\n  {lines}\n ]\n}}\n'


def parse_scoop_demo(document: Mapping[str, Any], source: str = "scoop demo") -> ScoopDemo:
    """Validate a demo document ({"rate_hz", "frame", "samples": [{"t", "position", "quaternion"}]})."""

    def fail(key: str, why: str) -> ConfigError:
        return ConfigError(f"{source}: {key} {why}")

    rate = document.get("rate_hz")
    if not isinstance(rate, int | float) or isinstance(rate, bool) or not rate > 0:
        raise fail("rate_hz", f"must be a positive number, got {rate!r}")
    frame = document.get("frame", "")
    if not isinstance(frame, str):
        raise fail("frame", "must be a string")
    samples = document.get("samples")
    if not isinstance(samples, list) or len(samples) < 2:
        raise fail("samples", "must be a list of at least 2 samples")
    times: list[float] = []
    positions: list[FloatArray] = []
    quaternions: list[FloatArray] = []
    for i, sample in enumerate(samples):
        if not isinstance(sample, Mapping):
            raise fail(f"samples[{i}]", "must be an object")
        t = sample.get("t")
        if not isinstance(t, int | float) or isinstance(t, bool) or not math.isfinite(t):
            raise fail(f"samples[{i}].t", f"must be a finite number, got {t!r}")
        if times and t <= times[-1]:
            raise fail(f"samples[{i}].t", f"must increase: {t} after {times[-1]}")
        position = _finite_vector(sample.get("position"), 3)
        if position is None:
            raise fail(f"samples[{i}].position", "must be 3 finite numbers (m)")
        quaternion = _finite_vector(sample.get("quaternion"), 4)
        if quaternion is None or abs(float(np.linalg.norm(quaternion)) - 1.0) > 1e-3:
            raise fail(f"samples[{i}].quaternion", "must be 4 finite numbers (x, y, z, w) of unit norm")
        quaternion = quat_normalize(quaternion)
        # q and -q are the same rotation; keep neighbours in one hemisphere so slerp takes the short way.
        if quaternions and float(np.dot(quaternion, quaternions[-1])) < 0.0:
            quaternion = -quaternion
        times.append(float(t))
        positions.append(position)
        quaternions.append(quaternion)
    times_array = np.array(times)
    return ScoopDemo(
        times=times_array - times_array[0],
        positions=np.array(positions),
        quaternions=np.array(quaternions),
        rate_hz=float(rate),
        frame=frame,
    )


def _finite_vector(value: object, length: int) -> FloatArray | None:
    if not isinstance(value, list | tuple) or len(value) != length:
        return None
    if not all(isinstance(v, int | float) and not isinstance(v, bool) for v in value):
        return None
    vector = np.array(value, dtype=np.float64)
    return vector if np.all(np.isfinite(vector)) else None


def load_scoop_demo(path: str | Path | None = None) -> ScoopDemo:
    """Load and validate a demo file (default: feedd/data/scoop_demo.json)."""
    file = Path(path) if path is not None else DEFAULT_DEMO_PATH
    try:
        document = json.loads(file.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ConfigError(f"scoop demo {file}: cannot read it ({exc.strerror})") from exc
    except json.JSONDecodeError as exc:
        raise ConfigError(f"scoop demo {file}: not JSON ({exc.msg} at line {exc.lineno})") from exc
    if not isinstance(document, Mapping):
        raise ConfigError(f"scoop demo {file}: must be a JSON object")
    return parse_scoop_demo(document, source=f"scoop demo {file}")


@dataclass(frozen=True, eq=False)
class ScoopReplay:
    """The demo offset by ``scoop_point`` (base frame) and played at ``speed_factor`` of its speed."""

    demo: ScoopDemo
    scoop_point: FloatArray
    speed_factor: float = PAPER_SPEED_FACTOR

    def __post_init__(self) -> None:
        if not 0.0 < self.speed_factor <= 1.0:
            raise ConfigError(f"scoop.speed_factor must be in (0, 1], got {self.speed_factor}")
        point = np.asarray(self.scoop_point, dtype=np.float64)
        if point.shape != (3,) or not np.all(np.isfinite(point)):
            raise ConfigError(f"scoop point must be 3 finite numbers (m), got {self.scoop_point!r}")
        object.__setattr__(self, "scoop_point", point)

    @property
    def duration(self) -> float:
        """Seconds the replay takes."""
        return self.demo.duration / self.speed_factor

    def pose_at(self, t: float) -> tuple[FloatArray, FloatArray]:
        """Tool point (base frame) and quaternion ``t`` seconds into the replay, held at the ends."""
        offset, quaternion = self.demo.pose_at(t * self.speed_factor)
        return self.scoop_point + offset, quaternion

    def start_pose(self) -> tuple[FloatArray, FloatArray]:
        """Where to bring the spoon (with an ordinary motion) before the replay starts."""
        return self.pose_at(0.0)

    def end_pose(self) -> tuple[FloatArray, FloatArray]:
        return self.pose_at(self.duration)

    def peak_speed(self) -> float:
        return self.demo.peak_speed() * self.speed_factor

    def peak_angular_speed(self) -> float:
        return self.demo.peak_angular_speed() * self.speed_factor

    def goal(self, start_time: float | None = None) -> ScoopGoal:
        return ScoopGoal(self, start_time)

    def tracking_speed(self, profile: SpeedProfile, headroom: float = 1.5) -> SpeedProfile:
        """``profile`` with its step limits raised to ``headroom`` times the replay's own peak speeds,
        so the planner can keep up with the trajectory instead of falling behind it. Raises
        ConfigError when that would exceed the tool speed ceiling (slow the replay down instead)."""
        speed = max(profile.far_speed, headroom * self.peak_speed())
        return replace(
            profile,
            far_speed=speed,
            angular_speed=max(profile.angular_speed, headroom * self.peak_angular_speed()),
        )


class ScoopGoal:
    """Goal provider that follows a replay in clock time; its clock starts at ``start_time``, or at
    the first call when that is None. A ScheduledGoal: the motion ends only after the replay does."""

    def __init__(self, replay: ScoopReplay, start_time: float | None = None) -> None:
        self.replay = replay
        self.start_time = start_time

    def __call__(self, now: float) -> tuple[FloatArray, FloatArray]:
        if self.start_time is None:
            self.start_time = now
        return self.replay.pose_at(now - self.start_time)

    def progress(self, now: float) -> float:
        if self.start_time is None or self.replay.duration <= 0.0:
            return 0.0
        return min(1.0, max(0.0, (now - self.start_time) / self.replay.duration))

    def finished(self, now: float) -> bool:
        return self.start_time is not None and now - self.start_time >= self.replay.duration


@dataclass(frozen=True)
class ScoopPointPolicy:
    """Where in the bowl to scoop: uniformly in a rectangle round the scoop centre (the paper's
    6 cm x 3 cm, so repeated scoops do not dig one hole), or always at the centre."""

    mode: Literal["random", "fixed"] = "random"
    size_x: float = 0.06  # m along the rectangle's first side
    size_y: float = 0.03  # m along its second side
    yaw: float = 0.0  # rad of the rectangle's first side from base x

    def __post_init__(self) -> None:
        if self.mode not in ("random", "fixed"):
            raise ConfigError(f"scoop.policy.mode must be 'random' or 'fixed', got {self.mode!r}")
        if self.size_x < 0.0 or self.size_y < 0.0:
            raise ConfigError("scoop.policy sizes must be >= 0 m")


def choose_scoop_point(centre: ArrayLike, policy: ScoopPointPolicy, rng: np.random.Generator) -> FloatArray:
    """A scoop point on the food surface (same height as ``centre``), drawn by ``policy``."""
    point = np.asarray(centre, dtype=np.float64).copy()
    if policy.mode == "fixed":
        return point
    u = rng.uniform(-policy.size_x / 2.0, policy.size_x / 2.0)
    v = rng.uniform(-policy.size_y / 2.0, policy.size_y / 2.0)
    c, s = math.cos(policy.yaw), math.sin(policy.yaw)
    point[0] += c * u - s * v
    point[1] += s * u + c * v
    return point


# ---------------------------------------------------------------------- portion control (Eq. 3)

# Turns the spoon's rotation into a length for Eq. 3's constant speed: a point of the bowl's rim about
# 2 cm from the tool point travels this much per radian (the levelling at the end of the drag counts).
SPOON_LEVER_M = 0.02


def constant_speed_demo(demo: ScoopDemo, speed_mps: float, lever_m: float = SPOON_LEVER_M) -> ScoopDemo:
    """The demo re-timed so the tool moves along the same path at a constant ``speed_mps`` (Eq. 3's V,
    the portion-control paper's constant 6D speed), counting a rotation as ``lever_m`` per radian.
    Replay it at speed factor 1."""
    if not (math.isfinite(speed_mps) and speed_mps > 0.0):
        raise ConfigError(f"scoop speed must be a positive number of m/s, got {speed_mps!r}")
    a, b = demo.quaternions[:-1], demo.quaternions[1:]
    turns = 4.0 * np.arctan2(np.linalg.norm(a - b, axis=1), np.linalg.norm(a + b, axis=1))
    moves = np.linalg.norm(np.diff(demo.positions, axis=0), axis=1)
    # A still sample (no move, no turn) still takes a little time, so times keep increasing.
    lengths = np.maximum(np.hypot(moves, lever_m * turns), 1e-6)
    times = np.concatenate([[0.0], np.cumsum(lengths) / speed_mps])
    return ScoopDemo(times, demo.positions, demo.quaternions, demo.rate_hz, demo.frame)


class StoppableScoopGoal(ScoopGoal):
    """A scoop replay that the portion estimate can stop (Eq. 3: V until the estimate reaches the
    target, then 0). ``stop`` freezes the schedule where it is at that clock time: from the next control
    tick on the goal stands still there and the schedule counts as finished, so the motion ends as soon
    as the spoon is at it."""

    def __init__(self, replay: ScoopReplay, start_time: float | None = None) -> None:
        super().__init__(replay, start_time)
        self.stopped_at: float | None = None  # clock time of the stop
        self.stop_reason = ""

    def stop(self, now: float, reason: str = "") -> None:
        if self.stopped_at is not None:
            return
        if self.start_time is None:  # stopped before it began: it stays at the start pose
            self.start_time = now
        self.stopped_at = now
        self.stop_reason = reason

    @property
    def stopped(self) -> bool:
        return self.stopped_at is not None

    def schedule_time(self, now: float) -> float:
        """Seconds into the replay the goal stands at for clock time ``now``."""
        if self.start_time is None:
            return 0.0
        end = now if self.stopped_at is None else min(now, self.stopped_at)
        return max(0.0, end - self.start_time)

    def __call__(self, now: float) -> tuple[FloatArray, FloatArray]:
        if self.start_time is None:
            self.start_time = now
        return self.replay.pose_at(self.schedule_time(now))

    def progress(self, now: float) -> float:
        if self.stopped_at is not None:
            return 1.0
        return super().progress(now)

    def finished(self, now: float) -> bool:
        return self.stopped_at is not None or super().finished(now)


def level_drag_demo(
    demo: ScoopDemo,
    drag_m: float = 0.04,
    depth_m: float = 0.004,
    back_m: float = 0.02,
    lift_m: float = 0.06,
) -> ScoopDemo:
    """The demonstrated scoop made into the portion-control paper's collection: the demo's insertion (tip
    first, down to its deepest point), then the spoon levelled ``depth_m`` under the food's surface and
    dragged level along its heading for ``drag_m``, gathering food the whole way, then lifted ``lift_m``
    with its bowl turned up (``holding_pose``). All of it is moved back ``back_m`` along the heading so
    the drag stays inside the scoop rectangle's span.

    Why: the demo's own drag is tip down and only its final levelling keeps food; stopped anywhere in
    the drag it kept almost nothing (in the sim: 0.26 g from a spoon the camera saw half covered). On a
    level spoon, what the camera sees is what the spoon holds, so a stop at any point keeps it, as the
    paper's flat skimmer does. Times are placeholders: re-time with ``constant_speed_demo``."""
    level = np.asarray(demo.quaternions[-1], dtype=np.float64)  # the demo ends level, on its heading
    heading = quat_to_matrix(level)[:, 0].copy()
    heading[2] = 0.0
    heading /= float(np.linalg.norm(heading))
    deepest = int(np.argmin(demo.positions[:, 2]))
    insert = demo.positions[: deepest + 1] - back_m * heading
    insert[:, 2] = np.maximum(insert[:, 2], -depth_m)  # never deeper than the drag
    start = insert[-1].copy()
    start[2] = -depth_m
    steps = np.linspace(0.0, 1.0, 21)[1:]
    drag = start + np.outer(steps, drag_m * heading)
    top = drag[-1] + np.array([0.0, 0.0, lift_m + depth_m])
    lift = drag[-1] + np.outer(steps, top - drag[-1])
    positions = np.concatenate([insert, [start], drag, lift])
    holding = holding_pose(demo)
    if float(holding @ level) < 0.0:
        holding = -holding
    quaternions = np.concatenate(
        [
            demo.quaternions[: deepest + 1],
            [level],
            np.tile(level, (len(drag), 1)),
            np.tile(holding, (len(lift), 1)),
        ]
    )
    for i in range(1, len(quaternions)):  # sign-continuous for the interpolation
        if float(quaternions[i] @ quaternions[i - 1]) < 0.0:
            quaternions[i] = -quaternions[i]
    times = np.arange(len(positions), dtype=np.float64) / demo.rate_hz
    return ScoopDemo(times, positions, quaternions, demo.rate_hz, demo.frame)


def collection_window(demo: ScoopDemo) -> tuple[float, float]:
    """Demo times between which the spoon is at its deepest: the drag that gathers the food. Before it
    is the insertion (tip first, holding nothing, while the food around hides the bowl), after it the
    lift (which keeps what the drag gathered)."""
    z = demo.positions[:, 2]
    deepest = np.flatnonzero(z <= float(np.min(z)) + 1e-4)
    return float(demo.times[deepest[0]]), float(demo.times[deepest[-1]])


def insertion_end(demo: ScoopDemo) -> float:
    """Demo time at which the spoon is first at its deepest: the end of the insertion."""
    return collection_window(demo)[0]


def holding_pose(demo: ScoopDemo) -> FloatArray:
    """The demo's quaternion with the spoon's tip highest (its bowl turned up to hold the food): the
    demonstrator's own way of keeping a scoop on the spoon as it leaves the food."""
    tips = np.array([quat_to_matrix(q)[2, 0] for q in demo.quaternions])  # z of the tool's x axis
    return np.asarray(demo.quaternions[int(np.argmax(tips))], dtype=np.float64)


def lift_after_stop(
    position: ArrayLike, demo: ScoopDemo, rise_m: float = 0.02
) -> tuple[tuple[FloatArray, FloatArray], tuple[FloatArray, FloatArray]]:
    """Where a stopped scoop goes before the ordinary lift above the bowl: first its bowl turned up in
    place, as the demonstrator holds a scoop (``holding_pose``), then straight up ``rise_m``. Turning
    and rising at once from a spoon stopped tip-down in the drag let the food slide off (in the sim a
    stop holding grams came up with a quarter of a gram)."""
    here = np.asarray(position, dtype=np.float64)
    holding = holding_pose(demo)
    return (here.copy(), holding), (here + np.array([0.0, 0.0, rise_m]), holding)
