"""Driver conformance suite: does a Driver do what feedd.drivers.protocol says?

Plain async check functions that take a connected ``Driver`` and raise AssertionError with a
message a plugin author can act on. They use only the protocol (no ground truth, nothing
sim-specific), move the arm only a little and only with its last joint (the wrist roll, which
sweeps the least space), and take a few seconds of clock time in all. Any driver plugin can run
them, e.g. from its own pytest::

    from feedd.drivers.conformance import run_conformance
    async def test_my_driver_conforms(driver):
        await run_conformance(driver)
"""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import Awaitable, Callable

import numpy as np

from feedd.drivers.protocol import (
    Driver,
    DriverHalted,
    FloatArray,
    Frame,
    GripperState,
    GripResult,
    Health,
    KinematicModel,
)

Check = Callable[[Driver], Awaitable[None]]

TICK = 0.02  # s: the control tick the checks advance the clock by
_RIGID_TOLERANCE = 1e-6
_JACOBIAN_TOLERANCE = 1e-3  # m/rad and rad/rad, against central differences
_VELOCITY_SLACK = 1.10  # measured joint speed may exceed the limit by 10 % (sampling, tracking)


def _fail(message: str) -> None:
    raise AssertionError(message)


async def _advance(driver: Driver, seconds: float, tick: float = TICK) -> None:
    for _ in range(max(1, round(seconds / tick))):
        await driver.clock.advance(tick)


def _assert_rigid(pose: FloatArray, what: str) -> None:
    pose = np.asarray(pose)
    if pose.shape != (4, 4) or not np.all(np.isfinite(pose)):
        _fail(f"{what} must be a finite 4x4 matrix, got shape {pose.shape}")
    rotation = pose[:3, :3]
    if not np.allclose(rotation @ rotation.T, np.eye(3), atol=_RIGID_TOLERANCE):
        _fail(f"{what}: rotation part is not orthonormal (R R^T = {rotation @ rotation.T})")
    if abs(np.linalg.det(rotation) - 1.0) > _RIGID_TOLERANCE:
        _fail(f"{what}: rotation part has determinant {np.linalg.det(rotation):.6f}, not +1 (a reflection?)")
    if not np.allclose(pose[3], [0.0, 0.0, 0.0, 1.0]):
        _fail(f"{what}: last row is {pose[3]}, not [0, 0, 0, 1]")


def _wrist_target(kinematics: KinematicModel, q: FloatArray, amplitude: float) -> FloatArray:
    """``q`` with the last joint moved by ``amplitude`` toward the middle of its range."""
    limits = kinematics.limits
    j = kinematics.dof - 1
    middle = 0.5 * (limits.lower[j] + limits.upper[j])
    target = q.copy()
    target[j] += amplitude if q[j] <= middle else -amplitude
    return np.clip(target, limits.lower, limits.upper)


async def check_connect_enable(driver: Driver) -> None:
    """enable() powers the arm: not halted afterwards, health not FAULT or DISCONNECTED."""
    await driver.arm.enable()
    if driver.arm.halted:
        _fail("arm.halted is still True after enable()")
    report = driver.arm.health()
    if report.status in (Health.FAULT, Health.DISCONNECTED):
        _fail(f"arm health after enable() is {report.status.value}: {report.detail}")


async def check_joint_state(driver: Driver) -> None:
    """joint_state() has dof finite positions and velocities within the limits, stamped on the clock."""
    kinematics = driver.arm.kinematics
    state = driver.arm.joint_state()
    for name, values in (("positions", state.positions), ("velocities", state.velocities)):
        arr = np.asarray(values)
        if arr.shape != (kinematics.dof,):
            _fail(f"joint_state().{name} has shape {arr.shape}, expected ({kinematics.dof},)")
        if not np.all(np.isfinite(arr)):
            _fail(f"joint_state().{name} has non-finite values: {arr}")
    limits = kinematics.limits
    slack = 1e-3
    if np.any(state.positions < limits.lower - slack) or np.any(state.positions > limits.upper + slack):
        _fail(f"joint positions {state.positions} are outside the limits [{limits.lower}, {limits.upper}]")
    if not math.isfinite(state.stamp) or state.stamp > driver.clock.now() + 1e-9:
        _fail(
            f"joint_state().stamp {state.stamp} is not a clock time at or before now() = {driver.clock.now()}"
        )


async def check_kinematics(driver: Driver) -> None:
    """dof matches the limits, the limits are sane, tool_pose of the measured q is a rigid transform."""
    kinematics = driver.arm.kinematics
    limits = kinematics.limits
    dof = kinematics.dof
    for name in ("lower", "upper", "max_velocity"):
        arr = np.asarray(getattr(limits, name))
        if arr.shape != (dof,):
            _fail(f"limits.{name} has shape {arr.shape}, expected ({dof},) for dof = {dof}")
    if not np.all(limits.lower < limits.upper):
        _fail(f"every lower limit must be below its upper limit: {limits.lower} vs {limits.upper}")
    if not np.all(limits.max_velocity > 0):
        _fail(f"every joint needs a positive velocity limit, got {limits.max_velocity}")
    _assert_rigid(kinematics.tool_pose(driver.arm.joint_state().positions), "tool_pose(measured q)")


