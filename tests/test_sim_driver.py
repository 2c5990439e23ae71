"""The sim driver: settings, halt, gripper, camera geometry, clock modes and repeatability."""

from __future__ import annotations

import asyncio
import os
import signal
import threading
import time
from collections.abc import AsyncIterator

import numpy as np
import pytest

from feedd.drivers.protocol import (
    Driver,
    DriverError,
    DriverHalted,
    DriverOptions,
    GripResult,
    Health,
    ToolName,
)
from feedd.errors import ConfigError
from sim import operations, world
from sim.cameras import CameraSchedule, CameraSlot, CameraSpec, metric_depth
from sim.driver import create_driver, sim_handle
from sim.engine import SimEngine
from sim.settings import parse_settings
from sim.spoon import SPOON_GRIP_WIDTH

CAMERAS_OFF = {"scene_camera": {"rate_hz": 0}, "spoon_camera": {"rate_hz": 0}}


def _engine(driver: Driver) -> SimEngine:
    engine = sim_handle(driver).engine
    return engine


@pytest.fixture
async def driver() -> AsyncIterator[Driver]:
    sim = await create_driver(DriverOptions(settings=CAMERAS_OFF))
    try:
        yield sim
    finally:
        await sim.close()


# --- settings ------------------------------------------------------------------------------


def test_unknown_setting_is_a_config_error_naming_its_path() -> None:
    with pytest.raises(ConfigError, match=r"driver\.settings\.scene_camera\.fps: unknown setting"):
        parse_settings({"scene_camera": {"fps": 5}})
    with pytest.raises(ConfigError, match=r"driver\.settings\.colour"):
        parse_settings({"colour": "red"})


def test_invalid_setting_values_are_config_errors() -> None:
    with pytest.raises(ConfigError, match=r"driver\.settings\.food"):
        parse_settings({"food": "soup"})
    with pytest.raises(ConfigError, match=r"driver\.settings\.bite_reach"):
        parse_settings({"bite_reach": -0.01})
    with pytest.raises(ConfigError, match=r"driver\.settings\.start_joints"):
        parse_settings({"start_joints": [0.0, 1.0]})


def test_partial_camera_settings_keep_the_other_defaults() -> None:
    settings = parse_settings({"spoon_camera": {"rate_hz": 0}})
    assert settings.spoon_camera.rate_hz == 0
    assert (settings.spoon_camera.width, settings.spoon_camera.height) == (160, 120)
    assert settings.scene_camera.rate_hz > 0


async def test_create_driver_refuses_an_unknown_setting_before_starting() -> None:
    threads = threading.active_count()
    with pytest.raises(ConfigError, match="unknown setting"):
        await create_driver(DriverOptions(settings={"physics": {"hz": 60}}))
    assert threading.active_count() == threads


# --- pure camera math ---------------------------------------------------------------------


def test_metric_depth_inverts_the_opengl_depth_buffer() -> None:
    near, far = 0.05, 3.0
    depths = np.array([0.1, 0.5, 2.0])
    buffer = (far / (far - near)) * (1 - near / depths)  # OpenGL's window-space depth
    assert np.allclose(metric_depth(buffer.astype(np.float32), near, far), depths, rtol=1e-4)
    assert metric_depth(np.ones(1, dtype=np.float32), near, far)[0] == 0.0


def test_camera_schedule_renders_at_its_rate_and_stops_at_zero() -> None:
    slot = CameraSlot(CameraSpec("c", 8, 6, 60.0, 0.1, 2.0, False), rate_hz=5.0)
    schedule = CameraSchedule(slot)
    due = [k for k in range(240) if schedule.due(k / 240)]
    assert len(due) == 5 and due[0] == 0
    slot.set_rate(0.0)
    assert not any(schedule.due(1 + k / 240) for k in range(240))
    with pytest.raises(ValueError):
        slot.set_rate(-1.0)


# --- the running sim ----------------------------------------------------------------------


@pytest.mark.sim
async def test_commands_are_refused_until_enable(driver: Driver) -> None:
    assert driver.arm.halted
    with pytest.raises(DriverHalted):
        driver.arm.command_joints(driver.arm.joint_state().positions)
    await driver.arm.enable()
    driver.arm.command_joints(driver.arm.joint_state().positions)
    with pytest.raises(DriverError):
        driver.arm.command_joints(np.zeros(3))


