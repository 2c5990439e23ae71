"""Faults injected into the real sim (``driver.sim.faults``, sim/faults.py), each with its safe
reaction:

| fault               | reaction                                                                     |
|---------------------|------------------------------------------------------------------------------|
| camera_stopped      | no new frame: the mouth estimate ages, the approach holds, then face-lost     |
|                     | retreat (back off, home)                                                      |
| camera_frozen       | same pixels with new stamps, while the spoon moves near the face: the frames   |
|                     | are refused as stale (fault event camera_frozen), then as camera_stopped      |
| driver_disconnected | DriverError from the arm: fault with the driver's reason, arm halted, logged  |
| render_stalled      | the physics thread blocks; the event loop does not: an e-stop is served at once|
| loop stalled        | the driver's watchdog halts the arm; the controller faults (test_safety_watchdog)|

Lockstep, peanuts with few grains, step autonomy (each motion waits for go), a short face-lost grace.
The camera faults start from "waiting for go to the face" set directly (no scoop first).
"""

from __future__ import annotations

import asyncio
import os
import signal
import time
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from feedd.commands import Command, CommandKind, CommandResult, CommandSource
from feedd.config import load_config, parse_config
from feedd.daemon import Daemon
from feedd.drivers.protocol import DriverError, Health
from feedd.events import Event, EventKind
from feedd.flows import MealController, MealRun, State
from sim.driver import sim_handle
from sim.faults import SimFaults

pytestmark = pytest.mark.sim

TICKS = 60 * 300


@pytest.fixture
async def daemon(tmp_path: Path) -> AsyncIterator[Daemon]:
    data = load_config(environ={}).model_dump(mode="json")
    data["driver"].update(realtime=False, seed=3)
    data["driver"]["settings"].update({"food": "peanuts", "grain_count": 12})
    data["meal"].update(
        {"autonomy": "step", "scoop_speed_factor": 1.0, "max_rescoops": 0, "spoon_threshold": 0.99}
    )
    data["safety"].update({"face_lost_retreat_s": 1.5})
    data["control"]["watchdog_s"] = 0.5  # not what these tests are about: no trip on a loaded machine
    data["store"]["data_dir"] = str(tmp_path)
    data["inputs"]["udp"]["enabled"] = False
    d = Daemon(parse_config(data))
    await d.start()
    yield d
    await d.stop()


def faults(d: Daemon) -> SimFaults:
    return sim_handle(d.driver).faults


async def submit(d: Daemon, kind: CommandKind) -> CommandResult:
    return await d.submit(Command(kind, CommandSource.HTTP))


async def wait_for(c: MealController, state: State) -> None:
    for _ in range(TICKS):
        if c.state is state:
            return
        if c.state is State.FAULT:
            raise AssertionError(f"fault on the way to {state}: {c.fault_message}")
        await c.timers.next_tick()
    raise AssertionError(f"never reached {state}; in {c.state}")


def tool(c: MealController) -> np.ndarray:
    return c.kin.tool_pose(c.driver.arm.joint_state().positions)[:3, 3]


async def _ready_to_deliver(d: Daemon) -> None:
    """Straight to "waiting for the go that brings the spoon to the face", arm at home: the scoop
    before it is not what these faults are about, and skipping it keeps the test to seconds."""
    c = d.controller
    await wait_for(c, State.IDLE)
    if c.meal is None:
        c.meal = MealRun(
            meal_id="meal-faults", food="peanuts", started=c.clock.now(), bite_index=1, attempt=1
        )
    c.pending = State.TO_STANDOFF
    c.force_state(State.AWAITING_GO)


async def _deliver_until_face_lost(d: Daemon, events: list[Event]) -> list[dict[str, Any]]:
    c = d.controller
    start = len(events)
    assert (await submit(d, CommandKind.GO)).accepted
    await wait_for(c, State.RETREATING)
    new = events[start:]
    assert any(e.kind is EventKind.FAULT and e.data["code"] == "face_lost" for e in new), "no face_lost"
    approach = [e.data for e in new if e.kind is EventKind.MOTION and e.data["motion"] == "to_standoff"]
    assert approach and approach[-1]["result"] == "goal_lost"
    held = [m for m in approach if m["holding"]]
    assert held, "the approach never held"
    # While it held the spoon stayed where it was.
    spread = np.ptp(np.array([m["tool_position"] for m in held]), axis=0)
    assert float(np.max(spread)) < 0.005, spread
    await wait_for(c, State.IDLE)
    assert np.linalg.norm(tool(c) - c.kin.tool_pose(c.home_q)[:3, 3]) < 0.02, "the retreat did not go home"
    return approach


