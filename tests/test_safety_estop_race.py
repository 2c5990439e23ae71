"""The e-stop against commands in flight: a go that is being routed when the e-stop latches must end
refused (code ``estopped``) and must leave no step, auto task or motion alive past the latch.

Runs on the kinematic fake (tests/fakes.py): the race is in the controller's routing, and the fake lets
80 interleavings run in about a second. The e-stop at every phase of a real bite is in test_meal_sim.py.
"""

from __future__ import annotations

import asyncio

import pytest

from feedd.commands import Command, CommandKind, CommandResult, CommandSource
from feedd.events import EventBus
from feedd.flows import MealController, State
from tests.fakes import dip_demo, fake_driver, make_config

INTERLEAVINGS = 84


async def _controller(autonomy: str) -> MealController:
    config = make_config(autonomy=autonomy)
    driver, _world = fake_driver(config)
    controller = MealController(
        driver, config, EventBus(driver.clock.now), lockstep=True, scoop_demo=dip_demo()
    )
    await controller.start()
    return controller


async def _until(controller: MealController, state: State, ticks: int = 20_000) -> None:
    for _ in range(ticks):
        if controller.state is state:
            return
        await controller.timers.next_tick()
    raise AssertionError(f"never reached {state}; in {controller.state}")


def _live_flow_tasks() -> list[asyncio.Task[object]]:
    return [
        t
        for t in asyncio.all_tasks()
        if not t.done() and t.get_name().startswith(("feedd-step-", "feedd-auto-continue"))
    ]


async def _yield(n: int) -> None:
    for _ in range(n):
        await asyncio.sleep(0)


@pytest.mark.parametrize("autonomy", ["bite", "step"])
async def test_go_racing_the_estop_never_leaves_a_step_alive(autonomy: str) -> None:
    controller = await _controller(autonomy)
    arm = controller.driver.arm
    outcomes: dict[str, int] = {}
    try:
        assert (await controller.submit(Command(CommandKind.START_MEAL, CommandSource.HTTP))).accepted
        await _until(controller, State.IDLE)
        for i in range(INTERLEAVINGS):
            # Vary who starts first and how many loop turns pass before the e-stop lands.
            go_yields, estop_yields = i % 3, (i // 3) % 5

            async def go(n: int = go_yields) -> CommandResult:
                await _yield(n)
                return await controller.submit(Command(CommandKind.GO, CommandSource.UDP))

            async def estop(n: int = estop_yields) -> CommandResult:
                await _yield(n)
                return await controller.submit(Command(CommandKind.ESTOP, CommandSource.HTTP))

            go_task, estop_task = asyncio.create_task(go()), asyncio.create_task(estop())
            go_result, estop_result = await asyncio.gather(go_task, estop_task)
            assert estop_result.accepted
            key = "go taken before the e-stop" if go_result.accepted else f"go refused: {go_result.code}"
            outcomes[key] = outcomes.get(key, 0) + 1
            if not go_result.accepted:
                assert go_result.code in ("estopped", "command_refused"), go_result
            # Past the latch: estopped, halted, and nothing of the flow runs, now or a few ticks on.
            for _ in range(5):
                assert controller.state is State.ESTOPPED, f"interleaving {i}: {controller.state}"
                assert arm.halted
                assert _live_flow_tasks() == [], f"interleaving {i}: {_live_flow_tasks()}"
                assert controller.motion is None
                await controller.timers.next_tick()
            commands = getattr(arm, "commands", 0)
            for _ in range(3):
                await controller.timers.next_tick()
            assert getattr(arm, "commands", 0) == commands, "a joint command went out past the latch"
            assert (await controller.submit(Command(CommandKind.RESET, CommandSource.HTTP))).accepted
            assert controller.state is State.IDLE
        # The interleavings must really have covered the in-flight case, not only the easy orders.
        assert outcomes.get("go refused: estopped", 0) >= 10, outcomes
        assert outcomes.get("go taken before the e-stop", 0) >= 10, outcomes
    finally:
        await controller.stop()


async def test_a_reset_racing_an_estop_leaves_the_arm_halted() -> None:
    controller = await _controller("bite")
    try:
        await controller.submit(Command(CommandKind.ESTOP, CommandSource.HTTP))
        reset = asyncio.create_task(controller.submit(Command(CommandKind.RESET, CommandSource.HTTP)))
        await asyncio.sleep(0)
        await controller.submit(Command(CommandKind.ESTOP, CommandSource.SWITCH))
        result = await reset
        assert controller.state is State.ESTOPPED
        assert controller.driver.arm.halted
        if not result.accepted:
            assert result.code == "estopped"
    finally:
        await controller.stop()
