"""The meal controller: the command router, the control ticker, and the steps of the feed flow.

One ticker task owns time: each tick it steps the active motion (planner + one joint command), then
advances the clock by one tick (the sim steps its physics and renders the cameras that are due), then
wakes whatever waits on the clock. Steps of the flow (scoop, check, deliver, wait, retreat) are tasks
the controller owns; the state machine (machine.py) only decides which step may run. E-stop bypasses
everything: it halts the driver first, then tells the machine.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import hashlib
import logging
import math
import time
import uuid
from collections.abc import Awaitable, Callable, Coroutine
from dataclasses import dataclass, field
from typing import Any, TypeVar

import numpy as np
from transitions.core import MachineError
from transitions.extensions.asyncio import AsyncMachine

from feedd.commands import Command, CommandKind, CommandResult, CommandSource
from feedd.config import Autonomy, Config, MealSettings, parse_meal_settings
from feedd.drivers.protocol import Driver, DriverError, DriverHalted, FloatArray, Frame
from feedd.errors import FeeddError, MotionLocked, SafetyFault
from feedd.events import EventBus, EventKind
from feedd.meal.evaluation import TruthProbe
from feedd.meal.machine import (
    BUSY,
    DESCRIPTIONS,
    FEED_TRANSITIONS,
    GATED_STEPS,
    MOVING,
    NOT_YET,
    TRIGGER_COMMANDS,
    State,
    refusal_reason,
)
from feedd.meal.timers import ClockTimers
from feedd.motion.delivery import DeliveryGeometry, pose_in_front, tracking_goal
from feedd.motion.limits import SpeedProfile, Workspace
from feedd.motion.motion import GoalProvider, Motion, MotionParams, MotionResult, MotionStep, fixed_goal
from feedd.motion.rotations import matrix_to_quat
from feedd.motion.scoop import ScoopDemo, ScoopPointPolicy, ScoopReplay, choose_scoop_point, load_scoop_demo
from feedd.store.records import ResumableMeal
from feedd.vision.mouth import MouthEstimate, MouthFinder
from feedd.vision.spoon import (
    SpoonCalibration,
    SpoonCalibrationParams,
    SpoonCheck,
    SpoonCheckParams,
    calibrate_spoon,
    check_spoon,
)

log = logging.getLogger(__name__)
T = TypeVar("T")

# At start the arm counts as at home within these (a restart finds it wherever the crash left it).
HOME_JOINT_TOLERANCE_RAD = 0.02  # about 1 degree on any joint
HOME_TOOL_TOLERANCE_M = 0.01
DISPLACED_NOTICE = "the arm is away from home: the first motion backs off slowly"
# The first motion from an unknown pose: near the face it crawls (a person may be right there).
RECOVERY_NEAR_MPS = 0.03
# Real-time ticks later than this re-anchor their schedule (as the sim's pacer does): a stall is
# counted once at its size, not again as lag on every tick after it.
LAG_REANCHOR_S = 0.1
# A scene camera whose pixels stay bit-identical while the spoon moved this far near the face is
# frozen (the spoon is in its view there, so the image must change; a still scene may repeat itself).
FROZEN_SCENE_MOTION_M = 0.02
FROZEN_SCENE_NEAR_FACE_M = 0.3
ESTOPPED_REASON = "the emergency stop arrived while this command was being taken; it was not carried out"


def _frame_digest(frame: Frame) -> bytes:
    """A digest of the frame's pixels: a real sensor never repeats itself bit for bit."""
    h = hashlib.blake2b(frame.rgb.tobytes(), digest_size=16)
    if frame.depth is not None:
        h.update(frame.depth.tobytes())
    return h.digest()


def _percentile(values: collections.deque[float], q: float) -> float:
    return float(np.percentile(np.fromiter(values, dtype=float), q)) if values else 0.0


class _FsmModel:
    """The object transitions decorates with ``state`` and ``trigger``; kept apart for type checking."""

    state: str
    trigger: Callable[..., Awaitable[bool]]


@dataclass
class MealRun:
    meal_id: str
    food: str
    started: float
    bite_index: int = 0  # the bite in progress (1-based) or the last one
    bites_taken: int = 0
    attempt: int = 0  # scoops for the current bite
    bite_started: float = 0.0
    bite_path_m: float = 0.0
    meal_path_m: float = 0.0
    last_check: SpoonCheck | None = None
    spoon_checked: bool = False
    bite_result: str = ""
    grams: list[float] = field(default_factory=list)