async def test_a_stopped_then_a_frozen_scene_camera_hold_the_approach_then_retreat(daemon: Daemon) -> None:
    c = daemon.controller
    events: list[Event] = []
    daemon.bus.listen(events.append)

    await _ready_to_deliver(daemon)
    faults(daemon).inject("camera_stopped", camera="scene")
    await _deliver_until_face_lost(daemon, events)
    assert c.status()["mouth"]["age_s"] > c.config.safety.mouth_max_age_s
    faults(daemon).clear("camera_stopped")

    await _ready_to_deliver(daemon)
    await c.timers.sleep(0.5)  # a fresh estimate before the freeze: the approach starts moving
    faults(daemon).inject("camera_frozen", camera="scene")
    approach = await _deliver_until_face_lost(daemon, events)
    assert not approach[0]["holding"], "the frozen camera should look live until the spoon moves"
    frozen = [e for e in events if e.kind is EventKind.FAULT and e.data["code"] == "camera_frozen"]
    assert len(frozen) == 1
    assert c.status()["health"]["scene_camera_frozen"] is True
    faults(daemon).clear("camera_frozen")
    await c.timers.sleep(1.0)
    # A head that moves again (new pixels) ends the freeze... in a still sim scene the pixels only
    # change when something moves: the next delivery's spoon motion does that, and it is not refused.
    assert c.state is State.IDLE


async def test_a_disconnected_driver_faults_with_its_reason_and_halts(daemon: Daemon) -> None:
    c = daemon.controller
    assert (await submit(daemon, CommandKind.START_MEAL)).accepted
    await c.timers.sleep(0.5)
    assert c.state is State.CALIBRATING and c.moving
    faults(daemon).inject("driver_disconnected", reason="EtherCAT link lost (injected)")
    await c.timers.sleep(0.2)
    assert c.state is State.FAULT
    assert "EtherCAT link lost" in c.fault_message
    assert daemon.driver.arm.halted
    assert daemon.driver.arm.health().status is Health.DISCONNECTED
    status = daemon.status()
    assert status["state"] == "fault" and "EtherCAT" in status["fault"]
    # a reset cannot bring back an arm that is not there
    refused = await submit(daemon, CommandKind.RESET)
    assert not refused.accepted and "EtherCAT" in refused.reason
    daemon.store.flush()
    logged = daemon.store.list_faults()
    assert any("EtherCAT link lost" in f.message for f in logged), logged
    faults(daemon).clear("driver_disconnected")
    assert (await submit(daemon, CommandKind.RESET)).accepted
    with pytest.raises(DriverError):
        faults(daemon).inject("driver_disconnected")
        daemon.driver.arm.joint_state()


async def test_the_physics_process_dying_mid_meal_is_a_fault_that_says_so(daemon: Daemon) -> None:
    c = daemon.controller
    engine = sim_handle(daemon.driver).engine
    assert (await submit(daemon, CommandKind.START_MEAL)).accepted
    await c.timers.sleep(0.5)
    assert c.moving and engine.pid is not None
    os.kill(engine.pid, signal.SIGKILL)
    deadline = time.monotonic() + 30
    while c.state is not State.FAULT:
        assert time.monotonic() < deadline, c.state
        await asyncio.sleep(0.01)
    assert "physics process died" in c.fault_message
    assert daemon.driver.arm.halted
    assert daemon.driver.arm.health().status is Health.FAULT
    refused = await submit(daemon, CommandKind.RESET)
    assert not refused.accepted and "physics process died" in refused.reason
    assert (await submit(daemon, CommandKind.ESTOP)).accepted, "the e-stop is served without a sim"
    daemon.store.flush()
    assert any("physics process died" in f.message for f in daemon.store.list_faults())


async def test_a_stalled_render_does_not_block_the_loop_and_the_estop_is_served(daemon: Daemon) -> None:
    c = daemon.controller
    engine = sim_handle(daemon.driver).engine
    assert (await submit(daemon, CommandKind.START_MEAL)).accepted
    await c.timers.sleep(0.5)
    assert c.moving
    faults(daemon).inject("render_stalled", camera="scene", seconds=0.6)
    deadline = time.monotonic() + 5
    while engine.camera_slots["scene"].stall_next_render_s > 0:  # wait until the stall has begun
        assert time.monotonic() < deadline
        await asyncio.sleep(0.005)
    ticks = c.tick_count
    slept = time.monotonic()
    await asyncio.sleep(0.02)
    assert time.monotonic() - slept < 0.1, "the event loop was blocked by the render"
    sent = time.monotonic()
    result = await submit(daemon, CommandKind.ESTOP)
    served = time.monotonic() - sent
    assert result.accepted and served < 0.1, served
    assert daemon.driver.arm.halted
    assert c.tick_count == ticks, "the stall was over before the e-stop: the test proves nothing"
    await c.timers.sleep(0.2)  # the stall ends; the latch holds, and the watchdog did not fire
    assert c.state is State.ESTOPPED
    assert "watchdog" not in daemon.driver.arm.health().detail
