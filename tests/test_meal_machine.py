"""Every state x every command: taken, or refused with a reason; and the flow on a kinematic fake.

The fake (tests/fakes.py) only makes states reachable in milliseconds; cancel and e-stop during real
simulated bites are tested against the PyBullet sim in test_meal_sim.py.
"""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator

import pytest

from feedd.commands import Command, CommandKind, CommandSource
from feedd.events import EventBus, EventKind
from feedd.flows import BUSY, MOVING, NOT_YET, MealController, MealRun, State
from feedd.flows.feed import FeedState
from feedd.runtime.machine import Core
from tests.fakes import dip_demo, fake_driver, make_config

FEED_STATES = frozenset(FeedState)
# Every flow's own states pause (machine.common_transitions), and a step waiting for go.
PAUSABLE = frozenset(s for s in State if not isinstance(s, Core)) | {State.AWAITING_GO}


async def _controller(**meal: object) -> tuple[MealController, EventBus]:
    config = make_config(**meal)
    driver, _world = fake_driver(config)
    bus = EventBus(driver.clock.now)
    controller = MealController(driver, config, bus, lockstep=True, scoop_demo=dip_demo())
    await controller.start()
    return controller, bus


def _force(controller: MealController, state: State) -> None:
    """Put the machine in ``state`` with the context that state has in a real meal."""
    if state not in (State.IDLE,):
        controller.meal = MealRun(meal_id="meal-test", food="rice", started=0.0, bite_index=1, attempt=1)
        controller.meal.spoon_checked = True
    controller.pending = State.TO_STANDOFF if state is State.AWAITING_GO else None
    controller.paused_from = State.APPROACHING if state is State.PAUSED else None
    controller.force_state(state)


@pytest.mark.parametrize("state", list(State))
@pytest.mark.parametrize("kind", list(CommandKind))
async def test_every_command_in_every_state_is_taken_or_refused_with_a_reason(
    state: State, kind: CommandKind
) -> None:
    controller, _bus = await _controller()
    try:
        _force(controller, state)
        args = {"food": "rice"} if kind is CommandKind.FEED else {}
        result = await controller.submit(Command(kind, CommandSource.HTTP, args))
        if result.accepted:
            assert result.code == "ok"
        else:
            assert result.reason, f"{kind} in {state} refused without a reason"
            assert result.code != "ok"
            assert result.state_after == state.value, "a refused command changed the state"
        # the rules a person relies on
        if kind is CommandKind.ESTOP:
            assert result.accepted and result.state_after == State.ESTOPPED.value
            assert controller.driver.arm.halted
        if kind is CommandKind.RESET:
            assert result.accepted == (state in (State.ESTOPPED, State.FAULT))
        if state is State.ESTOPPED and kind not in (CommandKind.ESTOP, CommandKind.RESET):
            assert not result.accepted
            assert "reset" in result.reason
        if kind is CommandKind.GO and state in MOVING:
            assert not result.accepted
        if kind is CommandKind.PAUSE:
            assert result.accepted == (state in PAUSABLE)
        if kind is CommandKind.CANCEL and state in (BUSY | {State.AWAITING_GO, State.WAITING_BITE}) - {
            State.RETREATING
        }:
            # Where each flow's state declares cancel goes (the feed flow's: back from the face first).
            cancel_to = State.spec(state.value).cancel_to if state is not State.AWAITING_GO else None
            if state is State.AWAITING_GO or state in FEED_STATES:
                assert result.accepted and result.state_after == State.RETREATING.value
            elif cancel_to is not None:
                assert result.accepted and result.state_after == cancel_to.value
            else:
                assert not result.accepted and result.reason
        if kind in NOT_YET and state not in (State.ESTOPPED, State.FAULT):
            assert not result.accepted and result.code == "not_available"
    finally:
        await controller.stop()


async def _wait_state(controller: MealController, state: State, ticks: int = 20_000) -> None:
    for _ in range(ticks):
        if controller.state is state:
            return
        if controller.state is State.FAULT:
            raise AssertionError(f"fault: {controller.fault_message}")
        await controller.timers.next_tick()
    raise AssertionError(f"never reached {state}; stuck in {controller.state}")


@pytest.fixture
async def bite_mode() -> AsyncIterator[tuple[MealController, EventBus]]:
    controller, bus = await _controller(autonomy="bite")
    yield controller, bus
    await controller.stop()


async def test_a_bite_on_the_fake_goes_through_every_feed_state(
    bite_mode: tuple[MealController, EventBus],
) -> None:
    controller, bus = bite_mode
    seen: list[str] = []
    bus.listen(lambda e: seen.append(e.data["state"]) if e.kind is EventKind.STATE else None)
    assert (await controller.submit(Command(CommandKind.START_MEAL, CommandSource.CLI))).accepted
    await _wait_state(controller, State.IDLE)
    assert controller.meal is not None and controller.spoon_cal is not None
    assert (await controller.submit(Command(CommandKind.GO, CommandSource.CLI))).accepted
    await _wait_state(controller, State.WAITING_BITE)
    await _wait_state(controller, State.IDLE)
    for state in (
        "calibrating",
        "acquiring",
        "verifying",
        "to_standoff",
        "approaching",
        "waiting_bite",
        "retreating",
    ):
        assert state in seen
    bites = [e for e in bus.last.values() if e.kind is EventKind.BITE]
    assert bites and bites[0].data["result"] == "taken"


