"""The command watchdog between the control loop and the driver, and loop lag in the tick metrics.

No command or heartbeat for ``control.watchdog_s`` of wall time halts the arm, in the driver (a thread
of the sim's, not the event loop). A halt mid-motion or mid-step stays: the controller faults with the
driver's reason and nothing resumes by itself. A halt of an arm at rest (idle, nothing commanded,
joints still) halted nothing, so the runtime enables it again and publishes ``watchdog_at_rest``; more
than three of those in a minute is a fault again. Tested by freezing the event loop (a blocking call
inside a loop callback).
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from feedd.commands import Command, CommandKind, CommandSource
from feedd.config import Config, load_config, parse_config
from feedd.daemon import Daemon
from feedd.events import EventBus, EventKind
from feedd.flows import MealController, State
from feedd.runtime import runtime
from tests.fakes import dip_demo, fake_driver, make_config

FREEZE_S = 0.5
# Shorter than the freeze, longer than the 0.1 s default: on a shared 2-core machine the loop thread
# was seen descheduled for 0.1-0.13 s now and then, and these tests must fail only for a real freeze.
WATCHDOG_S = 0.25


def _freeze_loop(seconds: float) -> None:
    """Block the event loop from inside one of its callbacks, as a stuck call in the daemon would."""
    asyncio.get_running_loop().call_soon(time.sleep, seconds)


async def _until(controller: MealController, state: State, ticks: int = 60 * 300) -> None:
    for _ in range(ticks):
        if controller.state is state:
            return
        await controller.timers.next_tick()
    raise AssertionError(f"never reached {state}; in {controller.state} ({controller.fault_message})")


async def test_an_idle_loop_keeps_the_watchdog_fed_and_a_frozen_one_recovers_at_rest_up_to_a_limit() -> None:
    config = make_config(watchdog_s=WATCHDOG_S)
    driver, _world = fake_driver(config)
    bus = EventBus(driver.clock.now)
    notices: list[dict[str, Any]] = []
    bus.listen(lambda e: notices.append(e.data) if e.kind is EventKind.FAULT else None)
    controller = MealController(driver, config, bus, lockstep=True, scoop_demo=dip_demo())
    await controller.start()
    try:
        wall_end = time.monotonic() + 0.4
        while time.monotonic() < wall_end:  # idle, 0.4 s of wall time: heartbeats every tick
            await controller.timers.next_tick()
        assert not driver.arm.halted and controller.state is State.IDLE
        for n in range(1, runtime.AT_REST_RECOVERIES_MAX + 1):
            _freeze_loop(FREEZE_S)
            await controller.timers.sleep(0.1)
            assert controller.state is State.IDLE, controller.fault_message
            assert not driver.arm.halted, "an arm halted at rest was not enabled again"
            assert controller.status()["health"]["loop"]["watchdog_recoveries_at_rest"] == n
        assert [n["code"] for n in notices] == ["watchdog_at_rest"] * runtime.AT_REST_RECOVERIES_MAX
        assert "watchdog:" in notices[0]["message"] and "enabled again" in notices[0]["message"]
        # One more within the minute: not merely a busy computer; a latched fault with the reason.
        _freeze_loop(FREEZE_S)
        await controller.timers.sleep(0.1)
        assert controller.state is State.FAULT
        assert "watchdog" in controller.fault_message
        assert driver.arm.halted
        assert (
            await controller.submit(Command(CommandKind.GO, CommandSource.HTTP))
        ).code == "command_refused"
    finally:
        await controller.stop()


async def test_a_halt_of_a_motion_that_ended_in_the_stall_is_not_rest() -> None:
    """A pause taken during the stall stops the motion before the halt is seen: the machine is then
    in a state that is not busy with nothing commanded, but the halt stopped a moving arm."""
    config = make_config(watchdog_s=WATCHDOG_S)
    driver, _world = fake_driver(config)
    controller = MealController(
        driver, config, EventBus(driver.clock.now), lockstep=True, scoop_demo=dip_demo()
    )
    await controller.start()
    try:
        await controller.timers.sleep(0.1)

        def motion_stopped_then_stall() -> None:
            controller.loop.motion_ended_tick = controller.loop.tick_count
            time.sleep(FREEZE_S)

        asyncio.get_running_loop().call_soon(motion_stopped_then_stall)
        await controller.timers.sleep(0.1)
        assert controller.state is State.FAULT and "watchdog" in controller.fault_message
        assert controller.status()["health"]["loop"]["watchdog_recoveries_at_rest"] == 0
    finally:
        await controller.stop()


def fast_sim_config(data_dir: Path, *, realtime: bool = False, **sections: dict[str, Any]) -> Config:
    data = load_config(environ={}).model_dump(mode="json")
    data["driver"].update(realtime=realtime, seed=3)
    data["driver"]["settings"].update({"food": "peanuts", "grain_count": 10})
    data["store"]["data_dir"] = str(data_dir)
    data["inputs"]["udp"]["enabled"] = False
    data["control"]["watchdog_s"] = WATCHDOG_S
    for name, changes in sections.items():
        data[name].update(changes)
    return parse_config(data)


@pytest.fixture
async def lockstep_daemon(tmp_path: Path) -> AsyncIterator[Daemon]:
    d = Daemon(fast_sim_config(tmp_path))
    await d.start()
    yield d
    await d.stop()


@pytest.mark.sim
async def test_a_loop_frozen_mid_motion_halts_the_sim_arm_and_the_controller_faults(
    lockstep_daemon: Daemon,
) -> None:
    c = lockstep_daemon.controller
    arm = lockstep_daemon.driver.arm
    # Lockstep: minutes of sim time pass without a trip, renders and vision included.
    assert (await c.submit(Command(CommandKind.START_MEAL, CommandSource.HTTP))).accepted
    await c.timers.sleep(0.8)
    assert c.state is State.CALIBRATING and not arm.halted, c.fault_message
    moving = np.abs(arm.joint_state().velocities).max()
    assert moving > 0.01
    _freeze_loop(FREEZE_S)
    await c.timers.next_tick()
    assert arm.halted, "the driver's watchdog did not halt the arm during the freeze"
    await c.timers.sleep(0.1)
    assert c.state is State.FAULT
    assert "watchdog" in c.fault_message and "halted" in c.fault_message
    held = arm.joint_state().positions.copy()
    await c.timers.sleep(1.0)
    assert np.abs(arm.joint_state().positions - held).max() < 2e-3, "the arm moved after the watchdog"
    assert c.status()["fault"] == c.fault_message
    # Recovery is explicit: reset, and the next motion starts from where it stopped.
    assert (await c.submit(Command(CommandKind.RESET, CommandSource.HTTP))).accepted
    assert not arm.halted and c.displaced


@pytest.mark.sim
async def test_real_time_lag_is_counted_and_a_stall_trips_the_watchdog(tmp_path: Path) -> None:
    d = Daemon(fast_sim_config(tmp_path, realtime=True))
    await d.start()
    try:
        c = d.controller
        await asyncio.sleep(1.0)
        loop_health = c.status()["health"]["loop"]
        assert loop_health["lag_basis"] == "wall"
        assert not d.driver.arm.halted, c.fault_message
        late_before = loop_health["tick_late"]
        _freeze_loop(0.4)
        await asyncio.sleep(0.01)  # wakes once the freeze is over
        await asyncio.sleep(0.3)
        loop_health = c.status()["health"]["loop"]
        assert loop_health["tick_late"] > late_before
        assert loop_health["lag_max_s"] >= 0.3
        assert loop_health["tick_overruns"] == 0 or loop_health["tick_compute_max_s"] > 1 / 60
        # Idle: the stall tripped the watchdog and the arm, still, was enabled again.
        assert loop_health["watchdog_recoveries_at_rest"] == 1
        assert c.state is State.IDLE and not d.driver.arm.halted, c.fault_message
    finally:
        await d.stop()
