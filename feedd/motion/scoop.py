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
from feedd.motion.rotations import quat_normalize, slerp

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
