"""The Franka arm: a driver thread that owns the robot, and the Arm the controller sees.

``ControlThread`` is the only thread that talks to the robot through franky. At ``control_rate_hz``
it reads the joint state, checks the robot's errors and the command watchdog, and streams a joint
*velocity* toward the controller's latest position target: a setpoint that moves toward the target
no faster than the plugin's velocity limits, plus a pull toward it, clipped to those limits (feedd
limits the motion too; this is the second fence). Each velocity waypoint holds for only
``_HOLD_MS`` (200 ms): if this thread stalls longer, libfranka ends the motion and the robot stops.

``halt`` writes a flag and sets an event: the thread wakes at once and sends a stop motion, so the
arm stops within one control tick from any thread, and nothing but ``enable`` clears it. A reflex
or error of the robot (a collision, a limit) halts too and shows as Health.FAULT with the robot's
own error names; ``enable`` (the daemon's reset) is the one place that runs franky's automatic
error recovery.
"""

from __future__ import annotations

import asyncio
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any, Protocol

import numpy as np
from feedd.drivers.protocol import (
    DriverError,
    DriverHalted,
    FloatArray,
    GripperState,
    GripResult,
    Health,
    HealthReport,
    JointState,
    KinematicModel,
)

# A velocity waypoint's life: if this thread stalls longer, libfranka ends the motion and the robot stops.
# Not shorter: on franky-sim a motion that ends lets the arm spring back to its last *position*
# command (stale in velocity mode), and a loaded 2-core machine stalled Python threads 150 ms.
_HOLD_MS = 200
_VELOCITY_WINDOW_S = 0.02  # s: the vibration's 2.5e-5 rad then reads as at most 2.5e-3 rad/s
_STOPPED_SPEED = 0.02  # rad/s: below this a braking arm counts as stopped (the reading jitters 0.01)
_MAX_BRAKE_S = 0.06  # then hold: a zero-velocity command alone let the arm creep
# franky-sim's velocity servo leaves a steady creep of about 0.01 rad/s on the wrist (a pure velocity
# loop needs a velocity error to push back); 30/s cancels it within 0.3 mrad of the rest position.
_HOLD_GAIN = 30.0  # 1/s
# A target later than this after the previous one starts a new stream (its step is taken in one cycle).
_MAX_COMMAND_GAP_S = 0.1
_TRACKING_GAIN = 8.0  # 1/s: the pull of the velocity command toward the setpoint
_OVERSPEED = 1.5  # a measured joint speed above this x the limit: something else moves the arm
_BOX_SLACK = 0.02  # rad: measured beyond the box by more than this while enabled is a fault
_GRIP_TOLERANCE = 0.005  # m: fingers within this of the requested width arrived there


class RobotLink(Protocol):
    """What the control thread uses of ``franky.Robot`` (a protocol so its logic is testable)."""

    def stream_velocity(self, velocity: FloatArray) -> None: ...
    def stop(self) -> None: ...
    def hold(self, velocity: FloatArray) -> None: ...
    def read(self) -> tuple[FloatArray, FloatArray]: ...
    def errors(self) -> str | None: ...
    def recover(self) -> bool: ...


