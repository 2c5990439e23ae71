"""Calibration on a connected robot: the arm is moved through taught joint poses and a camera's frames
are taken at each, through the driver protocol alone (so it runs on a composite of a Franka and
RealSense cameras as it does on any driver).

Moves are straight lines in joint space at a fraction of the joint velocity limits, streamed one
position target per clock tick, as the daemon's motion runner streams them; the poses are taught by a
person for this setup (no obstacle is checked between them: clear the table and keep the person away).
After each move the arm must stand still before a frame newer than its stop is taken. Any failure
halts the arm. The fits are the pure functions of feedd.vision.calibration.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from feedd.drivers.protocol import Camera, Driver, FloatArray, Frame
from feedd.vision.calibration import (
    CalibrationError,
    CalibrationRun,
    CameraExtrinsics,
    Mount,
    TargetBoard,
    ball_calibration,
    ball_in_base,
    ball_points,
    board_pose_in_camera,
    fit_sphere_ransac,
    hand_eye_calibration,
    three_point_calibration,
)

TICK_S = 0.02
SPEED_SHARE = 0.3  # of each joint's velocity limit: calibration is not in a hurry
STILL_RAD = 0.002  # the arm stands when no joint moved more than this over STILL_FOR_S
STILL_FOR_S = 0.3
AT_POSE_RAD = 0.01  # of each joint: the pose is reached
STALLED_S = 3.0  # standing this long short of the pose is a stall
MOVE_TIMEOUT_S = 30.0
FRAME_TIMEOUT_S = 3.0


async def move_to(driver: Driver, target: FloatArray) -> FloatArray:
    """Stream a straight joint-space line to ``target`` and wait until the arm stands; its joint
    angles when it does. CalibrationError when the target is outside the limits or is not reached."""
    arm = driver.arm
    limits = arm.kinematics.limits
    goal = np.asarray(target, dtype=np.float64)
    if goal.shape != (arm.kinematics.dof,) or not np.all(np.isfinite(goal)):
        raise CalibrationError(f"a pose needs {arm.kinematics.dof} finite joint angles, got {goal.tolist()}")
    outside = (goal < limits.lower) | (goal > limits.upper)
    if np.any(outside):
        j = int(np.argmax(outside))
        raise CalibrationError(
            f"joint {j + 1} of the pose is at {goal[j]:.3f} rad, outside [{limits.lower[j]:.3f}, "
            f"{limits.upper[j]:.3f}]"
        )
    start = arm.joint_state().positions.copy()
    speeds = SPEED_SHARE * limits.max_velocity
    duration = max(float(np.max(np.abs(goal - start) / speeds)), TICK_S)
    steps = math.ceil(duration / TICK_S)
    for k in range(1, steps + 1):
        arm.command_joints(start + (goal - start) * (k / steps))
        await driver.clock.advance(TICK_S)
    # Standing is what counts, not being exactly at the goal: the fit uses the angles the arm reports.
    # Judged by the positions over a window, not the velocity reading, which a robot's joint
    # controller makes jitter at a standstill (franky-sim: +-0.08 rad/s at the wrist).
    window: list[tuple[float, FloatArray]] = []
    stalled_since: float | None = None
    deadline = driver.clock.now() + MOVE_TIMEOUT_S
    while driver.clock.now() < deadline:
        arm.command_joints(goal)
        await driver.clock.advance(TICK_S)
        state = arm.joint_state()
        window.append((state.stamp, state.positions.copy()))
        while window and state.stamp - window[0][0] > STILL_FOR_S:
            window.pop(0)
        recent = np.array([q for _, q in window])
        spread = float(np.max(recent.max(axis=0) - recent.min(axis=0)))
        if state.stamp - window[0][0] < 0.9 * STILL_FOR_S or spread > STILL_RAD:
            stalled_since = None
            continue
        off = float(np.max(np.abs(state.positions - goal)))
        if off <= AT_POSE_RAD:
            return state.positions.copy()
        # Still but short of the pose: a joint controller creeping the last centimetres in, or blocked.
        stalled_since = state.stamp if stalled_since is None else stalled_since
        if state.stamp - stalled_since > STALLED_S:
            raise CalibrationError(
                f"the arm stopped {off:.3f} rad from the pose {goal.round(3).tolist()}: "
                "is something in the way?"
            )
    raise CalibrationError(f"the arm did not settle at {goal.round(3).tolist()} within {MOVE_TIMEOUT_S} s")


async def frame_after(driver: Driver, camera: Camera, stamp: float) -> Frame:
    """The first frame of ``camera`` taken after ``stamp`` (clock time); the arm is held meanwhile."""
    deadline = driver.clock.now() + FRAME_TIMEOUT_S
    hold = driver.arm.joint_state().positions.copy()
    while driver.clock.now() < deadline:
        frame = camera.latest()
        if frame is not None and frame.stamp > stamp:
            return frame
        driver.arm.command_joints(hold)
        await driver.clock.advance(TICK_S)
    raise CalibrationError(f"camera {camera.name!r} gave no frame in {FRAME_TIMEOUT_S} s: is it streaming?")


def _camera(driver: Driver, name: str) -> Camera:
    if name not in driver.cameras:
        have = ", ".join(sorted(driver.cameras)) or "none"
        raise CalibrationError(f"the driver has no camera {name!r} (it has: {have})")
    return driver.cameras[name]


async def _ball_centres(
    driver: Driver, camera: Camera, poses: Sequence[FloatArray], ball_in_tool: FloatArray, radius: float
) -> tuple[list[FloatArray], list[FloatArray]]:
    rng = np.random.default_rng(0)
    seen, known = [], []
    for q in poses:
        reached = await move_to(driver, q)
        frame = await frame_after(driver, camera, driver.clock.now())
        try:
            fit = fit_sphere_ransac(ball_points(frame), radius, rng)
        except CalibrationError:
            continue  # the ball hidden in this pose: the others may do
        seen.append(fit.centre)
        known.append(ball_in_base(driver.arm.kinematics.tool_pose(reached), ball_in_tool))
    return seen, known


async def calibrate(
    driver: Driver,
    method: str,
    camera_name: str,
    poses: Sequence[FloatArray],
    ball_in_tool: FloatArray | None = None,
    ball_radius: float = 0.025,
    board: TargetBoard | None = None,
) -> CalibrationRun:
    """Run ``method`` (ball, three-point, hand-eye) over the taught ``poses``; the arm is halted after,
    whatever happens."""
    camera = _camera(driver, camera_name)
    if method == "three-point" and len(poses) != 3:
        raise CalibrationError(f"the three-point calibration takes three poses, got {len(poses)}")
    if len(poses) < 3:
        raise CalibrationError(f"{method} needs at least three poses, got {len(poses)}")
    arm = driver.arm
    camera.set_rate(10.0)
    await arm.enable()
    try:
        if method in ("ball", "three-point"):
            offset = np.zeros(3) if ball_in_tool is None else np.asarray(ball_in_tool, dtype=np.float64)
            seen, known = await _ball_centres(driver, camera, poses, offset, ball_radius)
            if len(seen) < 3:
                raise CalibrationError(f"the ball was found in {len(seen)} of {len(poses)} poses; need three")
            fit = (
                three_point_calibration(seen, known)
                if method == "three-point"
                else ball_calibration(seen, known)
            )
            extrinsics = CameraExtrinsics(Mount.TABLE, fit.base_from_camera, method, fit.rms, len(seen))
            summary = f"{len(seen)} of {len(poses)} poses saw the ball"
        elif method == "hand-eye":
            target = board or TargetBoard()
            tools, targets = [], []
            for q in poses:
                reached = await move_to(driver, q)
                frame = await frame_after(driver, camera, driver.clock.now())
                try:
                    targets.append(board_pose_in_camera(frame.rgb, frame.intrinsics, target))
                except CalibrationError:
                    continue
                tools.append(arm.kinematics.tool_pose(reached))
            hand_eye = hand_eye_calibration(tools, targets)
            extrinsics = CameraExtrinsics(
                Mount.WRIST, hand_eye.tool_from_camera, method, hand_eye.rms, len(tools)
            )
            summary = f"{len(tools)} of {len(poses)} poses saw the board"
        else:
            raise CalibrationError(f"no calibration called {method!r} (ball, hand-eye, three-point)")
    finally:
        arm.halt()
        camera.set_rate(0.0)
    return CalibrationRun(camera_name, extrinsics, None, summary)