def _rotation_vector(delta: FloatArray) -> FloatArray:
    """Small-angle rotation vector of a rotation matrix close to identity."""
    return 0.5 * np.array([delta[2, 1] - delta[1, 2], delta[0, 2] - delta[2, 0], delta[1, 0] - delta[0, 1]])


async def check_jacobian(driver: Driver) -> None:
    """jacobian(q) is 6 x dof and matches central finite differences of tool_pose at the measured q."""
    kinematics = driver.arm.kinematics
    q = driver.arm.joint_state().positions.copy()
    jac = np.asarray(kinematics.jacobian(q))
    if jac.shape != (6, kinematics.dof):
        _fail(f"jacobian has shape {jac.shape}, expected (6, {kinematics.dof})")
    eps = 1e-5
    numeric = np.zeros_like(jac)
    for i in range(kinematics.dof):
        step = np.zeros_like(q)
        step[i] = eps
        plus, minus = kinematics.tool_pose(q + step), kinematics.tool_pose(q - step)
        numeric[:3, i] = (plus[:3, 3] - minus[:3, 3]) / (2 * eps)
        numeric[3:, i] = _rotation_vector(plus[:3, :3] @ minus[:3, :3].T) / (2 * eps)
    error = np.abs(jac - numeric)
    if error.max() > _JACOBIAN_TOLERANCE:
        row, col = np.unravel_index(int(np.argmax(error)), error.shape)
        kind = "linear (rows 0-2, m/rad)" if row < 3 else "angular (rows 3-5, rad/rad)"
        _fail(
            f"jacobian disagrees with finite differences of tool_pose by {error.max():.2e} at row {row}, "
            f"joint {col} ({kind}): analytic {jac[row, col]:.5f}, numeric {numeric[row, col]:.5f}"
        )


async def check_small_motion(driver: Driver, amplitude: float = 0.1, tick: float = TICK) -> None:
    """A small joint command moves the arm toward it, no faster than the velocity limits."""
    arm = driver.arm
    limits = arm.kinematics.limits
    start = arm.joint_state()
    target = _wrist_target(arm.kinematics, start.positions, amplitude)
    initial_error = float(np.max(np.abs(target - start.positions)))
    previous = start
    fastest = np.zeros(arm.kinematics.dof)
    for _ in range(round(1.5 / tick)):
        arm.command_joints(target)
        await driver.clock.advance(tick)
        state = arm.joint_state()
        if state.stamp > previous.stamp:
            speed = np.abs(state.positions - previous.positions) / (state.stamp - previous.stamp)
            fastest = np.maximum(fastest, speed)
        previous = state
    final_error = float(np.max(np.abs(target - previous.positions)))
    if final_error > 0.2 * initial_error:
        _fail(
            f"after 1.5 s the arm is still {final_error:.4f} rad from a target {initial_error:.4f} rad away "
            f"(start {start.positions}, target {target}, now {previous.positions})"
        )
    too_fast = fastest > limits.max_velocity * _VELOCITY_SLACK
    if np.any(too_fast):
        j = int(np.argmax(too_fast))
        _fail(
            f"joint {j} moved at {fastest[j]:.3f} rad/s, above its limit {limits.max_velocity[j]:.3f} rad/s"
        )
    # Go back where we started, so the checks leave the arm as they found it.
    for _ in range(round(1.5 / tick)):
        arm.command_joints(start.positions)
        await driver.clock.advance(tick)


async def check_halt(driver: Driver, amplitude: float = 0.4, tick: float = TICK) -> None:
    """halt() stops the arm within one tick and holds it; commands raise DriverHalted until enable()."""
    arm = driver.arm
    start = arm.joint_state().positions.copy()
    target = _wrist_target(arm.kinematics, start, amplitude)
    for _ in range(round(0.1 / tick)):  # get it moving
        arm.command_joints(target)
        await driver.clock.advance(tick)
    moving = arm.joint_state()
    if np.max(np.abs(moving.velocities)) < 1e-3:
        _fail("the arm is not moving 0.1 s after a command 0.4 rad away; cannot check halt")
    arm.halt()
    if not arm.halted:
        _fail("arm.halted is False right after halt()")
    await driver.clock.advance(tick)
    stopped = arm.joint_state().positions.copy()
    await _advance(driver, 0.5, tick)
    held = arm.joint_state()
    drift = float(np.max(np.abs(held.positions - stopped)))
    if drift > 2e-3:
        _fail(f"after halt() and one tick the arm kept moving: {drift:.4f} rad over the next 0.5 s")
    if np.max(np.abs(held.velocities)) > 1e-2:
        _fail(f"the halted arm still has joint velocities {held.velocities}")
    try:
        arm.command_joints(target)
    except DriverHalted:
        pass
    else:
        _fail("command_joints() while halted did not raise DriverHalted")
    await arm.enable()
    if arm.halted:
        _fail("arm.halted is still True after enable() following a halt")
    for _ in range(round(1.5 / tick)):
        arm.command_joints(start)
        await driver.clock.advance(tick)


