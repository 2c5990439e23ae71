"""The physics process: the one owner of the PyBullet world. Its other end is sim/engine.py.

The world steps only when the daemon asks: one ``AdvanceRequest`` per control tick carries the
joint target, the halt state, a gripper command and camera rate changes in; one ``AdvanceReply``
carries the joint and gripper state, the ground truth and notes of the new camera frames back. The
pixels go through shared memory (``FrameBuffers``, two frames per camera: the process writes one
while the daemon copies the other), never through the pipe. A halt raised in the daemon while the
world steps reaches it through the shared halt flag, checked every physics substep (sim/arm.py).

Tests, benches and tools reach into the world with *named operations*: a module-level function
``fn(world, *args, **kwargs)`` sent by reference (``await engine.run(fn, ...)``; sim/operations.py
has the common ones). A closure cannot cross the process boundary, and a name can be read.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import pickle
import signal
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from feedd.drivers.protocol import FloatArray, Frame, GripperState, JointState
from sim.arm import ArmSlots, GripperCommand, HaltSignal
from sim.assets import use_asset_folder
from sim.cameras import CameraSlot, CameraSpec
from sim.cup import settled_drink_cache, warm_settled_drink_cache
from sim.food import SettledKey, settled_cache, warm_settled_cache
from sim.scene import SimWorld, TruthSnapshot
from sim.settings import SimSettings

_NICENESS = 5  # added to the daemon's


class FrameBuffers:
    """Two frames of one camera in memory shared with the physics process (RGB, then depth)."""

    def __init__(self, spec: CameraSpec, memory: Any) -> None:
        self.spec = spec
        self._rgb = spec.height * spec.width * 3
        self._depth = spec.height * spec.width * 4 if spec.with_depth else 0
        self._memory = memory  # a multiprocessing RawArray of bytes, handed to the process at its start

    @classmethod
    def allocate(cls, spec: CameraSpec, context: Any) -> FrameBuffers:
        size = 2 * (spec.height * spec.width * (3 + (4 if spec.with_depth else 0)))
        return cls(spec, context.RawArray(ctypes.c_uint8, size))

    def __reduce__(self) -> tuple[Any, ...]:
        return (FrameBuffers, (self.spec, self._memory))

    def _views(self, buffer: int) -> tuple[NDArray[np.uint8], NDArray[np.float32] | None]:
        whole = np.frombuffer(self._memory, dtype=np.uint8)
        start = buffer * (self._rgb + self._depth)
        rgb = whole[start : start + self._rgb].reshape(self.spec.height, self.spec.width, 3)
        if not self._depth:
            return rgb, None
        raw = whole[start + self._rgb : start + self._rgb + self._depth]
        return rgb, raw.view(np.float32).reshape(self.spec.height, self.spec.width)

    def write(self, buffer: int, frame: Frame) -> None:
        rgb, depth = self._views(buffer)
        rgb[...] = frame.rgb
        if depth is not None and frame.depth is not None:
            depth[...] = frame.depth

    def read(self, note: FrameNote) -> Frame:
        """A copy of the frame in ``note.buffer``: the process writes that buffer again two frames on."""
        rgb, depth = self._views(note.buffer)
        return Frame(
            rgb=rgb.copy(),
            depth=None if depth is None else depth.copy(),
            stamp=note.stamp,
            intrinsics=self.spec.intrinsics,
            camera_pose=note.camera_pose,
            sequence=note.sequence,
        )


@dataclass(frozen=True)
class GripperRequest:
    id: int
    kind: Literal["grasp", "release"]
    width: float
    force: float


@dataclass(frozen=True)
class AdvanceRequest:
    dt: float
    target: FloatArray
    halted: bool
    hold: bool  # a halt since the last request: hold where the arm stops
    gripper: GripperRequest | None = None
    rates: Mapping[str, float] = field(default_factory=dict)  # cameras whose rate changed
    # Injected render stalls (sim/faults.py): the process blocks this long before it steps.
    stalls: Mapping[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class FrameNote:
    camera: str
    buffer: int
    sequence: int
    stamp: float
    camera_pose: FloatArray


@dataclass(frozen=True)
class WorldState:
    """What the daemon's side keeps of the world after each request."""

    now: float
    joints: JointState
    setpoint: FloatArray
    gripper: GripperState
    gripper_done: tuple[tuple[int, GripperState], ...]
    truth: TruthSnapshot
    frames: tuple[FrameNote, ...]


@dataclass(frozen=True)
class OperationRequest:
    function: Callable[..., Any]
    args: tuple[Any, ...]
    kwargs: Mapping[str, Any]


@dataclass(frozen=True)
class OperationResult:
    value: Any


@dataclass(frozen=True)
class Failure:
    """An exception in the process: the exception itself when it pickles, else its text."""

    error: BaseException | None
    text: str


def failure(error: BaseException) -> Failure:
    try:
        pickle.dumps(error)
    except Exception:
        return Failure(None, f"{type(error).__name__}: {error}")
    return Failure(error, f"{type(error).__name__}: {error}")


