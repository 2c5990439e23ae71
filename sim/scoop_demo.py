"""The demonstrated scoop: its keyframes, its file format, and replaying it on a driver with IK.

The file (feedd/data/scoop_demo.json) holds the tool pose at 50 Hz, the position relative to the
scoop point on the food surface (base-frame axes) and the orientation of the tool frame in the
base frame. The paper replays its demonstration at one fifth of its speed, offset to where the
scoop should happen; ``replay_demo`` does that here for the sim's own test of the recording.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from feedd.drivers.protocol import Driver, FloatArray
from sim import world
from sim.ik import solve_pose, solve_pose_from

DEMO_RATE_HZ = 50
DEMO_FRAME = "relative to the scoop point on the food surface; base-frame axes"
DEMO_PATH = Path(__file__).resolve().parent.parent / "feedd" / "data" / "scoop_demo.json"

SCOOP_YAW = world.SCOOP_YAW


@dataclass(frozen=True)
class Keyframe:
    t: float  # s, demonstration time
    along: float  # m along the spoon's pointing direction from the scoop point
    up: float  # m above the scoop point
    pitch: float  # rad, tip down


# Above and behind the scoop point, tip down into the food, drag forward through it while
# levelling, rotate the bowl up to hold the food, lift.
KEYFRAMES: tuple[Keyframe, ...] = (
    Keyframe(0.0, -0.035, 0.060, 0.0),
    Keyframe(0.8, -0.030, 0.012, math.radians(35)),
    Keyframe(1.4, -0.022, -0.001, math.radians(28)),
    Keyframe(2.2, 0.000, -0.003, math.radians(18)),
    Keyframe(2.9, 0.008, 0.001, math.radians(0)),
    Keyframe(3.4, 0.008, 0.020, math.radians(-8)),
    Keyframe(4.2, 0.008, 0.080, 0.0),
)


def tool_rotation(yaw: float, pitch: float) -> FloatArray:
    """Tool frame rotated by ``yaw`` about base z, then tipped down by ``pitch`` about its own y."""
    cy, sy, cp, sp = math.cos(yaw), math.sin(yaw), math.cos(pitch), math.sin(pitch)
    rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    return rz @ ry


def _minimum_jerk(s: float) -> float:
    return s * s * s * (10 - 15 * s + 6 * s * s)


def keyframe_pose(keyframes: Sequence[Keyframe], t: float, yaw: float = SCOOP_YAW) -> FloatArray:
    """Tool pose (4x4) at demonstration time ``t``, relative to the scoop point (translation only)."""
    if t <= keyframes[0].t:
        a = b = keyframes[0]
        s = 0.0
    elif t >= keyframes[-1].t:
        a = b = keyframes[-1]
        s = 0.0
    else:
        i = max(k for k in range(len(keyframes) - 1) if keyframes[k].t <= t)
        a, b = keyframes[i], keyframes[i + 1]
        s = _minimum_jerk((t - a.t) / (b.t - a.t))
    along = a.along + s * (b.along - a.along)
    up = a.up + s * (b.up - a.up)
    pitch = a.pitch + s * (b.pitch - a.pitch)
    pose = np.eye(4)
    pose[:3, :3] = tool_rotation(yaw, pitch)
    pose[:3, 3] = along * np.array([math.cos(yaw), math.sin(yaw), 0.0]) + np.array([0.0, 0.0, up])
    return pose


def _slerp(q0: FloatArray, q1: FloatArray, s: float) -> FloatArray:
    dot = float(np.dot(q0, q1))
    if dot < 0:
        q1, dot = -q1, -dot
    if dot > 0.9995:
        q = q0 + s * (q1 - q0)
        return q / np.linalg.norm(q)
    theta = math.acos(dot)
    return (math.sin((1 - s) * theta) * q0 + math.sin(s * theta) * q1) / math.sin(theta)


@dataclass(frozen=True)
class ScoopDemo:
    rate_hz: float
    times: FloatArray  # (n,)
    positions: FloatArray  # (n, 3) relative to the scoop point
    quaternions: FloatArray  # (n, 4) x, y, z, w in the base frame

    @property
    def duration(self) -> float:
        return float(self.times[-1])

    def pose(self, t: float) -> FloatArray:
        """Interpolated relative tool pose at demonstration time ``t`` (clamped to the recording)."""
        t = min(max(t, 0.0), self.duration)
        i = min(int(np.searchsorted(self.times, t, side="right")) - 1, len(self.times) - 2)
        span = self.times[i + 1] - self.times[i]
        s = 0.0 if span <= 0 else (t - self.times[i]) / span
        pose = world.pose_matrix(
            self.positions[i] + s * (self.positions[i + 1] - self.positions[i]),
            _slerp(self.quaternions[i], self.quaternions[i + 1], s),
        )
        return pose

    def to_json(self) -> dict[str, object]:
        return {
            "rate_hz": int(self.rate_hz) if float(self.rate_hz).is_integer() else self.rate_hz,
            "frame": DEMO_FRAME,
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

    @classmethod
    def from_json(cls, data: dict[str, object]) -> ScoopDemo:
        samples = data["samples"]
        if not isinstance(samples, list) or len(samples) < 2:
            raise ValueError("a scoop demo needs at least two samples")
        return cls(
            rate_hz=float(data["rate_hz"]),  # type: ignore[arg-type]
            times=np.array([s["t"] for s in samples], dtype=float),
            positions=np.array([s["position"] for s in samples], dtype=float),
            quaternions=np.array([s["quaternion"] for s in samples], dtype=float),
        )


def load_demo(path: Path = DEMO_PATH) -> ScoopDemo:
    return ScoopDemo.from_json(json.loads(path.read_text()))


def food_surface_height(
    grain_positions: FloatArray, xy: FloatArray, grain_radius: float, reach: float = 0.012
) -> float:
    """Height of the food's top surface near ``xy``: the highest grain top within ``reach``."""
    offset = np.hypot(grain_positions[:, 0] - xy[0], grain_positions[:, 1] - xy[1])
    near = grain_positions[offset < reach]
    if len(near) == 0:
        raise ValueError(f"no food within {reach} m of {xy}")
    return float(near[:, 2].max() + grain_radius)