class FrankyRobot:
    """RobotLink over a connected ``franky.Robot`` (imported lazily: tests of logic need no franky)."""

    def __init__(self, robot: Any, acceleration_factor: float) -> None:
        import franky

        self._franky = franky
        self._robot = robot
        # Velocity targets are already clipped to the plugin's limits; the streaming motions' factor
        # bounds acceleration and jerk between them. Per motion, not the robot's global factor: that
        # one multiplies every motion's, and scaled the brake down with the stream (a 0.4 rad/s wrist
        # then took 40 mrad to stop).
        robot.relative_dynamics_factor = 1.0
        self._stream_dynamics = franky.RelativeDynamicsFactor(1.0, acceleration_factor, acceleration_factor)
        self._hold = franky.Duration(_HOLD_MS)
        self._last: tuple[float, FloatArray] | None = None
        self._velocity = np.zeros(7)

    def stream_velocity(self, velocity: FloatArray) -> None:
        self._move(velocity, self._stream_dynamics)

    def stop(self) -> None:
        # Zero velocity at the robot's full acceleration and jerk limits: the fastest stop that stays
        # a planned motion (no reflex), and no pull back to an older position. libfranka's stop()
        # was worse on franky-sim: it holds the last *position* command (stale in velocity mode) and
        # pulled the arm back toward it.
        self._move(np.zeros(7), self._franky.RelativeDynamicsFactor.MAX_DYNAMICS)

    def hold(self, velocity: FloatArray) -> None:
        self._move(velocity, self._franky.RelativeDynamicsFactor(1.0))

    def _move(self, velocity: FloatArray, dynamics: Any) -> None:
        franky = self._franky
        # The factor on the motion only: franky multiplies the robot's, the motion's and the waypoint's.
        waypoint = franky.JointVelocityWaypoint(velocity.tolist(), hold_target_duration=self._hold)
        motion = franky.JointVelocityWaypointMotion([waypoint], relative_dynamics_factor=dynamics)
        try:
            self._robot.move(motion, asynchronous=True)
        except franky.ControlException as err:
            # A preempted motion reports its preemption to the next move; that is no fault.
            if "preempted" not in str(err):
                raise
            self._robot.move(motion, asynchronous=True)

    def read(self) -> tuple[FloatArray, FloatArray]:
        """Joint positions and their mean velocity over the last ``_VELOCITY_WINDOW_S`` of robot time.

        The velocity is the positions' mean over the control period, not the robot's dq: on franky-sim
        the wrist joint vibrates at the 1 kHz step (dq swings +-0.08 rad/s at a standstill, with the
        position steady to 2.5e-5 rad); a controller at 50 Hz can act only on the mean anyway.
        """
        state = self._robot.state
        q = np.array(state.q, dtype=float)
        stamp = float(state.time.to_sec())
        if self._last is None:
            self._last = (stamp, q)
        elif stamp - self._last[0] >= _VELOCITY_WINDOW_S:
            self._velocity = (q - self._last[1]) / (stamp - self._last[0])
            self._last = (stamp, q)
        return q, self._velocity.copy()

    def errors(self) -> str | None:
        try:
            self._robot.poll_motion()  # raises what ended the last motion (a reflex, a limit)
        except Exception as err:
            if "preempted" not in str(err):
                return f"{type(err).__name__}: {err}"
        if self._robot.has_errors:
            return f"robot errors: {self._robot.current_errors}"
        return None

    def recover(self) -> bool:
        return bool(self._robot.recover_from_errors())

    def release(self) -> None:
        """Drop the connection: libfranka disconnects when its Robot is destroyed (franky has no
        close). A robot serves one client; one left connected made the next connect wait forever."""
        self._robot = None


@dataclass(frozen=True)
class SafetyLimits:
    lower: FloatArray
    upper: FloatArray
    max_velocity: FloatArray


