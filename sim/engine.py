"""The daemon's end of the physics process (sim/physics_process.py), which owns the PyBullet world.

The daemon holds no PyBullet client: it keeps the arm's and cameras' slots that the driver protocol
reads and writes without waiting, and one I/O thread that owns the pipe to the process. The event
loop submits "advance dt" (or a named operation) and awaits an asyncio future that the thread
completes; the thread sends the request, blocks on the reply outside the GIL while the process
steps, and copies the reply into the slots. Between requests the world does not move: in fast mode
time passes only inside ``advance``; in real-time mode the process also sleeps so that sim time never
runs ahead of wall time.

PyBullet holds the GIL while it steps and renders; in its own process it can no longer hold the
daemon's, so neither a render nor a physics step can delay the event loop (the e-stop's path), and
physics runs on the other core while the daemon's vision runs on this one.

A process that dies is a driver fault: the arm counts as halted, every waiting request fails with
DriverError, ``health()`` says FAULT with the exit code, and a new driver (a daemon restart) starts
a new world.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import contextlib
import dataclasses
import functools
import logging
import multiprocessing
import queue
import threading
from collections.abc import Callable
from dataclasses import dataclass
from multiprocessing.connection import Connection
from typing import Any, TypeVar

import numpy as np

from feedd.drivers.protocol import DriverError, FloatArray, GripResult, Health, HealthReport
from sim.arm import ArmSlots, CommandWatchdog, GripperCommand
from sim.assets import prepare_assets
from sim.cameras import CameraSlot
from sim.physics_process import (
    AdvanceRequest,
    Failure,
    FrameBuffers,
    GripperRequest,
    OperationRequest,
    OperationResult,
    ProcessArgs,
    Ready,
    SettledCaches,
    WorldState,
    serve,
    shared_halt_flag,
)
from sim.scene import TruthSnapshot, scene_camera_spec, spoon_camera_spec, workspace_camera_spec
from sim.settings import SimSettings

T = TypeVar("T")
log = logging.getLogger(__name__)

_START_TIMEOUT_S = 120.0  # building the world takes about a second; a loaded CI machine, much longer
_CLOSE_TIMEOUT_S = 10.0


@functools.lru_cache(maxsize=1)
def _context() -> Any:
    """A fork server that has imported the sim once: each world then starts as a fork of a process
    with no threads and no event loop (a plain fork of the daemon would copy both), without paying
    for PyBullet's import again."""
    context = multiprocessing.get_context("forkserver")
    context.set_forkserver_preload(["sim.physics_process"])
    return context


# Settled piles and drinks the physics processes have computed, for the next one (numpy only: the
# daemon runs no physics).
_caches = SettledCaches()
_caches_lock = threading.Lock()


def _known_caches() -> SettledCaches:
    with _caches_lock:
        return SettledCaches(dict(_caches.piles), dict(_caches.drinks))


def _learn_caches(caches: SettledCaches) -> None:
    with _caches_lock:
        _caches.piles.update(caches.piles)
        _caches.drinks.update(caches.drinks)


@dataclass(frozen=True)
class _Job:
    run: Callable[[], Any]
    future: concurrent.futures.Future[Any]


