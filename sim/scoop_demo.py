"""The sim's scoop demonstration: its keyframes, and replaying a recording on a driver with IK.

The recording (feedd/data/scoop_demo.json) is feedd's ScoopDemo, read and written by
feedd.motion.scoop: the tool pose at 50 Hz, the position relative to the scoop point on the food
surface (base-frame axes) and the orientation of the tool frame in the base frame. The paper
replays its demonstration at one fifth of its speed, offset to where the scoop should happen;
``replay_demo`` does that here, with the sim's IK, for the sim's own test of the recording.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from feedd.drivers.protocol import Driver, FloatArray
from feedd.motion.rotations import pitch_matrix, pose_matrix, yaw_matrix
from feedd.motion.scoop import ScoopDemo
from sim import world
from sim.ik import solve_pose, solve_pose_from

DEMO_RATE_HZ = 50  # the recorder's sample rate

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
    return yaw_matrix(yaw) @ pitch_matrix(pitch)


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

    def target(t: float) -> FloatArray:
        offset, quaternion = demo.pose_at(t)
        return pose_matrix(offset + scoop_point, quaternion)

    q = await move_to_pose(driver, target(0.0), duration=1.5, tick=tick)
    reached: list[FloatArray] = []
    steps = math.ceil(demo.duration * slowdown / tick)
    for k in range(1, steps + 1):
        q = solve_pose(kinematics, target(k * tick / slowdown), q, max_iterations=30, strict=False)
        driver.arm.command_joints(q)
        await driver.clock.advance(tick)
        reached.append(kinematics.tool_pose(driver.arm.joint_state().positions))
    for _ in range(int(0.5 / tick)):
        await driver.clock.advance(tick)
    return reached