async def check_watchdog(driver: Driver, limit_s: float = 0.1, tick: float = TICK) -> None:
    """set_watchdog(t): commands or heartbeats every tick keep the arm enabled; a silence longer than t
    of wall time (the caller blocked, as a frozen daemon would) halts it, and the next command raises
    DriverHalted until enable(); set_watchdog(None) disarms it."""
    arm = driver.arm
    hold = arm.joint_state().positions.copy()
    arm.set_watchdog(limit_s)
    try:
        for i in range(round(0.3 / tick)):
            if i % 2:
                arm.heartbeat()
            else:
                arm.command_joints(hold)
            await driver.clock.advance(tick)
        if arm.halted:
            _fail(f"the watchdog halted an arm that got a command or heartbeat every {tick} s")
        time.sleep(3 * limit_s)  # noqa: ASYNC251 - block the caller's thread: no command can come
        try:
            arm.command_joints(hold)
        except DriverHalted:
            pass
        else:
            _fail(f"command_joints() after {3 * limit_s:.2f} s of silence did not raise DriverHalted")
        if not arm.halted:
            _fail(f"the arm is not halted after {3 * limit_s:.2f} s without a command (watchdog {limit_s} s)")
        arm.heartbeat()  # must not raise while halted
        await driver.clock.advance(tick)
        if not arm.halted:
            _fail("the watchdog's halt did not latch (the arm is enabled again without enable())")
    finally:
        arm.set_watchdog(None)
    await arm.enable()
    time.sleep(3 * limit_s)  # noqa: ASYNC251 - a silence again, now disarmed
    arm.command_joints(hold)  # disarmed: a long silence is no longer a fault
    if arm.halted:
        _fail("set_watchdog(None) did not disarm the watchdog")
    await driver.clock.advance(tick)


def _check_frame(name: str, frame: Frame, driver: Driver) -> None:
    intrinsics = frame.intrinsics
    shape = (intrinsics.height, intrinsics.width, 3)
    if frame.rgb.shape != shape or frame.rgb.dtype != np.uint8:
        _fail(f"camera {name!r}: rgb is {frame.rgb.dtype} {frame.rgb.shape}, expected uint8 {shape}")
    if frame.depth is not None:
        if frame.depth.shape != shape[:2] or frame.depth.dtype != np.float32:
            _fail(
                f"camera {name!r}: depth is {frame.depth.dtype} {frame.depth.shape}, "
                f"expected float32 {shape[:2]}"
            )
        if not np.all(np.isfinite(frame.depth)) or np.any(frame.depth < 0):
            _fail(f"camera {name!r}: depth must be finite metres >= 0 (0 = no return)")
    _assert_rigid(frame.camera_pose, f"camera {name!r} camera_pose")
    if intrinsics.fx <= 0 or intrinsics.fy <= 0:
        _fail(f"camera {name!r}: focal lengths must be positive, got {intrinsics}")
    if frame.stamp > driver.clock.now() + 1e-9:
        _fail(f"camera {name!r}: frame stamped {frame.stamp}, in the future of now() = {driver.clock.now()}")


async def check_cameras(driver: Driver, rate_hz: float = 10.0, tick: float = TICK) -> None:
    """After set_rate every camera delivers frames of its intrinsics' shape with advancing stamps;
    set_rate(0) stops it."""
    if not driver.cameras:
        return
    for name, camera in driver.cameras.items():
        if camera.name != name:
            _fail(f"camera registered as {name!r} calls itself {camera.name!r}")
        camera.set_rate(rate_hz)
    stamps: dict[str, list[float]] = {name: [] for name in driver.cameras}
    for _ in range(round(0.6 / tick)):
        await driver.clock.advance(tick)
        for name, camera in driver.cameras.items():
            frame = camera.latest()
            if frame is not None and (not stamps[name] or frame.stamp != stamps[name][-1]):
                _check_frame(name, frame, driver)
                if stamps[name] and frame.stamp < stamps[name][-1]:
                    _fail(
                        f"camera {name!r}: frame stamps went backwards "
                        f"({stamps[name][-1]} then {frame.stamp})"
                    )
                stamps[name].append(frame.stamp)
    for name, seen in stamps.items():
        if len(seen) < 2:
            _fail(
                f"camera {name!r} delivered {len(seen)} distinct frames in 0.6 s at {rate_hz} Hz, "
                "expected >= 2"
            )
    for camera in driver.cameras.values():
        camera.set_rate(0.0)
    await _advance(driver, 0.1, tick)  # a frame already being made may still land
    last = {name: camera.latest() for name, camera in driver.cameras.items()}
    await _advance(driver, 0.5, tick)
    for name, camera in driver.cameras.items():
        before, after = last[name], camera.latest()
        if before is not None and after is not None and after.stamp != before.stamp:
            _fail(f"camera {name!r} still delivers frames after set_rate(0)")