class SimEngine:
    def __init__(self, settings: SimSettings, seed: int, realtime: bool, start_joints: FloatArray) -> None:
        self.settings = settings
        self.seed = seed
        self.realtime = realtime
        context = _context()
        self._halt_flag = shared_halt_flag(context)
        self.arm_slots = ArmSlots(np.asarray(start_joints, dtype=float), halt_signal=self._halt_flag)
        # The physics steps only inside our own advance requests: waiting on them is not silence.
        self.watchdog = CommandWatchdog(self.arm_slots, exclude_busy=True)
        specs = {
            "scene": scene_camera_spec(settings),
            "spoon": spoon_camera_spec(settings),
            "workspace": workspace_camera_spec(settings),
        }
        rates = {
            "scene": settings.scene_camera.rate_hz,
            "spoon": settings.spoon_camera.rate_hz,
            "workspace": settings.workspace_camera.rate_hz,
        }
        self.camera_slots = {name: CameraSlot(spec, rates[name]) for name, spec in specs.items()}
        for slot in self.camera_slots.values():
            slot.take_rate_change()  # the process starts at these rates
        self._buffers = {name: FrameBuffers.allocate(spec, context) for name, spec in specs.items()}
        self._connection, child_end = context.Pipe(duplex=True)
        self._child_end: Connection | None = child_end
        self._process = context.Process(
            target=serve,
            args=(
                child_end,
                ProcessArgs(
                    settings,
                    seed,
                    realtime,
                    np.asarray(start_joints, dtype=float),
                    rates,
                    specs,
                    _known_caches(),
                    prepare_assets(),
                ),
                self._halt_flag,
                self._buffers,
            ),
            name="feedd-sim-physics",
            daemon=True,
        )
        self._jobs: queue.SimpleQueue[_Job | None] = queue.SimpleQueue()
        self._submit_lock = threading.Lock()  # no job can slip in behind the stop marker
        self._thread = threading.Thread(target=self._run, name="feedd-sim-io", daemon=True)
        self._ready: concurrent.futures.Future[None] = concurrent.futures.Future()
        self._fault: str | None = None
        self._closed = False
        self._now = 0.0
        self._truth: TruthSnapshot | None = None
        self._gripper_pending: dict[int, GripperCommand] = {}
        self._gripper_ids = 0

    # --- lifecycle -------------------------------------------------------------------------

    def start(self) -> concurrent.futures.Future[None]:
        """Start the process and its I/O thread; the future completes when the world is built."""
        self._thread.start()
        return self._ready

    async def started(self) -> None:
        await asyncio.wrap_future(self.start())

    def close(self) -> None:
        """Stop the process and the thread. Idempotent; safe from any thread but the engine's."""
        with self._submit_lock:
            if self._closed:
                return
            self._closed = True
            self._jobs.put(None)
        self.watchdog.close()
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(timeout=_CLOSE_TIMEOUT_S)
        self._stop_process()

    def _stop_process(self) -> None:
        if self._process.pid is None:
            return
        self._process.join(timeout=_CLOSE_TIMEOUT_S)
        if self._process.is_alive():
            log.warning("the physics process did not stop; killing it")
            self._process.kill()
            self._process.join(timeout=_CLOSE_TIMEOUT_S)
        self._connection.close()

    @property
    def pid(self) -> int | None:
        """The physics process's id (None before it started)."""
        return self._process.pid

    # --- jobs ------------------------------------------------------------------------------

    def _submit(self, job: Callable[[], T]) -> concurrent.futures.Future[T]:
        future: concurrent.futures.Future[T] = concurrent.futures.Future()
        with self._submit_lock:
            if not (self._closed or self._fault is not None):
                # Queued counts as busy (the thread may start it late on a loaded machine): the daemon
                # is waiting on the sim. Busy ends when the job does, not when the loop wakes to it.
                self.watchdog.busy_begin()
                self._jobs.put(_Job(job, future))
                return future
        future.set_exception(DriverError(self.health().detail or "the simulation is stopped"))
        return future

    def _operation(
        self, function: Callable[..., T], args: tuple[Any, ...], kwargs: dict[str, Any]
    ) -> Callable[[], T]:
        qualname = getattr(function, "__qualname__", "")
        if "<lambda>" in qualname or "<locals>" in qualname:
            raise DriverError(
                f"{qualname!r} cannot run in the physics process: pass a module-level function "
                "fn(world, *args) (a named operation, see sim/operations.py), not a closure"
            )

        def job() -> T:
            reply = self._exchange(OperationRequest(function, args, kwargs))
            if not isinstance(reply, OperationResult):
                raise DriverError(f"the physics process answered an operation with {type(reply).__name__}")
            value: T = reply.value
            return value

        return job

    async def run(self, function: Callable[..., T], *args: Any, **kwargs: Any) -> T:
        """Run the named operation ``function(world, *args, **kwargs)`` in the physics process and
        await its result (which must pickle)."""
        return await asyncio.wrap_future(self._submit(self._operation(function, args, kwargs)))

    def call(self, function: Callable[..., T], *args: Any, **kwargs: Any) -> T:
        """Blocking version of ``run`` for scripts without an event loop."""
        return self._submit(self._operation(function, args, kwargs)).result()

    async def advance(self, dt: float) -> None:
        await asyncio.wrap_future(self._submit(functools.partial(self._advance, dt)))

    def advance_blocking(self, dt: float) -> None:
        self._submit(functools.partial(self._advance, dt)).result()

    # --- what the controller's side reads -------------------------------------------------

    def now(self) -> float:
        return self._now

    def truth(self) -> TruthSnapshot:
        if self._truth is None:
            raise DriverError("the simulation has not started")
        return self._truth

    def health(self) -> HealthReport:
        if self._fault is not None:
            return HealthReport(Health.FAULT, self._fault)
        if self._closed:
            return HealthReport(Health.DISCONNECTED, "the simulation was closed")
        if not self._ready.done():
            return HealthReport(Health.DEGRADED, "the simulation is starting")
        return HealthReport(Health.OK)

    # --- the I/O thread ---------------------------------------------------------------------

    def _advance(self, dt: float) -> None:
        slots = self.arm_slots
        with slots.lock:
            target, halted, hold = slots.target.copy(), slots.halted, slots.hold_pending
            slots.hold_pending = False
            command, slots.gripper_command = slots.gripper_command, None
        gripper = None
        if command is not None:
            self._gripper_ids += 1
            self._gripper_pending[self._gripper_ids] = command
            gripper = GripperRequest(self._gripper_ids, command.kind, command.width, command.force)
        rates: dict[str, float] = {}
        stalls: dict[str, float] = {}
        for name, slot in self.camera_slots.items():
            rate, changed = slot.take_rate_change()
            if changed:
                rates[name] = rate
            stall = slot.take_stall()
            if stall > 0:
                stalls[name] = stall
        reply = self._exchange(AdvanceRequest(dt, target, halted, hold, gripper, rates, stalls))
        if not isinstance(reply, WorldState):
            raise DriverError(f"the physics process answered advance with {type(reply).__name__}")

    def _exchange(self, request: object) -> object:
        """Send one request and wait for its reply; a reply of world state is copied into the slots."""
        try:
            self._connection.send(request)
            reply = self._connection.recv()
        except (EOFError, OSError, BrokenPipeError) as error:
            raise self._died(error) from error
        if isinstance(reply, Failure):
            if reply.error is not None:
                raise reply.error
            raise DriverError(f"in the physics process: {reply.text}")
        if isinstance(reply, WorldState):
            self._take(reply)
        return reply

    def _take(self, state: WorldState) -> None:
        slots = self.arm_slots
        with slots.lock:
            slots.state = state.joints
            slots.setpoint = state.setpoint
            slots.gripper = state.gripper
        for command_id, result in state.gripper_done:
            command = self._gripper_pending.pop(command_id, None)
            if command is not None:
                command.done(result)
        for note in state.frames:
            self.camera_slots[note.camera].publish(self._buffers[note.camera].read(note))
        self._truth = state.truth
        self._now = state.now

    def _died(self, error: BaseException) -> DriverError:
        self._process.join(timeout=1.0)
        code = self._process.exitcode
        with self._submit_lock:
            self._fault = (
                f"the physics process died (exit code {code}); the arm is halted: restart the daemon "
                "for a new simulation"
            )
        self.arm_slots.halt()
        log.error("%s (%r)", self._fault, error)
        return DriverError(self._fault)

    def _run(self) -> None:
        try:
            self._process.start()
        except BaseException as error:
            self._fail_start(f"the simulation failed to start: {error!r}")
            return
        assert self._child_end is not None
        self._child_end.close()  # ours is the other end; the process's death must close the pipe
        self._child_end = None
        try:
            if not self._connection.poll(_START_TIMEOUT_S):
                raise TimeoutError(f"no world after {_START_TIMEOUT_S:.0f} s")
            first = self._connection.recv()
        except BaseException as error:
            self._process.kill()
            self._fail_start(f"the simulation failed to start: {error!r}")
            return
        if isinstance(first, Failure):
            self._fail_start(f"the simulation failed to start: {first.text}")
            return
        assert isinstance(first, Ready)
        _learn_caches(first.caches)
        self._take(first.state)
        self._ready.set_result(None)
        try:
            while True:
                item = self._jobs.get()
                if item is None:
                    break
                try:
                    if item.future.set_running_or_notify_cancel():
                        item.future.set_result(item.run())
                except BaseException as error:
                    item.future.set_exception(error)
                finally:
                    self.watchdog.busy_end()
        finally:
            self._fail_gripper()
            if self._fault is None:
                with contextlib.suppress(OSError):
                    self._connection.send(None)
            self._fail_pending()

    def _fail_start(self, reason: str) -> None:
        with self._submit_lock:
            self._fault = reason
        self._ready.set_exception(DriverError(reason))
        self._fail_pending()

    def _fail_gripper(self) -> None:
        failed = dataclasses.replace(self.arm_slots.gripper, result=GripResult.FAILED)
        for command in self._gripper_pending.values():
            command.done(failed)
        self._gripper_pending.clear()

    def _fail_pending(self) -> None:
        while True:
            try:
                item = self._jobs.get_nowait()
            except queue.Empty:
                return
            if item is None:
                continue
            self.watchdog.busy_end()
            if item.future.set_running_or_notify_cancel():
                item.future.set_exception(DriverError("the simulation was closed"))
