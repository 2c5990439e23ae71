"""What the meal controller needs of a robot: an arm, its cameras and a clock.

A driver (the PyBullet sim, or a hardware plugin from another distribution) implements these
protocols and is found by its entry-point name in the group ``feedd.drivers`` (see registry.py).

Threading contract. The controller calls everything here from the asyncio event loop thread.
Calls marked *non-blocking* must return in well under a millisecond: they read or write a slot
that the driver's own owner thread (the sim's I/O thread, a hardware I/O thread) fills or
drains. ``halt`` must be safe to call from any thread and take effect within one control tick.

Units are SI, poses are in the robot base frame, quaternions are (x, y, z, w).
"""

from __future__ import annotations

from collections.abc import Awaitable, Callable, Mapping
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from feedd.errors import FeeddError

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class JointState:
    """Arm joint angles (rad) and velocities (rad/s) of the controlled joints, at clock time ``stamp``.

    ``person_contact_n``: the largest contact force (N) between the tool or arm and the person since
    the previous reading, when the driver can tell it apart from the tool's other contacts (the sim's
    head senses it; a wrist force sensor alone cannot tell a lip from the food). None: not measured,
    and the runtime's contact-force limits do not apply."""

    positions: FloatArray
    velocities: FloatArray
    stamp: float
    person_contact_n: float | None = None


@dataclass(frozen=True)
class JointLimits:
    lower: FloatArray  # rad
    upper: FloatArray  # rad
    max_velocity: FloatArray  # rad/s


@runtime_checkable
class KinematicModel(Protocol):
    """Pure kinematics of the arm with its tool: thread-safe, no I/O, callable anywhere.

    The model's tool frame is the spoon frame: the centre of the spoon bowl as the spoon sits in its
    grasp, z along the spoon's up normal and x along the spoon handle, pointing away from the hand.
    "Level" means tool z parallel to base z. The other tools' points (``DriverInfo.tools``) are fixed
    offsets from it; ``feedd.motion.tools.with_tool`` gives the model of any of them.
    """

    @property
    def dof(self) -> int: ...

    @property
    def limits(self) -> JointLimits: ...

    def tool_pose(self, q: FloatArray) -> FloatArray:
        """4x4 homogeneous transform of the tool frame in the base frame."""
        ...

    def jacobian(self, q: FloatArray) -> FloatArray:
        """6 x dof geometric Jacobian of the tool point: rows 0-2 linear (m/rad), rows 3-5 angular."""
        ...


class Health(StrEnum):
    OK = "ok"
    DEGRADED = "degraded"
    FAULT = "fault"
    DISCONNECTED = "disconnected"


@dataclass(frozen=True)
class HealthReport:
    status: Health
    detail: str = ""


class ToolName(StrEnum):
    """The working points a driver declares (``DriverInfo.tools``)."""

    SPOON = "spoon"  # centre of the spoon bowl, spoon held in its grasp (the kinematic model's frame)
    GRASP = "grasp"  # between the fingertips, where an object or a cup is held
    CUP_RIM = "cup_rim"  # the near point of the rim of the cup in its grasp: the tilt pivot at the lips


@dataclass(frozen=True)
class ToolFrame:
    """A tool's working point, fixed to the hand: ``offset`` is its 4x4 pose in the kinematic model's
    tool frame (the spoon frame). Its z is up when the tool is carried upright."""

    name: ToolName
    offset: FloatArray


class GripResult(StrEnum):
    HOLDING = "holding"  # the fingers stopped on something
    EMPTY = "empty"  # the fingers closed on nothing, or are open
    FAILED = "failed"  # the gripper did not finish (halted, a fault, a timeout)


@dataclass(frozen=True)
class GripperState:
    """What the gripper reports: its result, the finger opening (m) and, when the driver can tell, the
    tool it holds (a spoon or cup in a known grasp: a driver's tool-changer pins; None otherwise)."""

    result: GripResult
    width: float
    holding: ToolName | None = None
    stamp: float = 0.0


@runtime_checkable
class Arm(Protocol):
    @property
    def kinematics(self) -> KinematicModel: ...

    async def enable(self) -> None:
        """Power the arm and accept joint commands. Clears a previous halt."""
        ...

    def halt(self) -> None:
        """Stop now and hold position; refuse joint commands until ``enable``. Any thread, non-blocking."""
        ...

    @property
    def halted(self) -> bool: ...

    def joint_state(self) -> JointState:
        """The latest measured joint state. Non-blocking."""
        ...

    def command_joints(self, q_target: FloatArray) -> None:
        """Position target for the next control tick. Non-blocking.

        Raises DriverHalted while halted. The driver moves toward the target no faster than its
        joint velocity limits; the planner keeps targets within one tick of motion.
        """
        ...

    def set_watchdog(self, timeout_s: float | None) -> None:
        """Arm the command watchdog: when no ``command_joints`` or ``heartbeat`` has come for
        ``timeout_s`` seconds of *wall* time, the driver halts the arm by itself (as ``halt()``: latched
        until ``enable``) and says why in ``health()`` (FAULT, detail starting "watchdog:"). None or 0
        disarms it. The timer must run outside the daemon's event loop (a driver thread or process), so
        that a frozen daemon cannot leave a moving arm; a command that arrives after a longer silence
        is refused with DriverHalted even if the timer itself could not run (the process was stopped).
        Non-blocking."""
        ...

    def heartbeat(self) -> None:
        """The controller is alive: feeds the watchdog without changing the target. Non-blocking;
        never raises while halted."""
        ...

    async def grasp(self, width: float = 0.0, force: float = 20.0) -> GripperState:
        """Close the fingers toward ``width`` (m) with at most ``force`` (N) and report the result when
        they stop: HOLDING when something stopped them, EMPTY when they closed on nothing."""
        ...

    async def release(self, width: float = 0.08) -> GripperState:
        """Open the fingers to ``width`` (m); whatever they held is let go. Reports EMPTY when open."""
        ...

    def gripper(self) -> GripperState:
        """The gripper's latest state. Non-blocking."""
        ...

    def health(self) -> HealthReport: ...


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics in pixels for an image of ``width`` x ``height``."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float