class ControlThread:
    """The driver thread: owns the RobotLink; every other thread only writes the slots under the lock."""

    def __init__(
        self,
        link: RobotLink,
        limits: SafetyLimits,
        rate_hz: float,
        clock: Callable[[], float],
        wall: Callable[[], float] = time.monotonic,
    ) -> None:
        self._link = link
        self._limits = limits
        self._period = 1.0 / rate_hz
        self._clock = clock
        self._wall = wall
        self.lock = threading.Lock()
        self.wake = threading.Event()
        q, dq = link.read()
        self.state = JointState(q, dq, clock())
        self._setpoint = q.copy()
        self._brake_cycles = 0
        self.target = q.copy()
        # The setpoint walks to each new target at the speed that spreads the step over the time until
        # the next one (the controller's command period), not in one cycle: a one-cycle velocity spike
        # was smoothed away by the robot's acceleration limits and the arm followed at 10-17 % of the
        # planned speed (feedd commands a 60 Hz target one tick ahead; this thread runs at 100 Hz).
        self._walk_speed = np.full(len(q), np.inf)
        self._last_target_wall: float | None = None
        self.halted = True  # never enabled yet: refuse commands like a halted arm
        self.fault: str | None = None
        self.disconnected: str | None = None
        self.watchdog_timeout: float | None = None
        self.watchdog_tripped: str | None = None
        self.last_feed = wall()
        self._running = True
        self._thread = threading.Thread(target=self._run, name="feedd-franka-control", daemon=True)

    def start(self) -> None:
        self._thread.start()

    # --- any thread ----------------------------------------------------------------------------
    def halt(self) -> None:
        self.halted = True
        self.wake.set()

    def feed(self) -> bool:
        """A command or heartbeat; False when it came after a silence longer than the watchdog's."""
        with self.lock:
            late = self._watchdog_locked(self._wall())
            self.last_feed = self._wall()
            return not late

    def _watchdog_locked(self, now: float) -> bool:
        timeout = self.watchdog_timeout
        if timeout is None or self.halted:
            return False
        silence = now - self.last_feed
        if silence <= timeout:
            return False
        self.watchdog_tripped = (
            f"watchdog: no joint command or heartbeat for {silence:.3f} s (limit {timeout:.3f} s); "
            "the driver halted the arm"
        )
        self.halt()
        return True

    def set_target(self, q: FloatArray) -> None:
        with self.lock:
            now = self._wall()
            last, self._last_target_wall = self._last_target_wall, now
            # The gap to the previous target, at least one control cycle; after a pause (or at first)
            # one cycle, the old behaviour.
            gap = now - last if last is not None and now - last < _MAX_COMMAND_GAP_S else self._period
            self._walk_speed = np.abs(q - self._setpoint) / max(gap, self._period)
            self.target = q

    def enable(self) -> None:
        """After recovery: the setpoint starts where the arm is, the watchdog restarts."""
        with self.lock:
            self._setpoint = self.state.positions.copy()
            self.target = self._setpoint.copy()
            self._walk_speed = np.full(len(self._setpoint), np.inf)
            self._last_target_wall = None
            self.watchdog_tripped = None
            self.fault = None
            self.last_feed = self._wall()
            self.halted = False

    # --- the control thread ---------------------------------------------------------------------
    def _trip(self, detail: str) -> None:
        with self.lock:
            self.fault = detail
        self.halt()

    def step(self) -> None:
        """One control cycle (the thread's loop body; called directly by tests of the logic)."""
        q, dq = self._link.read()
        with self.lock:
            self.state = JointState(q, dq, self._clock())
            self._watchdog_locked(self._wall())
            target, halted = self.target, self.halted
        if not halted:
            error = self._link.errors()
            limits = self._limits
            if error is not None:
                self._trip(f"robot fault: {error}; clear what caused it, then reset to recover")
            elif np.any(np.abs(dq) > limits.max_velocity * _OVERSPEED):
                j = int(np.argmax(np.abs(dq) / limits.max_velocity))
                self._trip(
                    f"overspeed: joint {j + 1} at {dq[j]:.3f} rad/s, limit {limits.max_velocity[j]:.3f} rad/s"
                )
            elif np.any(q < limits.lower - _BOX_SLACK) or np.any(q > limits.upper + _BOX_SLACK):
                j = int(np.argmax(np.maximum(limits.lower - q, q - limits.upper)))
                self._trip(
                    f"joint limits: joint {j + 1} at {q[j]:.3f} rad left the box "
                    f"[{limits.lower[j]:.3f}, {limits.upper[j]:.3f}]"
                )
        if self.halted:
            self._hold(q, dq)
            return
        self._brake_cycles = 0
        dt = self._period
        vmax = self._limits.max_velocity
        with self.lock:
            walk = np.minimum(self._walk_speed, vmax) * dt
        step = np.clip(target - self._setpoint, -walk, walk)
        self._setpoint = self._setpoint + step
        velocity = np.clip(step / dt + _TRACKING_GAIN * (self._setpoint - q), -vmax, vmax)
        if self.halted:  # a halt that came while computing wins
            return
        self._link.stream_velocity(velocity)

    def _hold(self, q: FloatArray, dq: FloatArray) -> None:
        """Halted: brake at zero velocity until the arm has stopped, then hold where it stopped.

        Every cycle, not once: a zero-velocity command alone let franky-sim's wrist creep 10 mrad/s,
        so once stopped the hold pulls back to the rest position (never to where halt() found the arm:
        that would be a motion of its own)."""
        braking = np.max(np.abs(dq)) > _STOPPED_SPEED and self._brake_cycles * self._period < _MAX_BRAKE_S
        self._brake_cycles += 1
        if braking or self._brake_cycles == 1:
            self._setpoint = q.copy()
            self._link.stop()
            return
        vmax = self._limits.max_velocity
        self._link.hold(np.clip(_HOLD_GAIN * (self._setpoint - q), -vmax, vmax))

    def _run(self) -> None:
        next_cycle = self._wall()
        while self._running:
            try:
                self.step()
            except Exception as err:  # the link itself failed: the robot is gone or refused
                with self.lock:
                    self.disconnected = f"lost the robot: {type(err).__name__}: {err}"
                self.halted = True
            next_cycle += self._period
            delay = next_cycle - self._wall()
            if delay < 0:
                next_cycle = self._wall()
                delay = 0.0
            if self.wake.wait(delay):
                self.wake.clear()

    def close(self) -> None:
        self._running = False
        self.halt()
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(timeout=2.0)


