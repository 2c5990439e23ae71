"""The simulated Panda: its joint control in the physics process, and the Arm the controller sees.

``ArmSlots`` is what the two sides exchange: the controller writes a joint target and a gripper
command and reads the latest joint and gripper state; the physics process does the opposite, each
substep, on its own copy that sim/engine.py synchronises once per ``advance``. ``halt`` needs no lock
(attribute writes and the shared halt flag) so it is safe from any thread. The grasp model (what
closing the fingers on a body does) is sim/tools.py's ``Grasp``.

``CommandWatchdog`` is the driver's own guard against a silent controller: a thread of its own that
halts the arm when no command or heartbeat came for the timeout, in wall time (see the protocol).
"""

from __future__ import annotations

import asyncio
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Literal, Protocol

import numpy as np
import pybullet as pb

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
    ToolName,
)
from sim.assets import robot_urdf
from sim.kinematics import FINGER_MAX_OPENING, FINGER_MAX_SPEED, ArmLayout, describe_arm, link_pose
from sim.spoon import SPOON_GRIP_WIDTH
from sim.tools import (
    HAND_TO_TOOL,
    Grasp,
    KeyedTool,
    body_pose,
    create_spoon,
    create_spoon_holder,
    spoon_holder_pose,
)

# The joints run under velocity control: the setpoint's velocity plus a proportional pull toward
# it, clipped to the joint's velocity limit. PyBullet's POSITION_CONTROL adds its correction on top
# of the feed-forward velocity and overshot the limit by 17 %; clipping the command cannot.
_TRACKING_GAIN = 30.0  # 1/s; x one 240 Hz substep = 0.125, well inside the stable range
_STOPPED_SPEED = 0.01  # rad/s: below this a braking arm counts as stopped
# Braking follows the measured joints for at most this long, then holds: under gravity the arm
# creeps just above _STOPPED_SPEED, and a setpoint that kept following it let the spoon sag 8 mm/s.
_MAX_BRAKE_STEPS = 12  # physics substeps, 50 ms at 240 Hz
_FINGER_FORCE = 20.0  # N, the URDF's effort limit: the default grasp force and the force that opens
_FINGER_MAX_FORCE = 70.0  # N, the Panda hand's continuous grasp force
_GRIPPER_TIMEOUT = 2.0  # s of sim time before a grasp or release that has not finished reports FAILED
_FINGER_STALL_S = 0.1  # fingers slower than _FINGER_STILL for this long have stopped (on something)
_FINGER_STILL = 1e-3  # m/s
MAX_WIDTH = 2 * FINGER_MAX_OPENING


@dataclass
class GripperCommand:
    """A grasp or release from the controller, resolved by the physics process when the fingers stop:
    ``done`` is called once, in the thread that steps the world, with the result."""

    kind: Literal["grasp", "release"]
    width: float
    force: float
    done: Callable[[GripperState], None]


class HaltSignal(Protocol):
    """A flag in memory shared with the physics process (``multiprocessing.RawValue``): the one part
    of a halt that reaches the world while it is stepping, checked every physics substep."""

    value: int


class ArmSlots:
    """The arm's commands and state. The daemon's copy is shared by its threads (the loop, the
    watchdog, the engine's I/O thread); the physics process keeps its own copy, synchronised once per
    ``advance`` (sim/engine.py), and both see the shared ``halt_signal`` at once."""

    def __init__(self, start: FloatArray, halt_signal: HaltSignal | None = None) -> None:
        self.lock = threading.Lock()
        self.target = np.array(start, dtype=float)
        self.setpoint = np.array(start, dtype=float)  # published by the physics process
        self.state = JointState(np.array(start, dtype=float), np.zeros(len(start)), 0.0)
        # An arm that was never enabled refuses commands, like one that was halted.
        self.halted = True
        self.hold_pending = False
        self.gripper_command: GripperCommand | None = None  # the next one, for the physics process
        self.gripper = GripperState(GripResult.EMPTY, MAX_WIDTH)  # published by the physics process
        # Fault injection (sim/faults.py): the link to the arm is gone; every call raises this.
        self.disconnected: str | None = None
        self.halt_signal = halt_signal

    def halt(self) -> None:
        self.halted = True
        self.hold_pending = True
        if self.halt_signal is not None:
            self.halt_signal.value = 1

    def enable(self) -> None:
        with self.lock:
            self.target = self.setpoint.copy()
            self.halted = False
            if self.halt_signal is not None:
                self.halt_signal.value = 0

    def take_halt_signal(self) -> None:
        """Physics side, every substep: a halt raised in the daemon while the world steps takes effect now."""
        if self.halt_signal is not None and self.halt_signal.value and not self.halted:
            self.halt()


