"""The Franka plugin against franky-sim: a real libfranka connection, a simulated robot."""

from __future__ import annotations

import asyncio
import time

import numpy as np
import pytest
from feedd.drivers import conformance
from feedd.drivers.protocol import Driver, DriverError, DriverHalted, DriverOptions, GripResult, Health

from feedd_franka.driver import create_driver

pytestmark = pytest.mark.sim


async def test_the_plugin_passes_the_conformance_suite(franka: Driver) -> None:
    passed = await conformance.run_conformance(franka)
    assert passed == [check.__name__ for check in conformance.CHECKS]


async def _move_wrist(driver: Driver, delta: float, seconds: float) -> None:
    arm = driver.arm
    target = arm.joint_state().positions.copy()
    target[6] += delta
    for _ in range(round(seconds / 0.02)):
        arm.command_joints(target)
        await driver.clock.advance(0.02)


async def test_halt_from_another_thread_stops_within_a_tick(franka: Driver) -> None:
    arm = franka.arm
    await arm.enable()
    # As the conformance check: braking from faster takes longer. The ramp up is wall-clock time, so a
    # loaded CI machine may need more than the nominal 0.1 s of commands before the wrist is moving.
    target = arm.joint_state().positions.copy()
    target[6] += 0.5
    for _ in range(50):
        arm.command_joints(target)
        await franka.clock.advance(0.02)
        if np.max(np.abs(arm.joint_state().velocities)) > 0.05:
            break
    assert np.max(np.abs(arm.joint_state().velocities)) > 0.05, "the wrist never started moving"
    halted_at = time.monotonic()
    await asyncio.to_thread(arm.halt)
    await franka.clock.advance(0.02)
    stopped = arm.joint_state()
    await asyncio.sleep(0.3)
    drift = np.max(np.abs(arm.joint_state().positions - stopped.positions))
    assert drift < 2e-3, f"kept moving {drift:.4f} rad after halt + one tick"
    assert stopped.stamp - halted_at < 1.0
    with pytest.raises(DriverHalted):
        arm.command_joints(stopped.positions)


async def test_the_watchdog_halts_on_silence(franka: Driver) -> None:
    arm = franka.arm
    await arm.enable()
    arm.set_watchdog(0.25)  # above the event loop's stalls on a loaded 2-core CI machine
    await _move_wrist(franka, 0.3, 0.2)
    time.sleep(0.6)  # noqa: ASYNC251 - the daemon is frozen: nothing but the driver thread runs
    report = arm.health()
    assert arm.halted and report.status is Health.FAULT and report.detail.startswith("watchdog:")
    held = arm.joint_state().positions.copy()
    await asyncio.sleep(0.3)
    drift = np.max(np.abs(arm.joint_state().positions - held))
    assert drift < 2e-3, f"the halted arm moved {drift:.4f} rad; health {arm.health()}"
    await arm.enable()
    assert arm.health().status is Health.OK


async def test_a_grasp_on_nothing_reports_empty_and_a_release_opens(franka: Driver) -> None:
    arm = franka.arm
    await arm.enable()
    opened = await arm.release(0.07)
    assert opened.result is GripResult.EMPTY and abs(opened.width - 0.07) < 0.005
    closed = await arm.grasp(0.0)
    assert closed.result is GripResult.EMPTY and closed.width < 0.005
    assert arm.gripper() == closed


async def test_a_target_outside_the_box_is_refused_and_nothing_moves(franka: Driver) -> None:
    arm = franka.arm
    await arm.enable()
    start = arm.joint_state().positions.copy()
    target = start.copy()
    target[3] = 0.0  # the elbow straight: beyond the Panda's joint 4 limit
    with pytest.raises(DriverError, match="joint 4 target"):
        arm.command_joints(target)
    await franka.clock.advance(0.2)
    assert np.max(np.abs(arm.joint_state().positions - start)) < 1e-3


async def test_a_robot_outside_the_box_at_start_is_refused(franky_sim_host: str) -> None:
    # franky-sim starts with joint 6 at 1.57 rad: a box that stops at 1.5 excludes it.
    upper = [2.8, 1.7, 2.8, -0.1, 2.8, 1.5, 2.8]
    with pytest.raises(DriverError, match=r"joint 6 is at 1\.57.*joint_upper"):
        await create_driver(DriverOptions(settings={"host": franky_sim_host, "joint_upper": upper}))


async def test_an_unreachable_robot_is_a_clear_error() -> None:
    # Nothing listens on this loopback address: libfranka's connection is refused.
    with pytest.raises(DriverError, match=r"driver.settings.host = '127.3.2.1'"):
        await create_driver(DriverOptions(settings={"host": "127.3.2.1", "connect_timeout_s": 5.0}))