class GripperLink(Protocol):
    """What the arm uses of ``franky.Gripper``: blocking calls, run in a worker thread."""

    def grasp(self, width: float, speed: float, force: float) -> bool: ...
    def move(self, width: float, speed: float) -> bool: ...
    def stop(self) -> None: ...
    def width(self) -> float: ...
    @property
    def max_width(self) -> float: ...


class FrankyGripper:
    def __init__(self, gripper: Any) -> None:
        self._gripper = gripper
        self.max_width = float(gripper.max_width) or 0.08

    def grasp(self, width: float, speed: float, force: float) -> bool:
        # Any stop at or above the requested width counts; holding or not is read from the width.
        return bool(
            self._gripper.grasp(
                width, speed, force, epsilon_inner=_GRIP_TOLERANCE, epsilon_outer=self.max_width
            )
        )

    def move(self, width: float, speed: float) -> bool:
        return bool(self._gripper.move(width, speed))

    def stop(self) -> None:
        self._gripper.stop()

    def width(self) -> float:
        return float(self._gripper.width)

    def release(self) -> None:
        self._gripper = None


class FrankaArm:
    """The Arm protocol over the ControlThread's slots and the hand: every sync call returns at once."""

    def __init__(
        self,
        control: ControlThread,
        kinematics: KinematicModel,
        gripper: GripperLink | None,
        clock: Callable[[], float],
        gripper_speed: float,
        grasp_force: float,
    ) -> None:
        self._control = control
        self._kinematics = kinematics
        self._gripper = gripper
        self._clock = clock
        self._gripper_speed = gripper_speed
        self._grasp_force = grasp_force
        width = gripper.width() if gripper is not None else 0.0
        self._grip = GripperState(GripResult.EMPTY, width, None, clock())
        self._grip_busy = False
        self._recover: Callable[[], bool] | None = None

    def set_recovery(self, recover: Callable[[], bool]) -> None:
        self._recover = recover

    def detach_gripper(self) -> GripperLink | None:
        """For close: the arm forgets its hand so the connection can go."""
        gripper, self._gripper = self._gripper, None
        return gripper

    @property
    def kinematics(self) -> KinematicModel:
        return self._kinematics

    def _check_link(self) -> None:
        if self._control.disconnected is not None:
            raise DriverError(self._control.disconnected)

    async def enable(self) -> None:
        self._check_link()
        if self._control.fault is not None:
            # The reset: franky's automatic error recovery, only here.
            recovered = await asyncio.to_thread(self._recover) if self._recover is not None else False
            if not recovered:
                raise DriverError(f"cannot enable the arm: error recovery failed ({self._control.fault})")
        self._control.enable()

    def halt(self) -> None:
        self._control.halt()
        if self._grip_busy and self._gripper is not None:
            # The hand stops too; libfranka's stop blocks, so not in the caller's thread.
            threading.Thread(target=self._stop_gripper, name="feedd-franka-gripper-stop", daemon=True).start()

    def _stop_gripper(self) -> None:
        try:
            assert self._gripper is not None
            self._gripper.stop()
        except Exception:
            pass  # the command under way reports FAILED either way

    @property
    def halted(self) -> bool:
        return self._control.halted

    def joint_state(self) -> JointState:
        self._check_link()
        return self._control.state

    def command_joints(self, q_target: FloatArray) -> None:
        self._check_link()
        control = self._control
        if control.halted:
            raise DriverHalted(
                control.watchdog_tripped or control.fault or "the arm is halted; enable it before commanding"
            )
        if not control.feed():
            raise DriverHalted(control.watchdog_tripped or "the watchdog halted the arm")
        q = np.asarray(q_target, dtype=float)
        limits = self._kinematics.limits
        if q.shape != limits.lower.shape or not np.all(np.isfinite(q)):
            raise DriverError(f"expected {limits.lower.shape[0]} finite joint angles, got {q!r}")
        outside = (q < limits.lower - 1e-9) | (q > limits.upper + 1e-9)
        if np.any(outside):
            j = int(np.argmax(outside))
            raise DriverError(
                f"joint {j + 1} target {q[j]:.4f} rad is outside the plugin's box "
                f"[{limits.lower[j]:.4f}, {limits.upper[j]:.4f}] (driver.settings.joint_lower/joint_upper)"
            )
        control.set_target(q.copy())

    def set_watchdog(self, timeout_s: float | None) -> None:
        if timeout_s is not None and (not math.isfinite(timeout_s) or timeout_s < 0):
            raise DriverError(f"watchdog timeout must be a finite number of seconds >= 0, got {timeout_s!r}")
        with self._control.lock:
            self._control.watchdog_timeout = timeout_s or None
            self._control.last_feed = time.monotonic()

    def heartbeat(self) -> None:
        self._check_link()
        self._control.feed()

    def gripper(self) -> GripperState:
        return self._grip

    async def grasp(self, width: float = 0.0, force: float | None = None) -> GripperState:
        force = self._grasp_force if force is None else force
        if not math.isfinite(force) or not 0.0 < force <= 70.0:
            raise DriverError(f"grasp force must be above 0 and at most 70 N, got {force!r}")
        return await self._hand("grasp", width, force)

    async def release(self, width: float = 0.08) -> GripperState:
        return await self._hand("release", width, 0.0)

    async def _hand(self, kind: str, width: float, force: float) -> GripperState:
        self._check_link()
        gripper = self._gripper
        if gripper is None:
            raise DriverError("no gripper: driver.settings.gripper is false")
        if not math.isfinite(width) or not 0.0 <= width <= gripper.max_width:
            raise DriverError(f"gripper width must be between 0 and {gripper.max_width} m, got {width!r}")
        if self.halted or self._grip_busy:
            # A halted arm moves nothing, the fingers neither; what they hold, they keep.
            return replace(self._grip, result=GripResult.FAILED, stamp=self._clock())
        self._grip_busy = True
        try:
            if kind == "grasp":
                ok = await asyncio.to_thread(gripper.grasp, width, self._gripper_speed, force)
            else:
                ok = await asyncio.to_thread(gripper.move, width, self._gripper_speed)
            now_width = await asyncio.to_thread(gripper.width)
        except Exception:  # a gripper CommandException: the hand did not finish
            return replace(self._grip, result=GripResult.FAILED, stamp=self._clock())
        finally:
            self._grip_busy = False
        if self.halted or not ok:
            result = GripResult.FAILED
        elif kind == "grasp" and now_width > width + _GRIP_TOLERANCE:
            result = GripResult.HOLDING  # the fingers stopped on something
        else:
            result = GripResult.EMPTY
        state = GripperState(result, now_width, None, self._clock())
        if result is not GripResult.FAILED:
            self._grip = state
        else:
            self._grip = replace(self._grip, width=now_width, stamp=state.stamp)
        return state

    def health(self) -> HealthReport:
        control = self._control
        if control.disconnected is not None:
            return HealthReport(Health.DISCONNECTED, control.disconnected)
        if control.watchdog_tripped is not None:
            return HealthReport(Health.FAULT, control.watchdog_tripped)
        if control.fault is not None:
            return HealthReport(Health.FAULT, control.fault)
        return HealthReport(Health.OK, "halted" if control.halted else "")