class CommandWatchdog:
    """Halts the arm when the controller has been silent longer than the timeout, in wall time.

    Two checks, because either alone has a hole: a thread polls every few ms (a daemon frozen by a
    blocking call is caught while it is frozen), and every feed checks the gap since the previous one
    (a daemon that was stopped together with this thread, SIGSTOP, is caught by its first command).

    With ``exclude_busy`` (this sim, lockstep or real time) the physics moves only inside the
    daemon's own ``advance``, so the wall time while a request is queued or running is the daemon
    waiting on the sim, not the daemon being silent: it is not counted (the time the loop then takes to
    wake to the result is). A slow advance (a scoop through 550 grains on a loaded machine) would
    otherwise trip it although the arm cannot move without the loop. A driver whose arm moves on its
    own between commands (hardware) counts all wall time (``exclude_busy=False``).
    """

    POLL_S = 0.005

    def __init__(
        self, slots: ArmSlots, *, exclude_busy: bool, wall: Callable[[], float] = time.monotonic
    ) -> None:
        self._slots = slots
        self._exclude_busy = exclude_busy
        self._wall = wall
        self._lock = threading.Lock()
        self._timeout: float | None = None
        self._last_feed = wall()
        self._busy_since: float | None = None
        self._busy_jobs = 0  # jobs queued or running
        self._busy_total = 0.0  # busy wall time since the last feed
        self.tripped: str | None = None
        self.trips = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="feedd-sim-watchdog", daemon=True)
        self._thread.start()

    @property
    def timeout(self) -> float | None:
        return self._timeout

    def set_timeout(self, timeout_s: float | None) -> None:
        if timeout_s is not None and (not math.isfinite(timeout_s) or timeout_s < 0):
            raise DriverError(f"watchdog timeout must be a finite number of seconds >= 0, got {timeout_s!r}")
        with self._lock:
            self._timeout = timeout_s or None
            self._reset_locked(self._wall())

    def _reset_locked(self, now: float) -> None:
        self._last_feed = now
        self._busy_total = 0.0
        if self._busy_since is not None:
            self._busy_since = now

    def _silence_locked(self, now: float) -> float:
        busy = self._busy_total + (now - self._busy_since if self._busy_since is not None else 0.0)
        return now - self._last_feed - (busy if self._exclude_busy else 0.0)

    def _check_locked(self, now: float) -> bool:
        """Trip if the silence is too long; True if it tripped now."""
        if self._timeout is None or self._slots.halted:
            return False
        silence = self._silence_locked(now)
        if silence <= self._timeout:
            return False
        self._slots.halt()
        self.trips += 1
        self.tripped = (
            f"watchdog: no joint command or heartbeat for {silence:.3f} s (limit {self._timeout:.3f} s); "
            "the driver halted the arm"
        )
        return True

    def feed(self) -> bool:
        """A command or heartbeat came; False when it came too late (the arm was halted for it)."""
        with self._lock:
            now = self._wall()
            late = self._check_locked(now)
            self._reset_locked(now)
            return not late

    def clear(self) -> None:
        """``enable`` clears a trip and restarts the count."""
        with self._lock:
            self.tripped = None
            self._reset_locked(self._wall())

    def busy_begin(self) -> None:
        """A job was queued: from now on the daemon waits on the sim."""
        with self._lock:
            self._busy_jobs += 1
            if self._busy_jobs == 1:
                self._busy_since = self._wall()

    def busy_end(self) -> None:
        with self._lock:
            self._busy_jobs = max(0, self._busy_jobs - 1)
            if self._busy_jobs == 0 and self._busy_since is not None:
                self._busy_total += self._wall() - self._busy_since
                self._busy_since = None

    def _run(self) -> None:
        while not self._stop.wait(self.POLL_S):
            with self._lock:
                self._check_locked(self._wall())

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(timeout=1.0)