async def test_step_mode_waits_for_go_before_each_motion() -> None:
    controller, _bus = await _controller(autonomy="step")
    try:
        await controller.submit(Command(CommandKind.START_MEAL, CommandSource.CLI))
        await _wait_state(controller, State.IDLE)
        await controller.submit(Command(CommandKind.GO, CommandSource.CLI))
        await _wait_state(controller, State.AWAITING_GO)
        assert controller.pending is State.TO_STANDOFF
        # nothing moves while it waits
        q = controller.driver.arm.joint_state().positions
        for _ in range(60):
            await controller.timers.next_tick()
        assert (controller.driver.arm.joint_state().positions == q).all()
        assert "go" in controller.waiting_for()
        await controller.submit(Command(CommandKind.GO, CommandSource.CLI))
        await _wait_state(controller, State.AWAITING_GO)
        assert controller.pending is State.APPROACHING
    finally:
        await controller.stop()


async def test_auto_mode_continues_by_itself() -> None:
    controller, bus = await _controller(autonomy="auto", auto_continue_s=0.5)
    try:
        bites: list[dict[str, object]] = []
        bus.listen(lambda e: bites.append(e.data) if e.kind is EventKind.BITE else None)
        await controller.submit(Command(CommandKind.START_MEAL, CommandSource.CLI))
        for _ in range(60_000):
            if len(bites) >= 2:
                break
            await controller.timers.next_tick()
        assert len(bites) >= 2
    finally:
        await controller.stop()


async def test_settings_are_locked_while_moving(bite_mode: tuple[MealController, EventBus]) -> None:
    from feedd.errors import ConfigError, MotionLocked

    controller, _bus = bite_mode
    controller.update_settings({"max_rescoops": 2})
    assert controller.settings.max_rescoops == 2
    with pytest.raises(ConfigError):
        controller.update_settings({"distance_to_mouth_m": 0.5})
    await controller.submit(Command(CommandKind.START_MEAL, CommandSource.CLI))
    await _wait_state(controller, State.CALIBRATING)
    with pytest.raises(MotionLocked):
        controller.update_settings({"max_rescoops": 1})
    assert controller.settings.max_rescoops == 2
    await asyncio.sleep(0)


async def test_a_go_during_the_calibration_after_start_meal_is_held_and_taken(
    bite_mode: tuple[MealController, EventBus],
) -> None:
    """README: "press Start meal, then Go". A go that lands while the empty spoon is being checked is
    held (shown as pending_go) and starts the bite when the check ends, instead of a 409."""
    controller, bus = bite_mode
    seen: list[str] = []
    bus.listen(lambda e: seen.append(e.data["state"]) if e.kind is EventKind.STATE else None)
    assert (await controller.submit(Command(CommandKind.START_MEAL, CommandSource.HTTP))).accepted
    assert controller.state is State.CALIBRATING and controller.status()["pending_go"] is False
    go = await controller.submit(Command(CommandKind.GO, CommandSource.SWITCH))
    assert go.accepted and go.state_after == State.CALIBRATING.value
    assert controller.status()["pending_go"] is True
    await _wait_state(controller, State.ACQUIRING)
    assert State.IDLE.value not in seen[seen.index(State.CALIBRATING.value) :], "the held go was not taken"
    assert controller.status()["pending_go"] is False
    await _wait_state(controller, State.WAITING_BITE)


async def test_a_go_while_the_checked_spoon_goes_home_is_taken_too(
    bite_mode: tuple[MealController, EventBus],
) -> None:
    """Found serving from the README: a go after the check, while the spoon went home (still
    calibrating), was accepted and then lost: the meal stopped idle, asking for a go again."""
    controller, bus = bite_mode
    seen: list[str] = []
    bus.listen(lambda e: seen.append(e.data["state"]) if e.kind is EventKind.STATE else None)
    assert (await controller.submit(Command(CommandKind.START_MEAL, CommandSource.HTTP))).accepted
    for _ in range(20_000):
        motion = controller.loop.motion
        if controller.state is State.CALIBRATING and motion is not None and motion.name == "home":
            break
        await controller.timers.next_tick()
    else:
        raise AssertionError("the calibration never went home")
    go = await controller.submit(Command(CommandKind.GO, CommandSource.HTTP))
    assert go.accepted and controller.status()["pending_go"] is True
    await _wait_state(controller, State.ACQUIRING)
    assert State.IDLE.value not in seen[seen.index(State.CALIBRATING.value) :], "the held go was lost"


async def test_a_held_go_is_void_after_cancel(bite_mode: tuple[MealController, EventBus]) -> None:
    controller, _bus = bite_mode
    assert (await controller.submit(Command(CommandKind.START_MEAL, CommandSource.HTTP))).accepted
    assert (await controller.submit(Command(CommandKind.GO, CommandSource.HTTP))).accepted
    assert (await controller.submit(Command(CommandKind.CANCEL, CommandSource.HTTP))).accepted
    assert controller.status()["pending_go"] is False
    await _wait_state(controller, State.IDLE)
    for _ in range(50):
        await controller.timers.next_tick()
    assert controller.state is State.IDLE and controller.meal is None, "a voided go started a bite"
