"""The ticker that owns time, and the motion runner (one motion at a time).

Each tick steps the active motion (planner + one joint command, or a heartbeat when nothing moves:
the driver's watchdog hears from the loop every tick), runs the runtime's after-tick checks (a halt it
did not ask for, a new scene frame), advances the clock by one tick and wakes whatever waits on it.

Lockstep (fast mode) is repeatable: vision started in tick N runs while the world advances (the
physics is another process, so the two overlap on two cores) and the next tick's control step waits
for it. Whatever the machine's load, a result is used at the same tick, so the same seed and config
give the same meal. Work started off the loop is held by ``off_loop``; a job that starts a chain of
such work holds the clock from its creation (``hold``).
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import logging
import time
from collections.abc import Awaitable, Callable
from typing import Any, TypeVar

import numpy as np

from feedd.config import Config
from feedd.drivers.protocol import Driver, DriverError, DriverHalted
from feedd.errors import SafetyFault
from feedd.events import EventBus, EventKind
from feedd.motion.motion import Motion, MotionStep
from feedd.runtime.timers import ClockTimers

log = logging.getLogger(__name__)
T = TypeVar("T")

# Real-time ticks later than this re-anchor their schedule (as the sim's pacer does): a stall is
# counted once at its size, not again as lag on every tick after it.
LAG_REANCHOR_S = 0.1
# A driver whose clock cannot advance is retried this often (wall time), not in a busy loop.
DEAD_CLOCK_RETRY_S = 0.2


# Lockstep's settling yields at most this many times a tick: a task that yields forever (a bug) must
# not stop the clock.
_MAX_QUIESCE_YIELDS = 1000


async def _quiesce() -> None:
    """Yield until no other callback is ready to run: every task that can go on without time passing
    or a thread finishing has reached its next wait. Without it, a chain of a few loop iterations (a
    state change, the event to a subscriber, its command, the next step's first motion) finished
    before or after the tick depending on how fast the sim's reply came back: the machine's load
    leaked into the meal. asyncio does not publish its ready queue; the default loop's ``_ready`` is
    read where it exists, else a fixed number of yields stands in for it."""
    loop = asyncio.get_running_loop()
    ready = getattr(loop, "_ready", None)
    for _ in range(_MAX_QUIESCE_YIELDS if ready is not None else 50):
        await asyncio.sleep(0)
        if ready is not None and not ready:
            return


def _percentile(values: collections.deque[float], q: float) -> float:
    return float(np.percentile(np.fromiter(values, dtype=float), q)) if values else 0.0


class ControlLoop:
    def __init__(
        self,
        driver: Driver,
        config: Config,
        bus: EventBus,
        timers: ClockTimers,
        *,
        lockstep: bool,
        after_tick: Callable[[DriverError | None], Awaitable[None]],
    ) -> None:
        self.driver = driver
        self.config = config
        self.bus = bus
        self.clock = driver.clock
        self.timers = timers
        self.lockstep = lockstep
        self._after_tick = after_tick
        self.tick_count = 0
        self.tick_overruns = 0
        self.tick_seconds: collections.deque[float] = collections.deque(maxlen=3600)  # wall s per tick
        # How late each tick woke against its wall-time schedule (real time only: lockstep has none).
        self.tick_lag: collections.deque[float] = collections.deque(maxlen=3600)
        self.tick_lag_max = 0.0
        self.tick_late = 0  # ticks that woke more than one period late
        self._motion: Motion | None = None
        self.motion_ended_tick = -(10**9)  # the tick the last motion ended or was stopped
        self._motion_done: asyncio.Future[MotionStep] | None = None
        self._holds: set[asyncio.Future[Any]] = set()
        # Set while the world stands still between advances (lockstep): work that finished off the loop
        # while the world stepped resumes only once the step is over, so it sees the new clock time
        # whether its thread was quicker than the physics or not.
        self._world_still = asyncio.Event()
        self._world_still.set()
        self._ticker: asyncio.Task[None] | None = None
        self._running = False

    # ------------------------------------------------------------------ the ticker

    def start(self) -> None:
        self._running = True
        self._ticker = asyncio.create_task(self._tick_loop(), name="feedd-ticker")

    def stop_ticking(self) -> None:
        """The ticker ends at its next turn (shutdown: before the step tasks are cancelled)."""
        self._running = False

    async def stop(self) -> None:
        self._running = False
        if self._ticker is not None:
            self._ticker.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await self._ticker
        self._world_still.set()  # no step is under way any more: nothing waits for one to end

    async def _tick_loop(self) -> None:
        dt = 1.0 / self.config.control.tick_hz
        due: float | None = None  # wall time this tick should wake (real time only)
        while self._running:
            if self.lockstep:
                await self._settle()  # vision started last tick is in before this tick decides
            started = time.perf_counter()  # measures lateness and the tick's cost, never drives timing
            if not self.lockstep:
                due = started if due is None else due
                self._count_lag(started - due, dt)
                due = started + dt if started - due > LAG_REANCHOR_S else due + dt
            driver_error: DriverError | None = None
            try:
                self._control_tick()
            except DriverError as err:  # the link to the arm: fault with the driver's reason
                driver_error = err
                self._motion_finished(None, error=err)
            except Exception as err:  # a bug in a motion must stop the arm, not the daemon
                log.exception("control tick failed")
                self._motion_finished(None, error=err)
            spent = time.perf_counter() - started
            self.tick_seconds.append(spent)
            if spent > dt:
                self.tick_overruns += 1
            await self._after_tick(driver_error)
            if self.lockstep:
                await _quiesce()  # what this tick woke runs to its next wait (and takes its holds) first
            self._world_still.clear()
            try:
                await self.clock.advance(dt)
            except DriverError as err:  # no clock (the sim's process died): a fault; keep serving commands
                self._world_still.set()
                self._motion_finished(None, error=err)
                await self._after_tick(err)
                await asyncio.sleep(DEAD_CLOCK_RETRY_S)
                continue
            self.tick_count += 1
            self.timers.fire()
            # After the timers: what waited on them and what finished off the loop during the step wake
            # in the same order as work that finishes after it.
            self._world_still.set()
            await asyncio.sleep(0)

    def _count_lag(self, lag: float, dt: float) -> None:
        lag = max(0.0, lag)
        self.tick_lag.append(lag)
        self.tick_lag_max = max(self.tick_lag_max, lag)
        if lag > dt:
            self.tick_late += 1

    async def _settle(self) -> None:
        """Lockstep: wait until no held work is left and what it woke has run to its next wait (a
        result's consumer may start the next link of a chain). The watchdog hears from us meanwhile."""
        beat = self.config.control.watchdog_s / 3
        while True:
            pending = [task for task in self._holds if not task.done()]
            if not pending:
                await _quiesce()
                if not any(not task.done() for task in self._holds):
                    return
                continue
            await asyncio.wait(pending, timeout=beat)
            with contextlib.suppress(DriverError):  # the next tick reports a lost link
                self.driver.arm.heartbeat()

    def hold(self, task: asyncio.Future[Any]) -> None:
        """In lockstep the clock does not move past the next tick until ``task`` is done."""
        self._holds.add(task)
        task.add_done_callback(self._holds.discard)

    async def world_still(self) -> None:
        """Lockstep: return once no step is under way (at once in real time). A command that arrives
        while the world steps acts after the step, at a tick boundary, with the clock as its stamp:
        which side of a step it landed on would otherwise depend on how fast the step ran."""
        if self.lockstep:
            await self._world_still.wait()

    async def off_loop(self, fn: Callable[..., T], *args: Any) -> T:
        """Run blocking work in a thread; in lockstep the clock waits for it (repeatable runs)."""
        task = asyncio.ensure_future(asyncio.to_thread(fn, *args))
        self.hold(task)
        result = await task
        if self.lockstep:
            await self._world_still.wait()
        return result

    def loop_health(self) -> dict[str, Any]:
        """Tick metrics: compute time per tick, and how late ticks woke (real time; lockstep has no
        schedule to be late against, so its lag is 0 and ``lag_basis`` says so)."""
        return {
            "tick_hz": self.config.control.tick_hz,
            "ticks": self.tick_count,
            "tick_overruns": self.tick_overruns,
            "tick_late": self.tick_late,
            "lag_basis": "none" if self.lockstep else "wall",
            "lag_p50_s": round(_percentile(self.tick_lag, 50), 6),
            "lag_p99_s": round(_percentile(self.tick_lag, 99), 6),
            "lag_max_s": round(self.tick_lag_max, 6),
            "tick_compute_p50_s": round(_percentile(self.tick_seconds, 50), 6),
            "tick_compute_max_s": round(max(self.tick_seconds, default=0.0), 6),
            "watchdog_s": self.config.control.watchdog_s,
        }

    # ------------------------------------------------------------------ the motion runner

    @property
    def motion(self) -> Motion | None:
        """The motion being run, if any."""
        return self._motion

    def _control_tick(self) -> None:
        motion = self._motion
        if motion is None:
            self.driver.arm.heartbeat()  # idle: the watchdog must still hear from the loop every tick
            return
        q = self.driver.arm.joint_state().positions
        step = motion.step(q, self.clock.now())
        if self.driver.arm.halted:
            self._motion_finished(step, error=DriverHalted("the arm is halted"))
            return
        if step.done:
            self.driver.arm.heartbeat()
        else:
            self.driver.arm.command_joints(step.q_command)
        if self.tick_count % self.config.control.motion_event_every == 0 or step.done:
            self.bus.publish(EventKind.MOTION, **step.as_event_data())
        if step.done:
            self._motion_finished(step)

    def _motion_finished(self, step: MotionStep | None, error: BaseException | None = None) -> None:
        fut = self._motion_done
        if self._motion is not None:
            self.motion_ended_tick = self.tick_count
        self._motion = None
        self._motion_done = None
        if fut is None or fut.done():
            return
        if error is not None:
            fut.set_exception(error)
        elif step is not None:
            fut.set_result(step)

    async def move(self, motion: Motion) -> MotionStep:
        """Run one motion to its end; one motion at a time."""
        if self._motion is not None:
            raise SafetyFault("a motion is already running")
        fut: asyncio.Future[MotionStep] = asyncio.get_running_loop().create_future()
        self._motion, self._motion_done = motion, fut
        try:
            return await fut
        except asyncio.CancelledError:
            if self._motion is motion:
                self._motion, self._motion_done = None, None
                self.motion_ended_tick = self.tick_count
            raise

    def stop_motion(self) -> None:
        """Stop commanding: the arm holds at its measured position."""
        if self._motion_done is not None and not self._motion_done.done():
            self._motion_done.cancel()
        if self._motion is not None:
            self.motion_ended_tick = self.tick_count
        self._motion, self._motion_done = None, None
        if not self.driver.arm.halted:
            with contextlib.suppress(DriverError):  # halted or link lost: nothing to hold with
                self.driver.arm.command_joints(self.driver.arm.joint_state().positions)
