"""The tool-change steps (feedd/flows/tools.py) on the kinematic fake: the feed flow takes the spoon
from its holder first when another flow left it there, a grasp that catches nothing is a SafetyFault,
and putting away a spoon the hand does not hold does nothing. The physics is in test_sim_tools.py."""

from __future__ import annotations

import pytest

from feedd.commands import Command, CommandKind, CommandSource
from feedd.drivers.protocol import GripResult, ToolName
from feedd.errors import SafetyFault
from feedd.events import EventBus, EventKind
from feedd.flows import MealController, State
from feedd.flows.tools import holding, put_spoon_away, take_spoon
from feedd.runtime.context import FlowContext
from tests.fakes import FakeArm, dip_demo, fake_driver, make_config


async def _controller() -> tuple[MealController, EventBus, FakeArm]:
    config = make_config(autonomy="bite")
    driver, world = fake_driver(config)
    bus = EventBus(driver.clock.now)
    controller = MealController(driver, config, bus, lockstep=True, scoop_demo=dip_demo())
    await controller.start()
    return controller, bus, world.arm


async def _until(controller: MealController, state: State, ticks: int = 20_000) -> None:
    for _ in range(ticks):
        if controller.state is state:
            return
        assert controller.state is not State.FAULT, controller.fault_message
        await controller.timers.next_tick()
    raise AssertionError(f"never reached {state}; in {controller.state}")


async def test_the_feed_flow_takes_the_spoon_from_its_holder_before_the_spoon_check() -> None:
    controller, bus, arm = await _controller()
    try:
        arm.leave_spoon(in_holder=True)
        tools: list[dict[str, object]] = []
        bus.listen(lambda e: tools.append(e.data) if e.kind is EventKind.TOOL else None)
        assert (await controller.submit(Command(CommandKind.START_MEAL, CommandSource.CLI))).accepted
        await _until(controller, State.IDLE)
        assert [(t["action"], t["result"]) for t in tools] == [("take", "holding")]
        assert arm.gripper().holding is ToolName.SPOON and not arm.spoon_in_holder
        assert controller.flows[0].spoon_cal is not None, "the spoon check ran after the spoon was taken"
    finally:
        await controller.stop()


async def test_a_grasp_at_an_empty_holder_is_a_safety_fault_and_put_away_without_a_spoon_does_nothing() -> (
    None
):
    controller, bus, arm = await _controller()
    try:
        ctx = FlowContext(controller)
        arm.leave_spoon(in_holder=False)
        tools: list[dict[str, object]] = []
        bus.listen(lambda e: tools.append(e.data) if e.kind is EventKind.TOOL else None)
        await put_spoon_away(ctx)
        assert tools == [], "nothing to put away"
        with pytest.raises(SafetyFault, match="not the spoon"):
            await take_spoon(ctx)
        assert [(t["action"], t["result"]) for t in tools] == [("take", "empty")]
        assert holding(ctx).result is GripResult.EMPTY
    finally:
        await controller.stop()