@dataclass(frozen=True)
class SettledCaches:
    """Settled food piles and drinks: seconds of physics each, computed once per daemon."""

    piles: dict[SettledKey, FloatArray] = field(default_factory=dict)
    drinks: dict[int, FloatArray] = field(default_factory=dict)

    @classmethod
    def of_this_process(cls) -> SettledCaches:
        return cls(settled_cache(), settled_drink_cache())

    def warm(self) -> None:
        warm_settled_cache(self.piles)
        warm_settled_drink_cache(self.drinks)


@dataclass(frozen=True)
class Ready:
    """The process's first message: the world is built."""

    state: WorldState
    caches: SettledCaches


@dataclass(frozen=True)
class ProcessArgs:
    settings: SimSettings
    seed: int
    realtime: bool
    start_joints: FloatArray
    rates: Mapping[str, float]
    specs: Mapping[str, CameraSpec]
    caches: SettledCaches
    assets: Path  # the daemon's folder of generated assets (sim/assets.py)


class _Server:
    def __init__(self, args: ProcessArgs, halt: HaltSignal, buffers: Mapping[str, FrameBuffers]) -> None:
        self.slots = ArmSlots(args.start_joints, halt_signal=halt)
        self.cameras = {name: CameraSlot(spec, args.rates[name]) for name, spec in args.specs.items()}
        self.buffers = buffers
        self.world = SimWorld(args.settings, args.seed, self.slots, self.cameras, args.realtime)
        self._sent = dict.fromkeys(self.cameras, -1)
        self._gripper_done: list[tuple[int, GripperState]] = []

    def advance(self, request: AdvanceRequest) -> WorldState:
        slots = self.slots
        with slots.lock:
            slots.target = np.array(request.target, dtype=float)
        slots.halted = request.halted
        if request.hold:
            slots.hold_pending = True  # hold where the arm stops: the setpoint jumps to the measured angles
        if request.gripper is not None:
            self._command_gripper(request.gripper)
        for name, rate in request.rates.items():
            self.cameras[name].set_rate(rate)
        for seconds in request.stalls.values():
            time.sleep(seconds)  # an injected render stall: the physics is stuck this long, now
        self.world.advance(request.dt)
        return self.state()

    def _command_gripper(self, request: GripperRequest) -> None:
        def done(state: GripperState) -> None:
            self._gripper_done.append((request.id, state))

        with self.slots.lock:
            self.slots.gripper_command = GripperCommand(request.kind, request.width, request.force, done)

    def state(self) -> WorldState:
        frames = []
        for name, slot in self.cameras.items():
            frame = slot.latest()
            if frame is None or frame.sequence == self._sent[name]:
                continue
            buffer = frame.sequence % 2
            self.buffers[name].write(buffer, frame)
            frames.append(FrameNote(name, buffer, frame.sequence, frame.stamp, frame.camera_pose))
            self._sent[name] = frame.sequence
        done, self._gripper_done = tuple(self._gripper_done), []
        slots = self.slots
        with slots.lock:
            joints, setpoint, gripper = slots.state, slots.setpoint.copy(), slots.gripper
        return WorldState(
            self.world.clock_time, joints, setpoint, gripper, done, self.world.truth, tuple(frames)
        )


def serve(
    connection: Connection, args: ProcessArgs, halt: HaltSignal, buffers: Mapping[str, FrameBuffers]
) -> None:
    """The process's main: build the world, say so, then answer requests until told to stop (None)
    or the daemon's end of the pipe closes."""
    # Ctrl-C in a terminal reaches the whole process group: the daemon decides when the world ends.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    # Below the daemon: the physics only ever waits for the daemon, and the daemon's loop carries the
    # e-stop and feeds the arm's watchdog. While a scoop keeps this process busy on one core, a browser
    # loading the dashboard on the other starved the loop for 0.25 s once and the watchdog halted the arm.
    with contextlib.suppress(OSError):
        os.nice(_NICENESS)
    try:
        use_asset_folder(args.assets)
        args.caches.warm()
        server = _Server(args, halt, buffers)
    except BaseException as error:
        connection.send(failure(error))
        return
    try:
        connection.send(Ready(server.state(), SettledCaches.of_this_process()))
        while True:
            try:
                request = connection.recv()
            except (EOFError, OSError):
                return
            if request is None:
                return
            reply: WorldState | OperationResult | Failure
            try:
                if isinstance(request, AdvanceRequest):
                    reply = server.advance(request)
                else:
                    value = request.function(server.world, *request.args, **request.kwargs)
                    reply = OperationResult(value)
            except BaseException as error:
                reply = failure(error)
            try:
                connection.send(reply)
            except (pickle.PicklingError, TypeError, AttributeError) as error:  # a result that cannot cross
                connection.send(
                    failure(TypeError(f"the operation's result cannot leave the process: {error}"))
                )
    finally:
        server.world.close()


def shared_halt_flag(context: Any) -> HaltSignal:
    flag: HaltSignal = context.RawValue(ctypes.c_int8, 0)
    return flag