@dataclass(frozen=True)
class Frame:
    """One camera frame.

    ``rgb`` is uint8 HxWx3 in RGB order; ``depth`` is float32 HxW in metres along the optical axis
    (None for a colour-only camera). ``camera_pose`` is the 4x4 pose of the optical frame in the
    base frame at capture (OpenCV convention: x right, y down, z forward). ``stamp`` is clock time.
    """

    rgb: NDArray[np.uint8]
    depth: NDArray[np.float32] | None
    stamp: float
    intrinsics: Intrinsics
    camera_pose: FloatArray
    sequence: int = 0


@runtime_checkable
class Camera(Protocol):
    @property
    def name(self) -> str: ...

    @property
    def intrinsics(self) -> Intrinsics: ...

    def latest(self) -> Frame | None:
        """The newest frame, or None before the first one. Non-blocking."""
        ...

    def set_rate(self, hz: float) -> None:
        """Frames per second of clock time; 0 stops the camera (rendering is the sim's cost)."""
        ...

    def health(self) -> HealthReport: ...


@runtime_checkable
class Clock(Protocol):
    """The daemon's time. The sim's clock is sim time; a hardware driver's is monotonic wall time."""

    def now(self) -> float:
        """Seconds since the clock started."""
        ...

    async def advance(self, dt: float) -> None:
        """Let ``dt`` seconds of clock time pass: the one call that moves time forward.

        Called only by the daemon's control ticker, once per tick. The sim steps its physics by
        ``dt`` (and renders the cameras that are due), pacing itself to wall time when it runs in
        real time; a hardware clock sleeps until the next tick deadline.
        """
        ...


@dataclass(frozen=True)
class BiteTruth:
    grams_on_spoon: float
    grams_eaten_total: float
    mouth_position: FloatArray


@runtime_checkable
class GroundTruth(Protocol):
    """What only a simulator knows. Used by evaluation and the meal log, never by the controller."""

    def mouth_position(self) -> FloatArray: ...

    def grams_on_spoon(self) -> float: ...

    def grams_eaten(self) -> float: ...


@dataclass(frozen=True)
class DriverInfo:
    """What a driver says about its robot and table, typed (was an untyped ``extras`` dict).

    ``tools``: the working points it knows (the spoon's is the kinematic model's frame). ``food``: the
    food in the bowl when the driver knows it (a simulator), else None and the config says. ``spoon_holder``
    the tool frame's pose (4x4, base frame) where the spoon is put down and picked up, None when the
    spoon is fixed to the hand. ``simulated``: a simulator (its ground truth is for evaluation only).
    """

    tools: Mapping[ToolName, ToolFrame] = field(default_factory=dict)
    food: str | None = None
    spoon_holder: FloatArray | None = None
    simulated: bool = False


async def _nothing_to_close() -> None:
    return None


@dataclass
class Driver:
    """A connected robot: what a driver factory returns.

    ``sim`` is the simulator's own handle (tests, evaluation and fault drills reach the world through
    it); None for hardware. ``closer`` releases what the driver holds (threads, sockets, the process).
    """

    name: str
    arm: Arm
    cameras: Mapping[str, Camera]
    clock: Clock
    truth: GroundTruth | None = None
    info: DriverInfo = field(default_factory=DriverInfo)
    sim: object | None = None
    closer: Callable[[], Awaitable[None]] = _nothing_to_close

    async def close(self) -> None:
        """Stop the driver: the arm is halted first by the runtime; this frees the driver's resources."""
        await self.closer()


class DriverError(FeeddError):
    """A driver could not do what was asked."""


class DriverHalted(DriverError):
    """A joint command arrived while the arm is halted."""


@dataclass(frozen=True)
class DriverOptions:
    """What the composition root hands a driver factory.

    ``settings`` is the driver's own table from the config file (``[driver.settings]``); the driver
    validates it strictly and raises a ConfigError naming the bad key.
    """

    realtime: bool = False
    seed: int = 0
    settings: Mapping[str, object] = field(default_factory=dict)


class DriverFactory(Protocol):
    async def __call__(self, options: DriverOptions) -> Driver: ...
