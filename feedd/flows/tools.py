"""Tool changes shared by flows: the spoon put down in its holder to free the hand, and taken back.

Each is a motion of its own on the checked path: above the holder (``DriverInfo.spoon_holder``, the
spoon frame's pose with the spoon in it), straight down slowly, let go (or grasp), straight up. The
gripper's report is published as a TOOL event (``ToolChange``); a gripper that reports FAILED, or a
grasp that does not end with the spoon in its grasp, is a SafetyFault: the flow stops there.

Gating: in step mode a flow that changes tools makes the change a state of its own (it declares it);
these are the steps.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from feedd.drivers.protocol import FloatArray, GripperState, GripResult, ToolName
from feedd.errors import SafetyFault
from feedd.events import EventKind
from feedd.motion.limits import SpeedProfile
from feedd.motion.motion import GoalProvider, MotionResult, fixed_goal
from feedd.motion.planner import Tolerance
from feedd.motion.rotations import matrix_to_quat
from feedd.runtime.context import FlowContext, FlowResult

APPROACH_M = 0.08  # m above the holder the hand comes down from, and goes back up to
DOCK_SPEED_MPS = 0.04  # the last 8 cm, down onto the holder and back up
SETTLE_S = 0.3  # s the arm is given to come to rest on the holder pose before the fingers move
DOCK_TOLERANCE = Tolerance(position=0.0015, rotation=math.radians(1.0))


@dataclass(frozen=True)
class ToolChange(FlowResult):
    """The gripper put down or took a tool: what it reported."""

    event_kind: ClassVar[EventKind] = EventKind.TOOL

    tool: str  # a ToolName
    action: str  # "put_away" | "take"
    result: str  # the GripResult
    width: float  # m, the finger opening it reported


def holding(ctx: FlowContext) -> GripperState:
    """What the gripper holds now (``holding`` is ToolName.SPOON with the spoon in its grasp)."""
    return ctx.gripper()


def _holder(ctx: FlowContext) -> FloatArray:
    pose = ctx.driver_info.spoon_holder
    if pose is None:
        raise SafetyFault("this robot has no spoon holder: the spoon cannot be put down or taken")
    return np.asarray(pose, dtype=float)


def _slow(ctx: FlowContext) -> SpeedProfile:
    profile = ctx.speed_profile()
    return SpeedProfile(
        far_speed=min(DOCK_SPEED_MPS, profile.far_speed),
        near_speed=min(DOCK_SPEED_MPS, profile.near_speed),
        far_distance=profile.far_distance,
    )


async def _dock(ctx: FlowContext, name: str, goal: GoalProvider) -> None:
    """The last centimetres onto the holder, slowly, to within a millimetre or so: the spoon's grip
    must meet the fingers (and the holder) where they are, not 5 mm off as a transit may end."""
    motion = ctx.motion(name, goal, speed=_slow(ctx))
    motion.tolerance = DOCK_TOLERANCE
    step = await ctx.move(motion)
    if step.result is not MotionResult.REACHED:
        result = step.result.value if step.result else "no result"
        raise SafetyFault(f"{name}: {result} {step.detail}".strip())


async def _down_to_holder(ctx: FlowContext, holder: FloatArray, what: str) -> None:
    quaternion = matrix_to_quat(holder[:3, :3])
    above = holder[:3, 3] + np.array([0.0, 0.0, APPROACH_M])
    await ctx.go_checked(f"above_spoon_holder_{what}", fixed_goal(above, quaternion))
    await _dock(ctx, f"down_to_spoon_holder_{what}", fixed_goal(holder[:3, 3], quaternion))
    await ctx.timers.sleep(SETTLE_S)


async def _up_from_holder(ctx: FlowContext, holder: FloatArray, what: str) -> None:
    above = holder[:3, 3] + np.array([0.0, 0.0, APPROACH_M])
    goal = fixed_goal(above, matrix_to_quat(holder[:3, :3]))
    await ctx.go_checked(f"up_from_spoon_holder_{what}", goal, speed=_slow(ctx))


def _publish(ctx: FlowContext, action: str, state: GripperState) -> None:
    ctx.publish_result(ToolChange(ToolName.SPOON.value, action, state.result.value, state.width))


async def put_spoon_away(ctx: FlowContext) -> None:
    """Put the spoon in its holder and leave the fingers open; nothing to do when it is not held."""
    if holding(ctx).holding is not ToolName.SPOON:
        return
    holder = _holder(ctx)
    await _down_to_holder(ctx, holder, "put_away")
    state = await ctx.release()
    _publish(ctx, "put_away", state)
    if state.result is not GripResult.EMPTY:
        raise SafetyFault(f"put the spoon away: the gripper reported {state.result.value} on letting go")
    await _up_from_holder(ctx, holder, "put_away")


async def take_spoon(ctx: FlowContext) -> None:
    """Take the spoon from its holder into its grasp; nothing to do when it is held already."""
    now = holding(ctx)
    if now.holding is ToolName.SPOON:
        return
    if now.result is GripResult.HOLDING:
        raise SafetyFault("take the spoon: the hand holds something else; put it down first")
    holder = _holder(ctx)
    opened = await ctx.release()  # wide open before coming down around the grip
    if opened.result is GripResult.FAILED:
        raise SafetyFault("take the spoon: the gripper did not open")
    await _down_to_holder(ctx, holder, "take")
    state = await ctx.grasp()
    _publish(ctx, "take", state)
    if state.result is not GripResult.HOLDING or state.holding is not ToolName.SPOON:
        what = state.result.value if state.holding is None else f"{state.result.value} {state.holding.value}"
        raise SafetyFault(f"take the spoon: the gripper reported {what}, not the spoon in its grasp")
    await _up_from_holder(ctx, holder, "take")