class ArmBody:
    """The Panda in the world: applies the latest target each substep. Physics thread only."""

    def __init__(self, client: int, slots: ArmSlots) -> None:
        self._client = client
        self.slots = slots
        self.body = pb.loadURDF(
            str(robot_urdf()), basePosition=[0, 0, 0], useFixedBase=True, physicsClientId=client
        )
        self.layout: ArmLayout = describe_arm(client, self.body)
        self._joints = list(self.layout.arm_joints) + list(self.layout.finger_joints)
        start = slots.setpoint
        for joint, angle in zip(self.layout.arm_joints, start, strict=True):
            pb.resetJointState(self.body, joint, float(angle), physicsClientId=client)
        for joint in self.layout.finger_joints:
            pb.resetJointState(self.body, joint, FINGER_MAX_OPENING, physicsClientId=client)
        self._setpoint = np.array(start, dtype=float)
        self._measured = np.array(start, dtype=float)
        self._velocity = np.zeros(len(start))
        self._brake_steps = 0
        self.grasp = Grasp(client, self.body, self.layout.hand_link, self.layout.finger_links)
        self._finger_target = MAX_WIDTH
        self._finger_force = _FINGER_FORCE
        self._command: GripperCommand | None = None  # the grasp or release under way
        self._released: int | None = None  # let go by the release under way
        self._command_deadline = 0.0
        self._finger_stalled_since: float | None = None
        self._width = MAX_WIDTH
        self._gripper = GripperState(GripResult.EMPTY, MAX_WIDTH)
        self._now = 0.0
        self._apply_fingers()
        # The spoon is a body of its own in the fingers; its holder stands on the table for when the
        # hand must be free (sim/tools.py).
        self.spoon_holder = create_spoon_holder(client)
        self.spoon = create_spoon(client, self.tool_pose())
        self.grasp.register(
            self.spoon, KeyedTool(ToolName.SPOON, HAND_TO_TOOL, spoon_holder_pose(), arm_passes_through=True)
        )
        self.hold_at_start(self.spoon, SPOON_GRIP_WIDTH)

    def hold_at_start(self, body: int, width: float) -> None:
        """Start with ``body`` (a keyed tool) in the closed fingers, as if grasped before the world began."""
        for joint in self.layout.finger_joints:
            pb.resetJointState(self.body, joint, width / 2.0, physicsClientId=self._client)
        tool = self.grasp.place_in_hand(body)
        self._finger_target, self._finger_force, self._width = width, _FINGER_FORCE, width
        self._publish_gripper(GripperState(GripResult.HOLDING, width, tool, self._now))
        self._apply_fingers()

    def _apply_fingers(self) -> None:
        opening = min(max(self._finger_target / 2.0, 0.0), FINGER_MAX_OPENING)
        for joint in self.layout.finger_joints:
            pb.setJointMotorControl2(
                self.body,
                joint,
                pb.POSITION_CONTROL,
                targetPosition=opening,
                force=self._finger_force,
                maxVelocity=FINGER_MAX_SPEED,
                physicsClientId=self._client,
            )

    def _publish_gripper(self, state: GripperState) -> None:
        self._gripper = state
        with self.slots.lock:
            self.slots.gripper = state

    def _finish(self, result: GripResult, holding: ToolName | None) -> None:
        command, self._command = self._command, None
        if self._released is not None:
            self.grasp.restore_fingers(self._released)
            self._released = None
        state = GripperState(result, self._width, holding, self._now)
        if result is not GripResult.FAILED:
            self._publish_gripper(state)
        if command is not None:
            command.done(state)

    def _start(self, command: GripperCommand) -> None:
        if self._command is not None:
            self._finish(GripResult.FAILED, self._gripper.holding)  # superseded by a newer command
        if command.kind == "release":
            self._released = self.grasp.detach()
            self._publish_gripper(GripperState(GripResult.EMPTY, self._width, None, self._now))
        elif self.grasp.held is not None:  # a grasp while holding: the fingers stay on what they hold
            self._command = command
            self._finish_grasp(self.grasp.held)
            return
        self._command = command
        self._command_deadline = self._now + _GRIPPER_TIMEOUT
        self._finger_target, self._finger_force = command.width, command.force
        self._finger_stalled_since = None

    def _finish_grasp(self, body: int) -> None:
        self._finger_target = self._width
        self._finish(GripResult.HOLDING, self.grasp.attach(body))

    def _gripper_pre_step(self, command: GripperCommand | None, halted: bool) -> None:
        if command is not None:
            self._start(command)
        if halted and self._command is not None:
            # Halted mid-motion: the fingers stop where they are; what they held, they still hold.
            self._finger_target = self._width
            self._finish(GripResult.FAILED, self._gripper.holding)
        self._apply_fingers()

    def _gripper_post_step(self, width: float, finger_speed: float) -> None:
        self._width = width
        command = self._command
        if command is None:
            if abs(width - self._gripper.width) > 1e-4:
                self._publish_gripper(replace(self._gripper, width=width, stamp=self._now))
            return
        if finger_speed < _FINGER_STILL:
            if self._finger_stalled_since is None:
                self._finger_stalled_since = self._now
        else:
            self._finger_stalled_since = None
        arrived = abs(width - command.width) < 1e-3
        stalled = (
            self._finger_stalled_since is not None
            and self._now - self._finger_stalled_since >= _FINGER_STALL_S
        )
        if command.kind == "grasp":
            # Both fingertips on one movable body: it is held, the fingers stop on it.
            body = self.grasp.touched_by_both()
            if body is not None:
                self._finish_grasp(body)
            elif arrived or stalled:
                self._finish(GripResult.EMPTY, None)
            elif self._now >= self._command_deadline:
                self._finish(GripResult.FAILED, None)
            return
        if arrived or stalled:
            self._finish(GripResult.EMPTY, None)
        elif self._now >= self._command_deadline:
            self._finish(GripResult.FAILED, self._gripper.holding)

    def pre_step(self, dt: float) -> None:
        slots = self.slots
        slots.take_halt_signal()
        with slots.lock:
            if slots.hold_pending:
                slots.hold_pending = False
                self._setpoint = self._measured.copy()
                slots.target = self._setpoint.copy()
            halted = slots.halted
            target = slots.target
            command, slots.gripper_command = slots.gripper_command, None
        limit = self.layout.limits.max_velocity
        if halted:
            # Brake: zero velocity until the arm has stopped, then hold where it stopped (pulling it
            # back to where halt() found it would be a motion of its own).
            if np.max(np.abs(self._velocity)) > _STOPPED_SPEED and self._brake_steps < _MAX_BRAKE_STEPS:
                self._setpoint = self._measured.copy()
            self._brake_steps += 1
            feed_forward = np.zeros_like(self._setpoint)
        else:
            self._brake_steps = 0
            # Rate-limit the setpoint so the arm never moves faster than its joint limits.
            step = np.clip(target - self._setpoint, -limit * dt, limit * dt)
            self._setpoint = self._setpoint + step
            feed_forward = step / dt
        velocity = np.clip(feed_forward + _TRACKING_GAIN * (self._setpoint - self._measured), -limit, limit)
        pb.setJointMotorControlArray(
            self.body,
            list(self.layout.arm_joints),
            pb.VELOCITY_CONTROL,
            targetVelocities=velocity.tolist(),
            forces=self.layout.max_effort.tolist(),
            physicsClientId=self._client,
        )
        self._gripper_pre_step(command, halted)

    def post_step(self, now: float, person_contact_n: float | None = None) -> None:
        states = pb.getJointStates(self.body, self._joints, physicsClientId=self._client)
        n = len(self.layout.arm_joints)
        self._measured = np.array([s[0] for s in states[:n]])
        self._velocity = np.array([s[1] for s in states[:n]])
        width = float(sum(s[0] for s in states[n:]))
        finger_speed = max(abs(s[1]) for s in states[n:])
        slots = self.slots
        with slots.lock:
            slots.state = JointState(self._measured.copy(), self._velocity.copy(), now, person_contact_n)
            slots.setpoint = self._setpoint.copy()
        self._now = now
        self._gripper_post_step(width, finger_speed)

    def tool_pose(self) -> FloatArray:
        return link_pose(self._client, self.body, self.layout.tool_link)

    def spoon_pose(self) -> FloatArray:
        """Where the spoon (its bowl's frame) really is: in the fingers, in its holder or dropped."""
        return body_pose(self._client, self.spoon)

    def spoon_camera_pose(self) -> FloatArray:
        return link_pose(self._client, self.body, self.layout.spoon_camera_link)


