"""The control thread's safety logic, stepped by hand over a scripted robot link (no franky)."""

from __future__ import annotations

import numpy as np
import pytest
from feedd.drivers.protocol import DriverError, DriverHalted, Health, JointLimits

from feedd_franka.arm import ControlThread, FrankaArm, SafetyLimits
from feedd_franka.kinematics import PandaKinematics
from feedd_franka.settings import parse_settings

SETTINGS = parse_settings({"host": "127.0.0.1"})
START = np.array([0.0, 0.0, 0.0, -1.57, 0.0, 1.57, 0.785])


class ScriptedRobot:
    """A robot link whose joints follow the commanded velocity exactly; errors are set by the test."""

    def __init__(self, period: float) -> None:
        self.q = START.copy()
        self.dq = np.zeros(7)
        self.period = period
        self.error: str | None = None
        self.commands: list[tuple[str, np.ndarray]] = []
        self.recoveries = 0

    def stream_velocity(self, velocity: np.ndarray) -> None:
        self.commands.append(("stream", velocity.copy()))
        self.dq = velocity.copy()
        self.q = self.q + velocity * self.period

    def stop(self) -> None:
        self.commands.append(("stop", np.zeros(7)))
        self.dq = np.zeros(7)

    def hold(self, velocity: np.ndarray) -> None:
        self.commands.append(("hold", velocity.copy()))

    def read(self) -> tuple[np.ndarray, np.ndarray]:
        return self.q.copy(), self.dq.copy()

    def errors(self) -> str | None:
        return self.error

    def recover(self) -> bool:
        self.recoveries += 1
        self.error = None
        return True


def _arm(wall: list[float]) -> tuple[FrankaArm, ControlThread, ScriptedRobot]:
    limits = SafetyLimits(SETTINGS.lower(), SETTINGS.upper(), np.array(SETTINGS.max_joint_velocity))
    robot = ScriptedRobot(0.01)
    control = ControlThread(robot, limits, 100.0, clock=lambda: wall[0], wall=lambda: wall[0])
    model = PandaKinematics(
        SETTINGS.spoon_mount.matrix(), JointLimits(limits.lower, limits.upper, limits.max_velocity)
    )
    arm = FrankaArm(control, model, None, lambda: wall[0], 0.05, 20.0)
    arm.set_recovery(robot.recover)
    return arm, control, robot


async def test_the_stream_never_exceeds_the_velocity_limit() -> None:
    wall = [0.0]
    arm, control, robot = _arm(wall)
    await arm.enable()
    target = START.copy()
    target[0] += 1.0  # far: a planner bug; the plugin still moves at most its limit
    arm.command_joints(target)
    for _ in range(50):
        control.step()
    speeds = np.array([np.abs(v) for kind, v in robot.commands if kind == "stream"])
    assert speeds.max() <= SETTINGS.max_joint_velocity[0] + 1e-12


async def test_a_reflex_halts_with_a_fault_and_only_enable_recovers() -> None:
    wall = [0.0]
    arm, control, robot = _arm(wall)
    await arm.enable()
    robot.error = (
        "ControlException: libfranka: Move command aborted: motion aborted by reflex! [cartesian_reflex]"
    )
    control.step()
    report = arm.health()
    assert arm.halted and report.status is Health.FAULT and "cartesian_reflex" in report.detail
    assert robot.commands[-1][0] == "stop" and robot.recoveries == 0
    with pytest.raises(DriverHalted, match="reset"):
        arm.command_joints(START)
    await arm.enable()  # the daemon's reset
    assert robot.recoveries == 1 and not arm.halted and arm.health().status is Health.OK


async def test_the_watchdog_trips_in_the_driver_thread_on_wall_time() -> None:
    wall = [0.0]
    arm, control, _ = _arm(wall)
    await arm.enable()
    arm.set_watchdog(0.1)
    arm.command_joints(START)
    wall[0] = 0.05
    control.step()
    assert not arm.halted
    wall[0] = 0.2  # silence
    control.step()
    assert arm.halted and arm.health().detail.startswith("watchdog:")
    arm.heartbeat()  # never raises while halted


async def test_a_target_outside_the_box_changes_nothing() -> None:
    wall = [0.0]
    arm, control, _ = _arm(wall)
    await arm.enable()
    target = START.copy()
    target[5] = 3.9
    with pytest.raises(DriverError, match=r"joint 6 target 3\.9000 rad is outside"):
        arm.command_joints(target)
    assert np.array_equal(control.target, START)


async def test_measured_overspeed_is_a_fault() -> None:
    wall = [0.0]
    arm, control, robot = _arm(wall)
    await arm.enable()
    robot.dq = np.array([0.0, 0.0, 2.0, 0.0, 0.0, 0.0, 0.0])  # something else moves the arm
    control.step()
    assert arm.halted and "overspeed: joint 3" in arm.health().detail
