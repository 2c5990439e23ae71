"""The Franka driver factory, registered as ``feedd.drivers: franka = feedd_franka.driver:create_driver``.

``create_driver`` validates the settings, connects to the robot (and its hand) through franky and
checks it before anything can move: a robot that cannot be reached, or stands outside the plugin's
joint box, is a DriverError that says what to fix, and no driver is returned. A robot in a reflex
starts halted with Health.FAULT naming its errors; the daemon's reset (``enable``) recovers it.
"""

from __future__ import annotations

import asyncio
import gc
import math
import threading
import time
from collections.abc import Callable
from typing import Any, TypeVar

import numpy as np
from feedd.drivers.protocol import (
    Driver,
    DriverError,
    DriverInfo,
    DriverOptions,
    JointLimits,
    ToolFrame,
    ToolName,
)

from feedd_franka.arm import ControlThread, FrankaArm, FrankyGripper, FrankyRobot, SafetyLimits
from feedd_franka.kinematics import PandaKinematics
from feedd_franka.settings import FrankaSettings, parse_settings

DRIVER_NAME = "franka"
_T = TypeVar("_T")


class WallClock:
    """Monotonic wall time since the driver started; ``advance`` sleeps to the next tick deadline."""

    def __init__(self) -> None:
        self._start = time.monotonic()

    def now(self) -> float:
        return time.monotonic() - self._start

    async def advance(self, dt: float) -> None:
        if not math.isfinite(dt) or dt < 0:
            raise DriverError(f"advance needs a finite dt >= 0 s, got {dt!r}")
        # The tick's time starts when it is asked for: a late tick is never made up by a short one.
        deadline = self.now() + dt
        await asyncio.sleep(dt)
        left = deadline - self.now()
        if left > 0:  # asyncio may wake up to its clock's resolution early; a tick is never short
            await asyncio.sleep(left)


def tool_frames(settings: FrankaSettings) -> dict[ToolName, ToolFrame]:
    to_spoon = np.linalg.inv(settings.spoon_mount.matrix())
    return {
        ToolName.SPOON: ToolFrame(ToolName.SPOON, np.eye(4)),
        ToolName.GRASP: ToolFrame(ToolName.GRASP, to_spoon @ settings.grasp_point.matrix()),
    }


def _connect(settings: FrankaSettings) -> tuple[Any, Any | None]:
    import franky

    robot = franky.Robot(settings.host, realtime_config=franky.RealtimeConfig.Ignore)
    gripper = franky.Gripper(settings.host) if settings.gripper else None
    return robot, gripper


async def _in_daemon_thread(call: Callable[[FrankaSettings], _T], settings: FrankaSettings) -> _T:
    """Run a blocking connect in a daemon thread: libfranka's connect can wait forever on a robot that
    accepts the TCP connection but never answers (one already serving a client); asyncio.to_thread's
    worker would then block the interpreter's exit too."""
    loop = asyncio.get_running_loop()
    future: asyncio.Future[_T] = loop.create_future()

    def settle(result: _T | None, error: BaseException | None) -> None:
        if future.done():  # the caller gave up (timeout); the late result is dropped
            return
        if error is not None:
            future.set_exception(error)
        else:
            future.set_result(result)  # type: ignore[arg-type]

    def run() -> None:
        try:
            result = call(settings)
        except BaseException as error:  # handed to the awaiting coroutine
            loop.call_soon_threadsafe(settle, None, error)
        else:
            loop.call_soon_threadsafe(settle, result, None)

    threading.Thread(target=run, name="feedd-franka-connect", daemon=True).start()
    return await future


def check_start_position(q: np.ndarray, settings: FrankaSettings) -> None:
    """Refuse to start an arm that stands outside the box: the first command would be a jump to it."""
    lower, upper = settings.lower(), settings.upper()
    for j in range(len(q)):
        if not lower[j] <= q[j] <= upper[j]:
            raise DriverError(
                f"the robot's joint {j + 1} is at {q[j]:.4f} rad, outside the box "
                f"[{lower[j]:.4f}, {upper[j]:.4f}] (driver.settings.joint_lower/joint_upper): move the arm "
                "into the box by hand (guiding mode, Desk) or widen the box, then start again"
            )


async def create_driver(options: DriverOptions) -> Driver:
    settings = parse_settings(options.settings)
    try:
        robot, hand = await asyncio.wait_for(
            _in_daemon_thread(_connect, settings), settings.connect_timeout_s
        )
    except TimeoutError:
        raise DriverError(
            f"the robot at driver.settings.host = {settings.host!r} did not answer in "
            f"{settings.connect_timeout_s} s: check the cable, the address, and that FCI is activated in Desk"
        ) from None
    except Exception as err:  # franky's NetworkException, IncompatibleVersionException, ...
        raise DriverError(
            f"cannot connect to the robot at driver.settings.host = {settings.host!r}: "
            f"{type(err).__name__}: {err}. Check the address, that the brakes are open and FCI is "
            "activated in Desk, and that no other program controls the robot"
        ) from None
    link = FrankyRobot(robot, settings.acceleration_factor)
    q, _ = link.read()
    check_start_position(q, settings)
    clock = WallClock()
    limits = JointLimits(settings.lower(), settings.upper(), np.array(settings.max_joint_velocity))
    control = ControlThread(
        link,
        SafetyLimits(limits.lower, limits.upper, limits.max_velocity),
        settings.control_rate_hz,
        clock.now,
    )
    start_error = link.errors()
    if start_error is not None:
        control.fault = (
            f"robot fault at start: {start_error}; release the robot (clear the collision or the limit), "
            "then reset to recover"
        )
    control.start()
    kinematics = PandaKinematics(settings.spoon_mount.matrix(), limits)
    arm = FrankaArm(
        control,
        kinematics,
        FrankyGripper(hand) if hand is not None else None,
        clock.now,
        settings.gripper_speed,
        settings.grasp_force,
    )
    arm.set_recovery(link.recover)

    async def close() -> None:
        await asyncio.to_thread(control.close)
        gripper = arm.detach_gripper()
        if isinstance(gripper, FrankyGripper):
            gripper.release()
        link.release()
        gc.collect()  # the franky objects go now, and with them the connections

    return Driver(
        name=DRIVER_NAME,
        arm=arm,
        cameras={},
        clock=clock,
        info=DriverInfo(tools=tool_frames(settings)),
        closer=close,
    )