@pytest.mark.sim
async def test_halt_from_another_thread_stops_the_arm_within_one_tick(driver: Driver) -> None:
    arm = driver.arm
    await arm.enable()
    start = arm.joint_state().positions.copy()
    target = start.copy()
    target[0] += 0.6
    for _ in range(10):
        arm.command_joints(target)
        await driver.clock.advance(0.02)
    assert np.max(np.abs(arm.joint_state().velocities)) > 0.5, "the arm should be moving fast"
    halter = threading.Thread(target=arm.halt)
    halter.start()
    halter.join()
    assert arm.halted
    await driver.clock.advance(0.02)  # one control tick
    stopped = arm.joint_state()
    assert np.max(np.abs(stopped.velocities)) < 0.05
    for _ in range(25):
        await driver.clock.advance(0.02)
    assert np.max(np.abs(arm.joint_state().positions - stopped.positions)) < 1e-3
    with pytest.raises(DriverHalted):
        arm.command_joints(target)


@pytest.mark.sim
async def test_the_spoon_starts_in_the_fingers_and_the_gripper_moves_in_clock_time(driver: Driver) -> None:
    arm = driver.arm
    held = arm.gripper()
    assert held.result is GripResult.HOLDING and held.holding is ToolName.SPOON
    assert abs(held.width - SPOON_GRIP_WIDTH) < 0.002
    await arm.enable()

    async def ticker() -> None:
        while True:
            await driver.clock.advance(0.02)

    ticking = asyncio.create_task(ticker())
    try:
        started = driver.clock.now()
        opened = await asyncio.wait_for(arm.release(0.06), timeout=60)
        assert opened.result is GripResult.EMPTY and opened.holding is None
        assert abs(opened.width - 0.06) < 0.002
        # 2 cm per finger at 0.2 m/s: at least 0.1 s of clock time, and well under the 2 s timeout.
        assert 0.1 <= driver.clock.now() - started < 1.0
        closed = await asyncio.wait_for(arm.grasp(), timeout=60)  # the spoon fell: nothing to close on
        assert closed.result is GripResult.EMPTY and closed.width < 0.002
        # The state the gripper reports after the result: the same result, the fingers where they stopped
        # (the result comes at the end of the tick it finished in; they may have settled by a hair since).
        now = arm.gripper()
        assert (now.result, now.holding) == (closed.result, closed.holding)
        assert abs(now.width - closed.width) < 5e-4 and now.stamp >= closed.stamp
    finally:
        ticking.cancel()


@pytest.mark.sim
async def test_scene_camera_geometry_projection_and_depth_agree() -> None:
    """A red ball at a known point shows up where the intrinsics and pose project it, at its depth."""
    driver = await create_driver(DriverOptions(settings={"spoon_camera": {"rate_hz": 0}}))
    try:
        camera = driver.cameras["scene"]
        eye, target = world.SCENE_CAMERA_EYE, world.SCENE_CAMERA_TARGET
        axis = (target - eye) / np.linalg.norm(target - eye)
        ball = eye + 0.3 * axis + np.array([0.0, 0.0, 0.04])
        radius = 0.01
        await _engine(driver).run(operations.add_ball, ball, radius)
        await driver.clock.advance(0.3)
        frame = camera.latest()
        assert frame is not None and frame.depth is not None and frame.stamp > 0
        rgb = frame.rgb.astype(int)
        # red however it is shaded: the lit side alone would pull the centroid toward the light
        red = (rgb[:, :, 0] > 40) & (rgb[:, :, 0] > 3 * rgb[:, :, 1]) & (rgb[:, :, 0] > 3 * rgb[:, :, 2])
        assert red.sum() > 20
        rows, cols = np.nonzero(red)
        k = frame.intrinsics
        in_camera = np.linalg.inv(frame.camera_pose) @ np.append(ball, 1.0)
        u = k.fx * in_camera[0] / in_camera[2] + k.cx
        v = k.fy * in_camera[1] / in_camera[2] + k.cy
        assert abs(cols.mean() - u) < 1.0 and abs(rows.mean() - v) < 1.0
        centre_depth = float(frame.depth[round(v), round(u)])
        assert abs(centre_depth - (in_camera[2] - radius)) < 0.003
        assert np.allclose(frame.camera_pose, world.look_at_pose(eye, target))
    finally:
        await driver.close()