async def move_joints(driver: Driver, q_goal: FloatArray, duration: float, tick: float = 0.02) -> None:
    """Joint-space straight line to ``q_goal`` over ``duration`` s of clock time, then a short settle."""
    q_start = driver.arm.joint_state().positions.copy()
    steps = max(1, math.ceil(duration / tick))
    for k in range(1, steps + 1):
        s = _minimum_jerk(k / steps)
        driver.arm.command_joints(q_start + s * (q_goal - q_start))
        await driver.clock.advance(tick)
    for _ in range(int(0.3 / tick)):
        await driver.clock.advance(tick)


async def move_to_pose(driver: Driver, pose: FloatArray, duration: float, tick: float = 0.02) -> FloatArray:
    """Joint-space move to the tool ``pose`` (IK from where the arm is, else from the layout's seed)."""
    q = solve_pose_from(driver.arm.kinematics, pose, [driver.arm.joint_state().positions, world.IK_SEED])
    await move_joints(driver, q, duration, tick)
    return q


async def replay_demo(
    driver: Driver, demo: ScoopDemo, scoop_point: FloatArray, slowdown: float = 5.0, tick: float = 0.02
) -> list[FloatArray]:
    """Follow the demo offset to ``scoop_point`` at 1/``slowdown`` speed; returns the tool poses reached.

    Each tick solves IK for the interpolated pose from the previous solution (a few DLS iterations)
    and commands it; the arm's rate limits do the rest.
    """
    kinematics = driver.arm.kinematics
    first = demo.pose(0.0)
    first[:3, 3] += scoop_point
    q = await move_to_pose(driver, first, duration=1.5, tick=tick)
    reached: list[FloatArray] = []
    steps = math.ceil(demo.duration * slowdown / tick)
    for k in range(1, steps + 1):
        target = demo.pose(k * tick / slowdown)
        target[:3, 3] += scoop_point
        q = solve_pose(kinematics, target, q, max_iterations=30, strict=False)
        driver.arm.command_joints(q)
        await driver.clock.advance(tick)
        reached.append(kinematics.tool_pose(driver.arm.joint_state().positions))
    for _ in range(int(0.5 / tick)):
        await driver.clock.advance(tick)
    return reached