def _resolve(future: asyncio.Future[GripperState], state: GripperState) -> None:
    if not future.done():
        future.set_result(state)


class SimArm:
    """The Arm protocol over ArmSlots: every call returns at once (see feedd.drivers.protocol)."""

    def __init__(
        self,
        slots: ArmSlots,
        kinematics: KinematicModel,
        health: Callable[[], HealthReport],
        now: Callable[[], float],
        watchdog: CommandWatchdog,
    ) -> None:
        self._slots = slots
        self._kinematics = kinematics
        self._health = health
        self._now = now
        self._watchdog = watchdog

    def _check_link(self) -> None:
        if self._slots.disconnected is not None:
            raise DriverError(self._slots.disconnected)

    @property
    def kinematics(self) -> KinematicModel:
        return self._kinematics

    async def enable(self) -> None:
        report = self._health()
        if report.status in (Health.FAULT, Health.DISCONNECTED):
            raise DriverError(f"cannot enable the arm: {report.detail}")
        self._check_link()
        self._watchdog.clear()
        self._slots.enable()

    def halt(self) -> None:
        self._slots.halt()

    @property
    def halted(self) -> bool:
        return self._slots.halted

    def joint_state(self) -> JointState:
        self._check_link()
        return self._slots.state

    def command_joints(self, q_target: FloatArray) -> None:
        self._check_link()
        if self._slots.halted:
            raise DriverHalted(self._watchdog.tripped or "the arm is halted; enable it before commanding")
        if not self._watchdog.feed():
            raise DriverHalted(self._watchdog.tripped or "the watchdog halted the arm")
        q = np.asarray(q_target, dtype=float)
        limits = self._kinematics.limits
        if q.shape != limits.lower.shape or not np.all(np.isfinite(q)):
            raise DriverError(f"expected {limits.lower.shape[0]} finite joint angles, got {q!r}")
        # Beyond a limit the motor could not follow anyway; clip rather than fault mid-motion.
        q = np.clip(q, limits.lower, limits.upper)
        with self._slots.lock:
            self._slots.target = q

    async def grasp(self, width: float = 0.0, force: float = _FINGER_FORCE) -> GripperState:
        """Close the fingers toward ``width`` with at most ``force``; the result once they stop (sim time)."""
        return await self._gripper_command("grasp", width, force)

    async def release(self, width: float = MAX_WIDTH) -> GripperState:
        """Let go and open the fingers to ``width``; EMPTY once they are there."""
        return await self._gripper_command("release", width, _FINGER_FORCE)

    def gripper(self) -> GripperState:
        return self._slots.gripper

    async def _gripper_command(
        self, kind: Literal["grasp", "release"], width: float, force: float
    ) -> GripperState:
        self._check_link()
        if not math.isfinite(width) or not 0.0 <= width <= MAX_WIDTH:
            raise DriverError(f"gripper width must be between 0 and {MAX_WIDTH} m, got {width!r}")
        if not math.isfinite(force) or not 0.0 < force <= _FINGER_MAX_FORCE:
            raise DriverError(f"grasp force must be above 0 and at most {_FINGER_MAX_FORCE} N, got {force!r}")
        if self._slots.halted:
            # A halted arm moves nothing, the fingers neither; what they hold, they keep.
            return replace(self._slots.gripper, result=GripResult.FAILED, stamp=self._now())
        loop = asyncio.get_running_loop()
        future: asyncio.Future[GripperState] = loop.create_future()

        def done(state: GripperState) -> None:
            loop.call_soon_threadsafe(_resolve, future, state)

        with self._slots.lock:
            superseded = self._slots.gripper_command
            self._slots.gripper_command = GripperCommand(kind, width, force, done)
        if superseded is not None:  # never reached the physics process
            superseded.done(replace(self._slots.gripper, result=GripResult.FAILED))
        return await future

    def set_watchdog(self, timeout_s: float | None) -> None:
        self._watchdog.set_timeout(timeout_s)

    def heartbeat(self) -> None:
        self._check_link()
        self._watchdog.feed()

    def health(self) -> HealthReport:
        if self._slots.disconnected is not None:
            return HealthReport(Health.DISCONNECTED, self._slots.disconnected)
        if self._watchdog.tripped is not None:
            return HealthReport(Health.FAULT, self._watchdog.tripped)
        return self._health()