@pytest.mark.sim
async def test_spoon_camera_follows_the_hand_and_sees_the_blue_spoon() -> None:
    driver = await create_driver(DriverOptions(settings={"scene_camera": {"rate_hz": 0}}))
    try:
        await driver.clock.advance(0.15)
        frame = driver.cameras["spoon"].latest()
        assert frame is not None and frame.depth is not None  # depth: portion control's 3D volume
        assert frame.rgb.shape == (120, 160, 3) and frame.depth.shape == (120, 160)
        rgb = frame.rgb.astype(int)
        blue = (rgb[:, :, 2] > 150) & (rgb[:, :, 0] < 100)
        assert blue[30:90, 50:110].mean() > 0.3, "the spoon's bowl fills the middle of the view"
        tool = driver.arm.kinematics.tool_pose(driver.arm.joint_state().positions)
        to_bowl = tool[:3, 3] - frame.camera_pose[:3, 3]
        assert np.dot(frame.camera_pose[:3, 2], to_bowl / np.linalg.norm(to_bowl)) > 0.99
    finally:
        await driver.close()


@pytest.mark.sim
async def test_fast_mode_is_repeatable_with_the_same_seed() -> None:
    async def run(seed: int) -> tuple[np.ndarray, np.ndarray]:
        sim = await create_driver(DriverOptions(seed=seed, settings={**CAMERAS_OFF, "head_motion": "drift"}))
        try:
            await sim.arm.enable()
            start = sim.arm.joint_state().positions
            for k in range(40):
                sim.arm.command_joints(
                    start + 0.3 * np.sin(k / 10) * np.ones(7) * np.array([1, 0, 0, 1, 0, 1, 1])
                )
                await sim.clock.advance(0.02)
            assert sim.truth is not None
            return sim.arm.joint_state().positions, sim.truth.mouth_position()
        finally:
            await sim.close()

    first, second, other = await run(5), await run(5), await run(6)
    assert np.array_equal(first[0], second[0]) and np.array_equal(first[1], second[1])
    assert not np.array_equal(first[1], other[1])


@pytest.mark.sim
async def test_realtime_mode_keeps_sim_time_behind_wall_time() -> None:
    sim = await create_driver(DriverOptions(realtime=True, settings=CAMERAS_OFF))
    try:
        started_wall, started_sim = time.monotonic(), sim.clock.now()
        for _ in range(15):
            await sim.clock.advance(0.02)
        elapsed_sim = sim.clock.now() - started_sim
        assert elapsed_sim == pytest.approx(0.3)
        # One-sided: sim time may fall behind a busy machine, never run ahead of the wall.
        assert time.monotonic() - started_wall >= elapsed_sim - 0.03
    finally:
        await sim.close()


@pytest.mark.sim
async def test_clock_rejects_bad_steps_and_a_closed_sim_is_disconnected(driver: Driver) -> None:
    with pytest.raises(DriverError):
        await driver.clock.advance(-0.1)
    with pytest.raises(DriverError):
        await driver.clock.advance(float("nan"))
    await driver.close()
    assert driver.arm.health().status == Health.DISCONNECTED
    with pytest.raises(DriverError):
        await driver.clock.advance(0.02)


@pytest.mark.sim
async def test_a_dead_physics_process_is_a_fault_and_the_arm_counts_as_halted(driver: Driver) -> None:
    engine = _engine(driver)
    await driver.arm.enable()
    assert engine.pid is not None and not driver.arm.halted
    os.kill(engine.pid, signal.SIGKILL)
    with pytest.raises(DriverError, match="physics process died"):
        for _ in range(50):
            await driver.clock.advance(0.02)
    assert driver.arm.halted
    report = driver.arm.health()
    assert report.status is Health.FAULT and "exit code -9" in report.detail
    with pytest.raises(DriverError, match="cannot enable"):
        await driver.arm.enable()
    with pytest.raises(DriverError, match="physics process died"):
        await engine.run(operations.tool_pose)


@pytest.mark.sim
async def test_a_closure_is_refused_as_a_named_operation(driver: Driver) -> None:
    with pytest.raises(DriverError, match="named operation"):
        await _engine(driver).run(lambda world: world.tool_pose())
    pose = await _engine(driver).run(operations.tool_pose)
    assert pose.shape == (4, 4)