class MealController:
    def __init__(
        self,
        driver: Driver,
        config: Config,
        bus: EventBus,
        *,
        lockstep: bool,
        probe: TruthProbe | None = None,
        scoop_demo: ScoopDemo | None = None,
        resumable: ResumableMeal | None = None,
    ) -> None:
        self.driver = driver
        self.config = config
        self.settings: MealSettings = config.meal
        self.bus = bus
        self.clock = driver.clock
        self.timers = ClockTimers(self.clock.now)
        self.lockstep = lockstep
        self.probe = probe
        self.scoop_demo = scoop_demo or load_scoop_demo()
        self.rng = np.random.default_rng(config.driver.seed)
        self.kin = driver.arm.kinematics
        self.workspace = Workspace(
            lower=config.safety.workspace_min,
            upper=config.safety.workspace_max,
            base_keepout_radius=config.safety.base_keep_away_m,
        )
        self.home_q = np.array(config.poses.home_joints, dtype=float)
        self.mouth_finder = MouthFinder()
        self.spoon_cal: SpoonCalibration | None = None
        self.meal: MealRun | None = None
        self.pending: State | None = None  # the step a go starts from awaiting_go
        self.paused_from: State | None = None
        self.displaced = False  # the arm may be away from home (after a reset)
        self.food_sunk_m = 0.0  # how far the food surface has sunk below the taught scoop centre
        self.fault_message = ""
        self.estop_source = ""
        self.tick_count = 0
        self.tick_overruns = 0
        self.tick_seconds: collections.deque[float] = collections.deque(maxlen=3600)  # wall s per tick
        # How late each tick woke against its wall-time schedule (real time only: lockstep has none).
        self.tick_lag: collections.deque[float] = collections.deque(maxlen=3600)
        self.tick_lag_max = 0.0
        self.tick_late = 0  # ticks that woke more than one period late
        self.resumable = resumable  # the meal a crash interrupted, offered by resume_meal
        self.displaced_notice: str | None = None
        # Bumped (first thing) by every e-stop: a command or step that awaited across one is void.
        self._estop_generation = 0
        self._halt_expected = True  # the controller halted the arm itself (or has not enabled it yet)
        self.scene_frozen = False
        self._scene_digest: bytes | None = None
        self._scene_still_tool: FloatArray | None = None

        self._fsm = _FsmModel()
        self._machine = AsyncMachine(
            model=self._fsm, states=[s.value for s in State], initial=State.IDLE.value, auto_transitions=False
        )
        for t in FEED_TRANSITIONS:
            kwargs: dict[str, Any] = {}
            if t.condition:
                kwargs["conditions"] = [self._predicate(t.condition)]
            self._machine.add_transition(
                t.trigger, [s.value for s in t.source], t.dest.value if t.dest else None, **kwargs
            )
        self._fire_lock = asyncio.Lock()
        self._motion: Motion | None = None
        self._motion_done: asyncio.Future[MotionStep] | None = None
        self._step_task: asyncio.Task[None] | None = None
        self._auto_task: asyncio.Task[None] | None = None
        self._holds: set[asyncio.Task[Any]] = set()
        self._ticker: asyncio.Task[None] | None = None
        self._perception_job: asyncio.Task[None] | None = None
        self._last_scene_seq = -1
        self._running = False

    # ------------------------------------------------------------------ lifecycle

    @property
    def state(self) -> State:
        return State(self._fsm.state)

    @property
    def moving(self) -> bool:
        return self.state in MOVING

    async def start(self, *, arm_watchdog: bool = True) -> None:
        """Enable the arm and start ticking. ``arm_watchdog=False`` leaves the driver's watchdog off
        until ``arm_watchdog()``: the daemon arms it once its inputs are up (an input's start may block
        the loop, and nothing can ask for motion before then)."""
        if arm_watchdog:
            self.arm_watchdog()
        await self.driver.arm.enable()
        self._halt_expected = False
        self._check_start_pose()
        self._set_camera("scene", self.config.vision.scene_rate_hz)
        self._set_camera("spoon", 0.0)
        self._running = True
        self._ticker = asyncio.create_task(self._tick_loop(), name="feedd-ticker")
        self._publish_state(State.IDLE, "start")

    def arm_watchdog(self) -> None:
        """From now on the driver halts the arm after ``control.watchdog_s`` without a command."""
        self.driver.arm.set_watchdog(self.config.control.watchdog_s)

    def _away_from_home(self) -> tuple[float, float]:
        """(largest joint distance in rad, tool distance in m) from the home pose, as measured now."""
        q = self.driver.arm.joint_state().positions
        joint = float(np.max(np.abs(q - self.home_q)))
        tool = float(np.linalg.norm(self.kin.tool_pose(q)[:3, 3] - self.kin.tool_pose(self.home_q)[:3, 3]))
        return joint, tool

    def _check_start_pose(self) -> None:
        """A restart finds the arm where the crash left it (maybe at the mouth), never assume home."""
        joint, tool = self._away_from_home()
        if joint <= HOME_JOINT_TOLERANCE_RAD and tool <= HOME_TOOL_TOLERANCE_M:
            return
        self.displaced = True
        self.displaced_notice = DISPLACED_NOTICE
        log.warning("arm found %.3f m (%.3f rad) from home at start: %s", tool, joint, DISPLACED_NOTICE)
        self.bus.publish(
            EventKind.FAULT,
            code="arm_away_from_home",
            message=f"{DISPLACED_NOTICE} (tool {tool:.3f} m from home)",
            state=self.state.value,
            meal_id=None,
        )

    async def stop(self) -> None:
        """Halt the arm and stop every task (shutdown: inputs stop first, the driver closes after)."""
        self._halt_expected = True
        self.driver.arm.halt()
        self._running = False
        for task in (self._step_task, self._auto_task, self._perception_job, self._ticker):
            if task is not None:
                task.cancel()
                with contextlib.suppress(asyncio.CancelledError, Exception):
                    await task
        if self.meal is not None:
            self._end_meal_record("shutdown")

    # ------------------------------------------------------------------ the ticker

    async def _tick_loop(self) -> None:
        dt = 1.0 / self.config.control.tick_hz
        due: float | None = None  # wall time this tick should wake (real time only)
        while self._running:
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
            await self._check_arm(driver_error)
            self._poll_scene()
            if self.lockstep and self._holds:
                await self._wait_for_holds()
            await self.clock.advance(dt)
            self.tick_count += 1
            self.timers.fire()
            await asyncio.sleep(0)

    def _count_lag(self, lag: float, dt: float) -> None:
        lag = max(0.0, lag)
        self.tick_lag.append(lag)
        self.tick_lag_max = max(self.tick_lag_max, lag)
        if lag > dt:
            self.tick_late += 1

    async def _wait_for_holds(self) -> None:
        """Lockstep: the clock waits for vision (repeatable runs), and the watchdog hears from us."""
        beat = self.config.control.watchdog_s / 3
        while pending := [task for task in self._holds if not task.done()]:
            await asyncio.wait(pending, timeout=beat)
            with contextlib.suppress(DriverError):  # the next tick reports a lost link
                self.driver.arm.heartbeat()

    async def _check_arm(self, error: DriverError | None) -> None:
        """A halt the controller did not ask for (the driver's watchdog, a lost link) is a fault: the
        machine stops with the driver's reason and nothing resumes by itself."""
        if self._halt_expected or self.state in (State.ESTOPPED, State.FAULT):
            return
        if error is None and not self.driver.arm.halted:
            return
        try:
            detail = self.driver.arm.health().detail
        except Exception as err:  # a driver that cannot even say why
            detail = str(err)
        reason = str(error) if error is not None and not isinstance(error, DriverHalted) else detail
        self._cancel_step()
        await self._fault(SafetyFault(f"the driver stopped the arm: {reason or 'halted'}"))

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
        self._motion = None
        self._motion_done = None
        if fut is None or fut.done():
            return
        if error is not None:
            fut.set_exception(error)
        elif step is not None:
            fut.set_result(step)

    async def _move(self, motion: Motion) -> MotionStep:
        """Run one motion to its end; one motion at a time."""
        if self._motion is not None:
            raise SafetyFault("a motion is already running")
        fut: asyncio.Future[MotionStep] = asyncio.get_running_loop().create_future()
        self._motion, self._motion_done = motion, fut
        try:
            step = await fut
        except asyncio.CancelledError:
            if self._motion is motion:
                self._motion, self._motion_done = None, None
            raise
        if self.meal is not None:
            self.meal.bite_path_m += step.path_length
            self.meal.meal_path_m += step.path_length
        return step

    def _stop_motion(self) -> None:
        """Stop commanding: the arm holds at its measured position."""
        if self._motion_done is not None and not self._motion_done.done():
            self._motion_done.cancel()
        self._motion, self._motion_done = None, None
        if not self.driver.arm.halted:
            with contextlib.suppress(DriverError):  # halted or link lost: nothing to hold with
                self.driver.arm.command_joints(self.driver.arm.joint_state().positions)

    # ------------------------------------------------------------------ perception

    async def _off_loop(self, fn: Callable[..., T], *args: Any) -> T:
        """Run blocking vision work in a thread; in lockstep the clock waits for it (repeatable runs)."""
        task = asyncio.ensure_future(asyncio.to_thread(fn, *args))
        self._holds.add(task)
        try:
            return await task
        finally:
            self._holds.discard(task)

    def _set_camera(self, name: str, hz: float) -> None:
        camera = self.driver.cameras.get(name)
        if camera is not None:
            camera.set_rate(hz)

    def _poll_scene(self) -> None:
        """Feed each new scene frame to the mouth finder, one at a time, never blocking the tick."""
        if self._perception_job is not None and not self._perception_job.done():
            return
        camera = self.driver.cameras.get("scene")
        frame = camera.latest() if camera else None
        if frame is None or frame.sequence == self._last_scene_seq:
            return  # a stopped camera: no new frame, the estimate ages and goes stale
        self._last_scene_seq = frame.sequence
        try:
            tool = self.kin.tool_pose(self.driver.arm.joint_state().positions)[:3, 3]
        except DriverError:
            return
        self._perception_job = asyncio.create_task(self._find_mouth(frame, tool))

    def _scene_repeats(self, digest: bytes, tool: FloatArray) -> bool:
        """True when the frame brings nothing new because the camera is frozen (same pixels while the
        spoon moved in its view). A frozen camera stays frozen until its pixels change."""
        if digest != self._scene_digest or self._scene_still_tool is None:
            if self.scene_frozen:
                log.warning("scene camera delivers new pixels again")
            self._scene_digest, self._scene_still_tool, self.scene_frozen = digest, tool, False
            return False
        if self.scene_frozen:
            return True
        face = self._face_point(self.clock.now())
        near = (
            face is not None
            and max(float(np.linalg.norm(tool - face)), float(np.linalg.norm(self._scene_still_tool - face)))
            < FROZEN_SCENE_NEAR_FACE_M
        )
        if near and float(np.linalg.norm(tool - self._scene_still_tool)) > FROZEN_SCENE_MOTION_M:
            self.scene_frozen = True
            message = "the scene camera repeats one image while the spoon moves: its estimates are stale"
            log.warning(message)
            self.bus.publish(
                EventKind.FAULT,
                code="camera_frozen",
                message=message,
                state=self.state.value,
                meal_id=self.meal.meal_id if self.meal else None,
            )
            return True
        return False

    async def _find_mouth(self, frame: Frame, tool: FloatArray) -> None:
        digest = await self._off_loop(_frame_digest, frame)
        if self._scene_repeats(digest, tool):
            return  # not fed to the tracker: its estimate ages, the approach holds, then retreats
        estimate = await self._off_loop(self.mouth_finder.update, frame)
        self.bus.publish(
            EventKind.PERCEPTION,
            sensor="scene",
            found=estimate is not None,
            mouth=None if estimate is None else [round(float(v), 4) for v in estimate.position],
            method=None if estimate is None else estimate.method,
            frame_stamp=frame.stamp,
        )

    def mouth_estimate(self) -> tuple[MouthEstimate | None, float]:
        """The latest mouth estimate and its age in seconds (inf when there is none)."""
        found = self.mouth_finder.latest(self.clock.now(), max_age=math.inf)
        return found if found is not None else (None, math.inf)

    async def _fresh_frame(self, name: str, after: float) -> Frame:
        """The first frame of camera ``name`` captured after clock time ``after``."""
        camera = self.driver.cameras[name]
        while True:
            frame = camera.latest()
            if frame is not None and frame.stamp > after:
                return frame
            await self.timers.next_tick()

    async def _spoon_check(self) -> SpoonCheck:
        if self.spoon_cal is None:
            raise SafetyFault("the spoon camera is not calibrated")
        start = self.clock.now()
        checks = []
        for _ in range(self.config.vision.spoon.check_frames):
            frame = await self._fresh_frame("spoon", start)
            start = frame.stamp
            checks.append(await self._off_loop(check_spoon, self.spoon_cal, frame.rgb, self._spoon_params()))
        # the median frame by correlation: one noisy frame does not decide a re-scoop
        checks.sort(key=lambda c: c.correlation)
        check = checks[len(checks) // 2]
        self.bus.publish(
            EventKind.PERCEPTION,
            sensor="spoon",
            correlation=round(check.correlation, 4),
            enough=check.enough_food,
            empty=check.empty,
            estimated_grams=round(check.estimated_grams, 2),
            fill_ratio=round(check.fill_ratio, 3),
        )
        return check

    def _spoon_params(self) -> SpoonCheckParams:
        s = self.config.vision.spoon
        return SpoonCheckParams(
            threshold=self.settings.spoon_threshold,
            grams_intercept=s.grams_intercept,
            grams_slope=s.grams_slope,
            empty_logit_intercept=s.empty_logit_intercept,
            empty_logit_slope=s.empty_logit_slope,
        )

    # ------------------------------------------------------------------ commands (the router)

    async def submit(self, command: Command) -> CommandResult:
        before = self.state
        generation = self._estop_generation
        try:
            accepted, reason, code = await self._dispatch(command)
        except FeeddError as err:
            accepted, reason, code = False, err.message, err.code
        if command.kind is not CommandKind.ESTOP and generation != self._estop_generation:
            # An e-stop came while this command awaited: whatever it had begun was undone by the e-stop.
            accepted, reason, code = False, ESTOPPED_REASON, "estopped"
        result = CommandResult(
            command=command,
            accepted=accepted,
            state_before=before.value,
            state_after=self.state.value,
            reason=reason,
            code=code,
        )
        self.bus.publish(EventKind.COMMAND, **result.as_dict())
        if not accepted:
            log.info("refused %s from %s in %s: %s", command.kind, command.source, before, reason)
        return result

    async def _dispatch(self, command: Command) -> tuple[bool, str, str]:
        kind = command.kind
        if kind is CommandKind.ESTOP:
            await self.emergency_stop(command.source.value)
            return True, "", "ok"
        if self.state in (State.ESTOPPED, State.FAULT) and kind is not CommandKind.RESET:
            return False, refusal_reason(kind, self.state), "command_refused"
        if kind in NOT_YET:
            return False, NOT_YET[kind], "not_available"
        if kind in (CommandKind.MORE, CommandKind.LESS):
            return self._bite_size(kind)
        if kind is CommandKind.FEED:
            food = command.args.get("food")
            if food is not None and food != self.config_food:
                return (
                    False,
                    f"there is no {food} on this table (the bowl holds {self.config_food})",
                    "not_available",
                )
            kind = CommandKind.START_MEAL if self.meal is None else CommandKind.GO
        if kind not in TRIGGER_COMMANDS:
            return False, f"unknown command {kind.value}", "unknown_command"
        if kind is CommandKind.START_MEAL:
            self._meal_food = str(command.args.get("food", self.config_food))
        asked = command.args.get("meal_id")
        if kind is CommandKind.RESUME_MEAL and asked not in (None, self._resumable_id()):
            return False, f"meal {asked!r} is not the interrupted meal", "not_available"
        if kind is CommandKind.RESET:
            return await self._reset()
        state = self.state
        if not await self._fire(kind.value, source=command.source):
            return False, refusal_reason(kind, state), "command_refused"
        return True, "", "ok"

    @property
    def config_food(self) -> str:
        return str(self.driver.extras.get("food", "rice"))

    def _bite_size(self, kind: CommandKind) -> tuple[bool, str, str]:
        if self.state in BUSY:
            return False, "the bite size changes between scoops, not during one", "robot_moving"
        # Lower correlation = more food: 0.02 is about 1 g on the fitted regression.
        delta = -0.02 if kind is CommandKind.MORE else 0.02
        threshold = float(np.clip(self.settings.spoon_threshold + delta, 0.05, 0.95))
        self.update_settings({"spoon_threshold": round(threshold, 3)})
        return True, "", "ok"

    async def emergency_stop(self, source: str = "") -> None:
        """Halt first (any state, within one tick), then latch the machine in estopped.

        Everything in flight is void from the first line: a command or step awaiting across this
        sees the generation change and neither transitions nor starts a step."""
        self._estop_generation += 1
        self._halt_expected = True
        self.driver.arm.halt()
        self.estop_source = source
        self._cancel_step()
        self._stop_motion()
        await self._fire("estop")
        self._cancel_step()  # anything that slipped in while the estop waited for the machine
        self._stop_motion()

    async def _reset(self) -> tuple[bool, str, str]:
        state = self.state
        if state not in (State.ESTOPPED, State.FAULT):
            return False, refusal_reason(CommandKind.RESET, state), "command_refused"
        generation = self._estop_generation
        await self.driver.arm.enable()
        if generation != self._estop_generation:
            self.driver.arm.halt()  # an e-stop came during enable: it wins
            return False, ESTOPPED_REASON, "estopped"
        self._halt_expected = False
        self.fault_message = ""
        self.displaced = True  # the arm stopped wherever it was: the next go retreats home first
        await self._fire("reset")
        return True, "", "ok"

    def update_settings(self, changes: dict[str, Any]) -> MealSettings:
        if self.state in BUSY:
            raise MotionLocked(
                f"settings change only while the robot is not moving (now {DESCRIPTIONS[self.state]})"
            )
        merged = {**self.settings.model_dump(mode="json"), **changes}
        settings = parse_meal_settings(merged)
        self.settings = settings
        self.bus.publish(EventKind.SETTINGS, settings=settings.model_dump(mode="json"))
        return settings

    # ------------------------------------------------------------------ the machine

    def _predicate(self, name: str) -> Callable[[], bool]:
        if name.startswith("pending_is_"):
            target = State(name.removeprefix("pending_is_"))
            return lambda: self.pending is target
        if name.startswith("paused_from_"):
            target = State(name.removeprefix("paused_from_"))
            return lambda: self.paused_from is target
        table: dict[str, Callable[[], bool]] = {
            "no_meal_open": lambda: self.meal is None,
            "no_meal_open_and_resumable": lambda: self.meal is None and self.resumable is not None,
            "meal_open": lambda: self.meal is not None,
            "meal_open_and_displaced": lambda: self.meal is not None and self.displaced,
            "meal_open_and_uncalibrated": lambda: self.meal is not None and self.spoon_cal is None,
            "spoon_was_checked": lambda: self.meal is not None and self.meal.spoon_checked,
        }
        return table[name]

    async def _fire(self, trigger: str, source: CommandSource | None = None) -> bool:
        generation = self._estop_generation
        async with self._fire_lock:
            voided = trigger != "estop" and generation != self._estop_generation
            if voided:
                return False  # an e-stop came while this waited for the machine
            before = self.state
            if before is State.ESTOPPED and trigger == "estop":
                return True  # latched already: taken, nothing changes
            if trigger not in self._machine.get_triggers(before.value):
                return False  # not from this state: refused by the caller, with its reason
            try:
                ok = await self._fsm.trigger(trigger)
            except MachineError:
                return False
            if not ok:
                return False
            voided = trigger != "estop" and generation != self._estop_generation
            # The state moved, but after an e-stop no step may start: the e-stop's own fire is next.
            self._entered(before, self.state, trigger, source, start_step=not voided)
            return not voided

    def _entered(
        self, before: State, after: State, trigger: str, source: CommandSource | None, *, start_step: bool
    ) -> None:
        if trigger == "start_meal":
            self._open_meal()
        elif trigger == "resume_meal":
            self._open_meal(resume=self.resumable)
        self._bite_after_calibration = trigger == "go" and after is State.CALIBRATING
        if trigger == "end_meal" and after is State.IDLE:
            self._end_meal_record("ended")
        if after is State.PAUSED:
            self.paused_from = before
            self._cancel_step()
            self._stop_motion()
        elif before is State.PAUSED:
            self.paused_from = None
        if trigger in ("cancel", "skip", "end_meal") and self.meal is not None:
            self.meal.bite_result = {"cancel": "cancelled", "skip": "skipped", "end_meal": "cancelled"}[
                trigger
            ]
            # Cancelling the start (nothing served yet) cancels the meal, like ending it.
            self._ending_meal = trigger == "end_meal" or (trigger == "cancel" and before is State.CALIBRATING)
        if after is not before or trigger == "end_meal":
            self._publish_state(after, trigger, previous=before)
        if start_step:
            self._start_step(after, trigger, source)

    def _publish_state(self, state: State, trigger: str, previous: State | None = None) -> None:
        self.bus.publish(
            EventKind.STATE,
            state=state.value,
            previous=(previous or state).value,
            description=DESCRIPTIONS[state],
            moving=state in MOVING,
            busy=state in BUSY,
            waiting_for=self.waiting_for(),
            trigger=trigger,
            meal_id=self.meal.meal_id if self.meal else None,
            pending=self.pending.value if self.pending else None,
        )

    def _cancel_step(self) -> None:
        for task in (self._step_task, self._auto_task):
            if task is not None and task is not asyncio.current_task() and not task.done():
                task.cancel()
        self._step_task = None
        self._auto_task = None

    def _start_step(self, state: State, trigger: str, source: CommandSource | None) -> None:
        steps: dict[State, Callable[[], Coroutine[Any, Any, None]]] = {
            State.CALIBRATING: self._calibrate,
            State.ACQUIRING: self._acquire,
            State.VERIFYING: self._verify,
            State.TO_STANDOFF: self._to_standoff,
            State.APPROACHING: self._approach,
            State.WAITING_BITE: self._wait_bite,
            State.RETREATING: self._retreat,
        }
        self._cancel_step()  # one step at a time; halted or holding states run none
        if state in (State.ESTOPPED, State.FAULT, State.PAUSED):
            return
        loop = asyncio.get_running_loop()
        if state in steps:
            self._step_task = loop.create_task(self._guarded(steps[state]), name=f"feedd-step-{state.value}")
        elif state is State.IDLE and self.meal is not None and trigger in ("calibrated", "retreated"):
            if self.settings.autonomy is Autonomy.AUTO and not self._ending_after_retreat():
                self._auto_task = loop.create_task(self._auto_continue(), name="feedd-auto-continue")
        elif state is State.AWAITING_GO and self.settings.autonomy is Autonomy.AUTO:
            self._auto_task = loop.create_task(self._auto_continue(), name="feedd-auto-continue")

    def _ending_after_retreat(self) -> bool:
        return self.meal is None or self.meal.bite_result in ("cancelled", "no_food")

    async def _guarded(self, step: Callable[[], Coroutine[Any, Any, None]]) -> None:
        """A step that fails puts the machine in fault with the reason, and the arm holds."""
        try:
            await step()
        except asyncio.CancelledError:
            raise
        except DriverHalted:
            pass  # e-stop: the machine is latched already
        except Exception as err:
            log.exception("step failed in %s", self.state)
            await self._fault(err)

    async def _fault(self, err: BaseException) -> None:
        self._halt_expected = True
        self._stop_motion()
        self.driver.arm.halt()
        self.fault_message = str(err) or type(err).__name__
        code = getattr(err, "code", "internal_error")
        self.bus.publish(
            EventKind.FAULT,
            code=code,
            message=self.fault_message,
            state=self.state.value,
            meal_id=self.meal.meal_id if self.meal else None,
        )
        await self._fire("fail")

    async def _auto_continue(self) -> None:
        await self.timers.sleep(self.settings.auto_continue_s)
        await self.submit(Command(CommandKind.GO, CommandSource.AUTO))

    async def _next(self, trigger: str, step: State) -> None:
        """Go on to ``step`` by ``trigger``, or wait for a go first when every motion is go-gated."""
        if self.settings.autonomy is Autonomy.STEP and step in GATED_STEPS:
            self.pending = step
            await self._fire("hold")
        else:
            self.pending = None
            await self._fire(trigger)

    # ------------------------------------------------------------------ motions

    def _speed_profile(self) -> SpeedProfile:
        return SpeedProfile(
            far_speed=self.settings.speed_far_mps,
            near_speed=self.settings.speed_near_mps,
            far_distance=self.settings.near_face_m,
        )

    def _motion_to(
        self,
        name: str,
        goal: GoalProvider,
        *,
        speed: SpeedProfile | None = None,
        lost_grace: float = 1.0,
        posture: FloatArray | None = None,
    ) -> Motion:
        params = MotionParams(
            timeout=self.config.safety.motion_timeout_s,
            stall_window=self.config.safety.stall_s,
            goal_lost_grace=lost_grace,
            control_period=1.0 / self.config.control.tick_hz,
        )
        return Motion(
            name,
            self.kin,
            goal,
            workspace=self.workspace,
            speed=speed or self._speed_profile(),
            params=params,
            face=self._face_point,
            preferred_posture=self.home_q if posture is None else posture,
        )

    def _face_point(self, _now: float) -> FloatArray | None:
        """Where the face is, for slowing near it: the latest estimate, else the taught delivery point."""
        est, _ = self.mouth_estimate()
        return est.position if est is not None else np.array(self.config.poses.delivery_fallback)

    def _home_goal(self) -> GoalProvider:
        home = self.kin.tool_pose(self.home_q)
        return fixed_goal(home[:3, 3], matrix_to_quat(home[:3, :3]))

    async def _go_checked(self, name: str, goal: GoalProvider, **kwargs: Any) -> MotionStep:
        """A motion that must reach its goal (else a SafetyFault); kwargs go to ``_motion_to``."""
        step = await self._move(self._motion_to(name, goal, **kwargs))
        if step.result is not MotionResult.REACHED:
            result = step.result.value if step.result else "no result"
            raise SafetyFault(f"{name}: {result} {step.detail}".strip())
        return step

    # ------------------------------------------------------------------ the steps of the feed flow

    def _recovery_speed(self) -> SpeedProfile:
        near = min(self.settings.speed_near_mps, RECOVERY_NEAR_MPS)
        return SpeedProfile(far_speed=near, near_speed=near, far_distance=self.settings.near_face_m)

    async def _back_off_home(self) -> None:
        """From wherever the arm is (a restart, a reset): slowly away from the face first, along the
        approach line to the stand-off, then home; both on planner-checked paths."""
        q = self.driver.arm.joint_state().positions.copy()
        tool = self.kin.tool_pose(q)[:3, 3]
        face = self._face_point(self.clock.now())
        near_face = face is not None and float(np.linalg.norm(tool - face)) < self.settings.stand_off_m
        if near_face and face is not None:
            back = pose_in_front(face, self.settings.stand_off_m, self._geometry())
            # Hold the posture while crawling out: the null-space pull toward home from a far-off
            # posture made the spoon drift at twice its speed limit (measured in the sim).
            speed = self._recovery_speed()
            await self._go_checked("back_off", fixed_goal(*back), speed=speed, posture=q)
            await self._go_checked("home", self._home_goal())
        else:
            await self._go_checked("home", self._home_goal(), speed=self._recovery_speed())
        self.displaced = False
        self.displaced_notice = None

    async def _calibrate(self) -> None:
        if self.displaced:
            await self._back_off_home()
        poses = self.config.poses
        calibration = fixed_goal(poses.spoon_calibration, poses.spoon_calibration_quaternion)
        await self._go_checked("to_calibration", calibration)
        self._set_camera("spoon", self.config.vision.spoon_rate_hz)
        frame = await self._fresh_frame("spoon", self.clock.now())
        params = SpoonCalibrationParams(hist_bins=self.config.vision.spoon.hist_bins)
        self.spoon_cal = await self._off_loop(calibrate_spoon, frame.rgb, params)
        self._set_camera("spoon", 0.0)
        if self._bite_after_calibration:
            self._bite_after_calibration = False
            await self._next("calibrated_go", State.ACQUIRING)  # the person asked for a bite
            return
        await self._go_checked("home", self._home_goal())
        await self._fire("calibrated")

    async def _acquire(self) -> None:
        meal = self._require_meal()
        if self._new_bite:
            self._begin_bite(meal)
        meal.attempt += 1
        meal.spoon_checked = False
        poses = self.config.poses
        policy = ScoopPointPolicy(
            mode=self.settings.scoop_policy.value,
            size_x=poses.scoop_rectangle_m[0],
            size_y=poses.scoop_rectangle_m[1],
            yaw=poses.scoop_rectangle_yaw_rad,
        )
        # The food surface sinks as the meal goes on; follow it down (learnt from short scoops).
        surface = np.asarray(poses.bowl_scoop_center) - np.array([0.0, 0.0, self.food_sunk_m])
        point = choose_scoop_point(surface, policy, self.rng)
        self._scoop_point = point
        replay = ScoopReplay(self.scoop_demo, point, self.settings.scoop_speed_factor)
        above = fixed_goal(poses.above_bowl, poses.above_bowl_quaternion)
        await self._go_checked("above_bowl", above)
        await self._go_checked("to_scoop", fixed_goal(*replay.start_pose()))
        await self._go_checked("scoop", replay.goal(), speed=replay.tracking_speed(self._speed_profile()))
        await self._go_checked("lift", above)
        await self._fire("scooped")

    def _begin_bite(self, meal: MealRun) -> None:
        meal.bite_index += 1
        meal.attempt = 0
        meal.bite_started = self.clock.now()
        meal.bite_path_m = 0.0
        meal.bite_result = ""
        meal.last_check = None
        self._new_bite = False
        if self.probe is not None:
            self.probe.bite_started()

    _new_bite = True
    _bite_after_calibration = False
    _scoop_point: FloatArray = np.zeros(3)
    _ending_meal = False
    _meal_food: str

    async def _verify(self) -> None:
        meal = self._require_meal()
        self._set_camera("spoon", self.config.vision.spoon_rate_hz)
        check = await self._spoon_check()
        self._set_camera("spoon", 0.0)
        meal.last_check = check
        meal.spoon_checked = True
        truth = self.probe.scoop_fields() if self.probe else {}
        self.bus.publish(
            EventKind.SCOOP,
            meal_id=meal.meal_id,
            bite_index=meal.bite_index,
            attempt=meal.attempt,
            scoop_point=[round(float(v), 4) for v in self._scoop_point],
            correlation=round(check.correlation, 4),
            estimated_grams=round(check.estimated_grams, 2),
            enough=check.enough_food,
            path_length_m=round(meal.bite_path_m, 4),
            **truth,
        )
        if not check.enough_food:
            poses = self.config.poses
            self.food_sunk_m = min(self.food_sunk_m + poses.scoop_deeper_m, poses.food_depth_m)
        if check.enough_food:
            await self._next("scoop_ok", State.TO_STANDOFF)
        elif meal.attempt <= self.settings.max_rescoops:
            await self._next("scoop_short", State.ACQUIRING)
        elif not check.empty:
            await self._next("scoop_ok", State.TO_STANDOFF)  # out of re-scoops: a small bite beats none
        else:
            # Nothing on the spoon after every re-scoop: the bowl may be empty. Say so; do not deliver.
            self.bus.publish(
                EventKind.FAULT,
                code="no_food_scooped",
                message=f"no food on the spoon after {meal.attempt} scoops: is the bowl empty?",
                state=self.state.value,
                meal_id=meal.meal_id,
            )
            meal.bite_result = "no_food"
            self._publish_bite(meal, "no_food", 0.0, None, self.probe.scoop_fields() if self.probe else {})
            self._new_bite = True
            await self._fire("no_food")

    def _mouth_goal(self, distance: float) -> GoalProvider:
        """Track the latest mouth estimate; None (hold) when it is stale. Before any face has been seen in
        this bite, the taught delivery point stands in for the mouth (Obi's taught pose)."""
        geometry = self._geometry()
        fallback = np.array(self.config.poses.delivery_fallback)
        never_seen = self.mouth_estimate()[0] is None

        def mouth(_now: float) -> FloatArray | None:
            est, age = self.mouth_estimate()
            if est is None:
                return fallback if never_seen else None
            return est.position if age <= self.config.safety.mouth_max_age_s else None

        return tracking_goal(mouth, distance, geometry)

    def _geometry(self) -> DeliveryGeometry:
        return DeliveryGeometry(
            stand_off=self.settings.stand_off_m, distance_to_mouth=self.settings.distance_to_mouth_m
        )

    async def _track(self, name: str, distance: float) -> MotionStep:
        self._set_camera("scene", self.config.vision.scene_rate_hz)
        goal = self._mouth_goal(distance)
        step = await self._move(
            self._motion_to(name, goal, lost_grace=self.config.safety.face_lost_retreat_s)
        )
        if step.result is MotionResult.GOAL_LOST:
            self.bus.publish(
                EventKind.FAULT,
                code="face_lost",
                message="the face was not seen for too long",
                state=self.state.value,
                meal_id=self.meal.meal_id if self.meal else None,
            )
        return step

    async def _to_standoff(self) -> None:
        step = await self._track("to_standoff", self.settings.stand_off_m)
        if step.result is MotionResult.REACHED:
            await self._next("at_standoff", State.APPROACHING)
        elif step.result is MotionResult.GOAL_LOST:
            await self._fire("face_lost")
        else:
            raise SafetyFault(f"to_standoff: {step.result}")

    async def _approach(self) -> None:
        step = await self._track("approach", self.settings.distance_to_mouth_m)
        if step.result is MotionResult.REACHED:
            await self._fire("at_mouth")
        elif step.result is MotionResult.GOAL_LOST:
            await self._fire("face_lost")
        else:
            raise SafetyFault(f"approach: {step.result}")

    async def _wait_bite(self) -> None:
        meal = self._require_meal()
        self._set_camera("spoon", self.config.vision.spoon_rate_hz)
        deadline = self.clock.now() + self.settings.bite_timeout_s
        result = "timeout"
        arrived_with, _ = self.mouth_estimate()
        arrival = None if arrived_with is None else arrived_with.position
        fields = self.probe.at_mouth_fields(arrival) if self.probe else {}
        empty_in_a_row = 0
        while self.clock.now() < deadline:
            check = await self._spoon_check()
            # Two empty checks in a row: one frame with the spoon half out of view is not a bite.
            empty_in_a_row = empty_in_a_row + 1 if check.empty else 0
            if empty_in_a_row >= 2:
                result = "taken"
                break
        self._set_camera("spoon", 0.0)
        est, _ = self.mouth_estimate()
        if self.probe is not None:
            fields = {**fields, **self.probe.bite_fields()}
        grams = meal.last_check.estimated_grams if meal.last_check else None
        meal.bite_result = result
        if result == "taken":
            meal.bites_taken += 1
            meal.grams.append(grams or 0.0)
        self._publish_bite(meal, result, grams, est, fields)
        self._new_bite = True
        await self._next("bite_done", State.RETREATING)

    def _publish_bite(
        self,
        meal: MealRun,
        result: str,
        grams: float | None,
        est: MouthEstimate | None,
        fields: dict[str, Any],
    ) -> None:
        self.bus.publish(
            EventKind.BITE,
            meal_id=meal.meal_id,
            bite_index=meal.bite_index,
            result=result,
            estimated_grams=None if grams is None else round(grams, 2),
            rescoops=max(0, meal.attempt - 1),
            mouth_estimate=None if est is None else [round(float(v), 4) for v in est.position],
            path_length_m=round(meal.bite_path_m, 4),
            duration_s=round(self.clock.now() - meal.bite_started, 3),
            **fields,
        )

    async def _retreat(self) -> None:
        """Back away from the face first, then home. Cancel always finishes this."""
        meal = self.meal
        interrupted = meal is not None and meal.bite_result in ("cancelled", "skipped") and not self._new_bite
        if interrupted and meal is not None:
            self._publish_bite(meal, meal.bite_result, None, self.mouth_estimate()[0], {})
            self._new_bite = True
        tool = self.kin.tool_pose(self.driver.arm.joint_state().positions)[:3, 3]
        est, _ = self.mouth_estimate()
        mouth = est.position if est is not None else np.array(self.config.poses.delivery_fallback)
        if np.linalg.norm(tool - mouth) < self.settings.stand_off_m:
            back = pose_in_front(mouth, self.settings.stand_off_m, self._geometry())
            speed = self._recovery_speed() if self.displaced else None  # after a reset: crawl out
            await self._move(self._motion_to("back_off", fixed_goal(*back), speed=speed))
        step = await self._move(self._motion_to("home", self._home_goal()))
        if step.result is not MotionResult.REACHED:
            raise SafetyFault(f"could not get back home: {step.result}")
        self.displaced = False
        self.displaced_notice = None
        if self._ending_meal:
            await self._fire("retreated")
            self._end_meal_record("ended")
            self._publish_state(State.IDLE, "end_meal")
            return
        await self._fire("retreated")

    def _resumable_id(self) -> str | None:
        return None if self.resumable is None else self.resumable.meal_id

    def _open_meal(self, resume: ResumableMeal | None = None) -> None:
        """A new meal, or (``resume``) the one a crash interrupted: same id, bites counted on."""
        if resume is not None:
            self.meal = MealRun(
                meal_id=resume.meal_id,
                food=resume.food or self.config_food,
                started=self.clock.now(),
                bite_index=resume.last_bite_index,
                bites_taken=resume.bites_taken,
            )
        else:
            self.meal = MealRun(
                meal_id=f"meal-{uuid.uuid4().hex[:12]}",
                food=getattr(self, "_meal_food", self.config_food),
                started=self.clock.now(),
            )
        self.resumable = None  # a new meal leaves the interrupted one as it is, in the log
        self._ending_meal = False
        self._new_bite = True
        self.spoon_cal = None  # each meal checks the empty spoon again (a new spoon, new light)
        self.bus.publish(
            EventKind.MEAL,
            action="started" if resume is None else "resumed",
            meal_id=self.meal.meal_id,
            food=self.meal.food,
            autonomy=self.settings.autonomy.value,
            reason="" if resume is None else "resumed after the daemon restarted",
        )

    def _require_meal(self) -> MealRun:
        if self.meal is None:
            raise SafetyFault("no meal is open")
        return self.meal

    def _end_meal_record(self, reason: str) -> None:
        meal = self.meal
        if meal is None:
            return
        self.bus.publish(
            EventKind.MEAL,
            action="ended",
            meal_id=meal.meal_id,
            food=meal.food,
            autonomy=self.settings.autonomy.value,
            reason=reason,
            bites=meal.bites_taken,
            path_length_m=round(meal.meal_path_m, 3),
        )
        self.meal = None
        self._ending_meal = False
        self._new_bite = True
        self.pending = None

    # ------------------------------------------------------------------ status

    def waiting_for(self) -> str:
        state = self.state
        if state is State.IDLE:
            if self.meal is None:
                offer = "start a meal, or resume the interrupted one" if self.resumable else "start a meal"
                return f"{offer} ({self.displaced_notice})" if self.displaced_notice else offer
            if self.settings.autonomy is Autonomy.AUTO and self._auto_task is not None:
                return "nothing: the next bite starts by itself"
            return "go for the next bite"
        if state is State.AWAITING_GO and self.pending is not None:
            return f"go: next, {DESCRIPTIONS[self.pending]}"
        if state is State.WAITING_BITE:
            return "the bite (or go to take the spoon back)"
        if state is State.PAUSED:
            return "resume or cancel"
        if state is State.ESTOPPED:
            return "reset, after checking the person and the arm"
        if state is State.FAULT:
            return f"reset ({self.fault_message})"
        return ""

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

    def status(self) -> dict[str, Any]:
        est, age = self.mouth_estimate()
        meal = self.meal
        return {
            "state": self.state.value,
            "description": DESCRIPTIONS[self.state],
            "moving": self.moving,
            "busy": self.state in BUSY,
            "waiting_for": self.waiting_for(),
            "pending": self.pending.value if self.pending else None,
            "autonomy": self.settings.autonomy.value,
            "estopped": self.state is State.ESTOPPED,
            "fault": self.fault_message or None,
            "clock": self.clock.now(),
            "displaced": self.displaced,
            "displaced_notice": self.displaced_notice,
            "resumable_meal": None
            if self.resumable is None or meal is not None
            else {
                "meal_id": self.resumable.meal_id,
                "food": self.resumable.food,
                "bites_taken": self.resumable.bites_taken,
                "started": self.resumable.started,
            },
            "meal": None
            if meal is None
            else {
                "meal_id": meal.meal_id,
                "food": meal.food,
                "bite_index": meal.bite_index,
                "bites_taken": meal.bites_taken,
                "attempt": meal.attempt,
                "path_length_m": round(meal.meal_path_m, 3),
            },
            "mouth": None
            if est is None
            else {
                "position": [round(float(v), 4) for v in est.position],
                "age_s": round(age, 3),
                "method": est.method,
            },
            "health": {
                "arm": self.driver.arm.health().status.value,
                "cameras": {name: cam.health().status.value for name, cam in self.driver.cameras.items()},
                "scene_camera_frozen": self.scene_frozen,
                "loop": self.loop_health(),
            },
            "ticks": self.tick_count,
        }
