"""The spoon tilt at the mouth (a per-profile setting): on go, or after a while, about the spoon tip."""

from __future__ import annotations

import functools
import math

import numpy as np

from feedd.commands import Command, CommandKind, CommandSource
from feedd.events import Event, EventKind
from feedd.flows import MealController, State
from feedd.motion.delivery import SPOON_TIP_OFFSET
from feedd.motion.rotations import tilt_from_level
from tests.test_meal_machine import _controller, _wait_state


def _record_state(seen: list[str], event: Event) -> None:
    if event.kind is EventKind.STATE:
        seen.append(event.data["state"])


def _pose(controller: MealController) -> np.ndarray:
    return controller.kin.tool_pose(controller.driver.arm.joint_state().positions)


def _tip(pose: np.ndarray) -> np.ndarray:
    return pose[:3, 3] + pose[:3, :3] @ SPOON_TIP_OFFSET


async def _to_the_mouth(controller: MealController) -> None:
    assert (await controller.submit(Command(CommandKind.START_MEAL, CommandSource.CLI))).accepted
    await _wait_state(controller, State.IDLE)
    assert (await controller.submit(Command(CommandKind.GO, CommandSource.CLI))).accepted
    await _wait_state(controller, State.WAITING_BITE)


async def test_on_go_the_first_go_tilts_about_the_tip_and_the_second_takes_the_spoon_back() -> None:
    controller, bus = await _controller(autonomy="bite", spoon_tilt="on_go", spoon_tilt_deg=25.0)
    states: list[str] = []
    bus.listen(lambda e: states.append(e.data["state"]) if e.kind is EventKind.STATE else None)
    try:
        await _to_the_mouth(controller)
        level = _pose(controller)
        assert "tilt" in controller.waiting_for()
        assert (await controller.submit(Command(CommandKind.GO, CommandSource.CLI))).accepted
        assert controller.state is State.TILTING_SPOON
        await _wait_state(controller, State.WAITING_BITE)
        tilted = _pose(controller)
        assert math.degrees(tilt_from_level(tilted[:3, :3])) > 20.0
        assert math.degrees(tilt_from_level(level[:3, :3])) < 2.0
        assert np.linalg.norm(_tip(tilted) - _tip(level)) < 0.01  # about the tip, not the bowl
        assert tilted[2, 0] < level[2, 0]  # the tip went down toward the mouth
        assert "tilt" not in controller.waiting_for()  # once per bite
        assert (await controller.submit(Command(CommandKind.GO, CommandSource.CLI))).accepted
        await _wait_state(controller, State.IDLE)
        assert states.count("tilting_spoon") == 1 and "retreating" in states
    finally:
        await controller.stop()


async def test_after_the_set_time_the_spoon_tilts_by_itself_and_none_never_tilts() -> None:
    for setting, expect in (("after", 1), ("none", 0)):
        controller, bus = await _controller(
            autonomy="bite", spoon_tilt=setting, spoon_tilt_after_s=0.5, bite_timeout_s=3.0
        )
        states: list[str] = []
        bus.listen(functools.partial(_record_state, states))
        try:
            controller.driver.clock.world.mouth = np.array([9.0, 9.0, 9.0])  # type: ignore[attr-defined]
            await _to_the_mouth(controller)
            await _wait_state(controller, State.IDLE)  # the bite times out, the spoon goes back
            assert states.count("tilting_spoon") == expect, states
        finally:
            await controller.stop()


async def test_cancel_while_tilting_retreats() -> None:
    controller, _bus = await _controller(autonomy="bite", spoon_tilt="on_go")
    try:
        await _to_the_mouth(controller)
        await controller.submit(Command(CommandKind.GO, CommandSource.CLI))
        assert controller.state is State.TILTING_SPOON
        assert (await controller.submit(Command(CommandKind.CANCEL, CommandSource.CLI))).accepted
        await _wait_state(controller, State.IDLE)
        assert math.degrees(tilt_from_level(_pose(controller)[:3, :3])) < 2.0
    finally:
        await controller.stop()


async def test_a_go_from_the_mouth_counts_only_at_the_mouth_and_only_when_the_spoon_tilts() -> None:
    """The mouth held open (inputs.mouth_open) must never start a motion towards the face, nor take a
    level spoon away with the food: the feed flow checks both as it takes the go."""
    mouth_go = Command(CommandKind.GO, CommandSource.MOUTH)
    level, _ = await _controller(autonomy="bite", spoon_tilt="none")
    try:
        assert (await level.submit(Command(CommandKind.START_MEAL, CommandSource.CLI))).accepted
        await _wait_state(level, State.IDLE)
        refused = await level.submit(mouth_go)  # at rest, a go would serve a bite: not from the mouth
        assert not refused.accepted and refused.code == "not_at_mouth" and level.state is State.IDLE
        assert (await level.submit(Command(CommandKind.GO, CommandSource.CLI))).accepted
        await _wait_state(level, State.WAITING_BITE)
        refused = await level.submit(mouth_go)
        assert not refused.accepted and refused.code == "spoon_does_not_tilt", refused
        assert level.state is State.WAITING_BITE
    finally:
        await level.stop()
    tilting, _ = await _controller(autonomy="bite", spoon_tilt="on_go")
    try:
        await _to_the_mouth(tilting)
        taken = await tilting.submit(mouth_go)
        assert taken.accepted and taken.state_after == State.TILTING_SPOON.value
    finally:
        await tilting.stop()
