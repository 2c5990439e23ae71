"""The one thread that owns the PyBullet world.

Everything that touches the world client runs here, as a job from a queue: the event loop submits
"advance dt" and awaits an asyncio future that the thread completes (``asyncio.wrap_future``
resolves it through ``loop.call_soon_threadsafe``). Between jobs the world does not move: in fast
mode time passes only inside ``advance``; in real-time mode ``advance`` also sleeps so that sim time
never runs ahead of wall time.

Note on the GIL: PyBullet does not release it, so while the thread is inside a render (~50 ms)
or a physics step (a few ms) no other Python code runs; the event loop is never blocked by
*waiting* on the world, but it can be delayed by one such call. The benchmark prints the figure.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import queue
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, TypeVar

import numpy as np

from feedd.drivers.protocol import DriverError, FloatArray, Health, HealthReport
from sim.arm import ArmSlots, CommandWatchdog
from sim.cameras import CameraSlot
from sim.scene import SimWorld, TruthSnapshot, scene_camera_spec, spoon_camera_spec, workspace_camera_spec
from sim.settings import SimSettings

T = TypeVar("T")


@dataclass(frozen=True)
class _Job:
    run: Callable[[SimWorld], Any]
    future: concurrent.futures.Future[Any]


_STOP = None  # the queue's end marker


class SimEngine:
    def __init__(self, settings: SimSettings, seed: int, realtime: bool, start_joints: FloatArray) -> None:
        self.settings = settings
        self.seed = seed
        self.realtime = realtime
        self.arm_slots = ArmSlots(np.asarray(start_joints, dtype=float))
        # The physics steps only inside our own advance jobs: waiting on them is not silence.
        self.watchdog = CommandWatchdog(self.arm_slots, exclude_busy=True)
        self.camera_slots = {
            "scene": CameraSlot(scene_camera_spec(settings), settings.scene_camera.rate_hz),
            "spoon": CameraSlot(spoon_camera_spec(settings), settings.spoon_camera.rate_hz),
            "workspace": CameraSlot(workspace_camera_spec(settings), settings.workspace_camera.rate_hz),
        }
        self._jobs: queue.SimpleQueue[_Job | None] = queue.SimpleQueue()
        self._submit_lock = threading.Lock()  # no job can slip in behind the stop marker
        self._thread = threading.Thread(target=self._run, name="feedd-sim-physics", daemon=True)
        self._ready: concurrent.futures.Future[None] = concurrent.futures.Future()
        self._fault: str | None = None
        self._closed = False
        self._now = 0.0
        self._truth: TruthSnapshot | None = None

    # --- lifecycle -------------------------------------------------------------------------

    def start(self) -> concurrent.futures.Future[None]:
        """Start the thread; the future completes when the world is built (about a second)."""
        self._thread.start()
        return self._ready

    async def started(self) -> None:
        await asyncio.wrap_future(self.start())

    def close(self) -> None:
        """Stop the thread and disconnect the world. Idempotent; safe from any thread but the engine's."""
        with self._submit_lock:
            if self._closed:
                return
            self._closed = True
            self._jobs.put(_STOP)
        self.watchdog.close()
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(timeout=10.0)

    # --- jobs ------------------------------------------------------------------------------

    def submit(self, job: Callable[[SimWorld], T]) -> concurrent.futures.Future[T]:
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

    async def run(self, job: Callable[[SimWorld], T]) -> T:
        """Run ``job`` on the world in the engine thread and await its result."""
        return await asyncio.wrap_future(self.submit(job))

    def call(self, job: Callable[[SimWorld], T], timeout: float | None = None) -> T:
        """Blocking version of ``run`` for scripts without an event loop."""
        return self.submit(job).result(timeout)

    def _advance_job(self, dt: float) -> Callable[[SimWorld], None]:
        def job(world: SimWorld) -> None:
            world.advance(dt)
            self._truth = world.truth
            self._now = world.clock_time

        return job

    async def advance(self, dt: float) -> None:
        await self.run(self._advance_job(dt))

    def advance_blocking(self, dt: float) -> None:
        self.call(self._advance_job(dt))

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

    # --- the thread ------------------------------------------------------------------------

    def _run(self) -> None:
        try:
            world = SimWorld(self.settings, self.seed, self.arm_slots, self.camera_slots, self.realtime)
        except BaseException as error:
            with self._submit_lock:
                self._fault = f"the simulation failed to start: {error!r}"
            self._ready.set_exception(DriverError(self._fault))
            self._fail_pending()
            return
        self._truth = world.truth
        self._ready.set_result(None)
        try:
            while True:
                item = self._jobs.get()
                if item is None:
                    break
                try:
                    if item.future.set_running_or_notify_cancel():
                        item.future.set_result(item.run(world))
                except BaseException as error:
                    item.future.set_exception(error)
                finally:
                    self.watchdog.busy_end()
        finally:
            world.close()
            self._fail_pending()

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