async def check_clock(driver: Driver) -> None:
    """advance(dt) moves now() forward by dt (a sim exactly; a wall clock may land up to 50 ms late)."""
    clock = driver.clock
    for dt in (0.02, 0.05, 0.013):
        before = clock.now()
        await clock.advance(dt)
        moved = clock.now() - before
        if not math.isclose(moved, dt, rel_tol=1e-6, abs_tol=1e-9) and not _paced_wall_clock(moved, dt):
            _fail(f"advance({dt}) moved now() by {moved}")


def _paced_wall_clock(moved: float, dt: float) -> bool:
    # A hardware clock sleeps until the next tick deadline: it may land a little late, never early.
    return dt - 1e-6 <= moved <= dt + 0.05


async def _while_ticking(driver: Driver, call: Awaitable[GripperState], seconds: float = 5.0) -> GripperState:
    """Await a gripper call while the clock advances (the fingers move in clock time)."""
    task = asyncio.ensure_future(call)
    for _ in range(round(seconds / TICK)):
        if task.done():
            break
        await driver.clock.advance(TICK)
    if not task.done():
        task.cancel()
        _fail(f"the gripper call did not finish within {seconds} s of clock time")
    return task.result()


def _check_gripper_state(state: object, what: str) -> GripperState:
    if not isinstance(state, GripperState):
        _fail(f"{what} must return a GripperState, got {state!r}")
    assert isinstance(state, GripperState)
    if not isinstance(state.result, GripResult):
        _fail(f"{what}: result must be a GripResult, got {state.result!r}")
    if not math.isfinite(state.width) or state.width < 0:
        _fail(f"{what}: width must be a finite opening >= 0 m, got {state.width!r}")
    return state


async def check_gripper(driver: Driver) -> None:
    """gripper() reports a GripperState. Holding a tool (a spoon in its grasp), grasp() again keeps it
    (HOLDING, width > 0) and nothing is let go; with empty fingers, grasp() closes on nothing (EMPTY,
    width near 0) and release() opens them (EMPTY, width near the request). While halted, a gripper
    call reports FAILED and changes nothing."""
    arm = driver.arm
    before = _check_gripper_state(arm.gripper(), "gripper()")
    if before.result is GripResult.HOLDING:
        again = _check_gripper_state(await _while_ticking(driver, arm.grasp()), "grasp() while holding")
        if again.result is not GripResult.HOLDING or again.width <= 0:
            _fail(f"grasp() while holding {before.holding} reported {again.result} width {again.width:.4f}")
    else:
        opened = _check_gripper_state(await _while_ticking(driver, arm.release(0.06)), "release(0.06)")
        if opened.result is not GripResult.EMPTY or abs(opened.width - 0.06) > 0.005:
            _fail(f"release(0.06) reported {opened.result} at width {opened.width:.4f} m")
        closed = _check_gripper_state(await _while_ticking(driver, arm.grasp()), "grasp() on nothing")
        if closed.result is not GripResult.EMPTY or closed.width > 0.005:
            _fail(
                f"grasp() on nothing reported {closed.result} at width {closed.width:.4f} m, expected EMPTY"
            )
    arm.halt()
    try:
        refused = _check_gripper_state(await _while_ticking(driver, arm.release()), "release() while halted")
        if refused.result is not GripResult.FAILED:
            _fail(f"release() while halted reported {refused.result}, expected FAILED")
        if arm.gripper().holding != before.holding:
            _fail("release() while halted let go of what the gripper held")
    finally:
        await arm.enable()


CHECKS: tuple[Check, ...] = (
    check_clock,
    check_connect_enable,
    check_joint_state,
    check_kinematics,
    check_jacobian,
    check_small_motion,
    check_halt,
    check_watchdog,
    check_gripper,
    check_cameras,
)


async def run_conformance(driver: Driver, checks: tuple[Check, ...] = CHECKS) -> list[str]:
    """Run ``checks`` in order (the first failure raises); returns the names of those that passed."""
    passed = []
    for check in checks:
        await check(driver)
        passed.append(check.__name__)
    return passed
