"""The runtime: the parts every flow shares, put together, and the public surface of the robot.

One ``Runtime`` runs one arm with the flows it is given (the daemon gives it the shipped ones): the control
loop owns time and motions, perception keeps the latest estimates, the supervisor runs the machine and
the step tasks, and the router is the only way in for commands. The API reads only what is public
here: ``state``, ``moving``, ``status()``, ``settings``, ``update_settings()``, ``mouth_estimate()``.
"""

from __future__ import annotations

import collections
import logging
import time
from collections.abc import Mapping, Sequence
from enum import StrEnum
from typing import Any

import numpy as np

from feedd.commands import Command, CommandKind, CommandResult, CommandSource
from feedd.config import Config, MealSettings, parse_meal_settings
from feedd.drivers.protocol import Driver, DriverError, DriverHalted
from feedd.errors import MotionLocked, SafetyFault
from feedd.events import EventBus, EventKind
from feedd.motion.limits import Workspace
from feedd.motion.motion import Motion
from feedd.runtime import status as status_report
from feedd.runtime.contact import ContactMonitor
from feedd.runtime.context import Flow, FlowContext
from feedd.runtime.control_loop import ControlLoop
from feedd.runtime.machine import Core, StateTable, refusal_reason
from feedd.runtime.perception import Perception
from feedd.runtime.router import Router
from feedd.runtime.supervisor import Supervisor
from feedd.runtime.timers import ClockTimers
from feedd.vision.mouth import MouthEstimate

log = logging.getLogger(__name__)

# At start the arm counts as at home within these (a restart finds it wherever the crash left it).
HOME_JOINT_TOLERANCE_RAD = 0.02  # about 1 degree on any joint
HOME_TOOL_TOLERANCE_M = 0.01
DISPLACED_NOTICE = "the arm is away from home: the first motion backs off slowly"

# A watchdog halt of an arm at rest (no step, no motion, joints still) halted nothing: the runtime
# enables the arm again and says so, instead of a fault that needs a caregiver's reset. A daemon late
# more often than this is not merely busy, and that is a fault again.
AT_REST_RECOVERIES_MAX = 3
AT_REST_RECOVERY_WINDOW_S = 60.0
AT_REST_SPEED_RAD_S = 0.01


class Runtime:
    def __init__(
        self,
        driver: Driver,
        config: Config,
        bus: EventBus,
        *,
        lockstep: bool,
        flows: Sequence[type[Flow]],
        not_yet: Mapping[CommandKind, str] | None = None,
        **flow_options: Any,
    ) -> None:
        self.driver = driver
        self.config = config
        self.settings: MealSettings = config.meal
        self.bus = bus
        self.clock = driver.clock
        self.timers = ClockTimers(self.clock.now)
        self.lockstep = lockstep
        self.kin = driver.arm.kinematics
        self.workspace = Workspace(
            lower=config.safety.workspace_min,
            upper=config.safety.workspace_max,
            base_keepout_radius=config.safety.base_keep_away_m,
        )
        self.home_q = np.array(config.poses.home_joints, dtype=float)
        self.not_yet: Mapping[CommandKind, str] = not_yet or {}  # commands of flows not built yet
        self.displaced = False  # the arm may be away from home (after a restart or a reset)
        self.displaced_notice: str | None = None
        self.fault_message = ""
        self.estop_source = ""
        self.halt_expected = True  # the runtime halted the arm itself (or has not enabled it yet)
        self.at_rest_recoveries = 0
        self.contact = ContactMonitor(config.safety)
        self._recent_recoveries: collections.deque[float] = collections.deque()  # wall times
        self.loop = ControlLoop(
            driver, config, bus, self.timers, lockstep=lockstep, after_tick=self._after_tick
        )
        self.perception = Perception(
            driver, config, bus, self.timers, off_loop=self.loop.off_loop, report_fault=self.report_fault
        )
        self.table = StateTable(flow.states for flow in flows)
        unknown = set(flow_options) - {name for flow in flows for name in flow.options}
        if unknown:
            raise TypeError(f"no flow takes the option(s) {sorted(unknown)}")
        self.flows: list[Flow] = [
            flow(FlowContext(self), **{k: v for k, v in flow_options.items() if k in flow.options})
            for flow in flows
        ]
        self._reasons = {key: reason for flow in self.flows for key, reason in flow.refusals.items()}
        self.router = Router(self)
        self.supervisor = Supervisor(self)

    # ------------------------------------------------------------------ the public surface

    @property
    def state(self) -> StrEnum:
        return self.supervisor.state

    @property
    def moving(self) -> bool:
        return self.state in self.table.moving

    @property
    def busy(self) -> bool:
        return self.state in self.table.busy

    @property
    def motion(self) -> Motion | None:
        """The motion being run, if any (one at a time)."""
        return self.loop.motion

    @property
    def pending(self) -> StrEnum | None:
        """The step a go starts from awaiting_go."""
        return self.supervisor.pending

    @pending.setter
    def pending(self, step: StrEnum | None) -> None:
        self.supervisor.pending = step

    @property
    def paused_from(self) -> StrEnum | None:
        return self.supervisor.paused_from

    @paused_from.setter
    def paused_from(self, state: StrEnum | None) -> None:
        self.supervisor.paused_from = state

    def force_state(self, state: StrEnum) -> None:
        """Put the machine in ``state`` with no transition and no step (tests and recovery tools)."""
        self.supervisor.force_state(state)

    @property
    def tick_count(self) -> int:
        return self.loop.tick_count

    @property
    def tick_seconds(self) -> Sequence[float]:
        return self.loop.tick_seconds

    def loop_health(self) -> dict[str, Any]:
        return self.loop.loop_health()

    def mouth_estimate(self) -> tuple[MouthEstimate | None, float]:
        """The latest mouth estimate and its age in seconds (inf when there is none)."""
        return self.perception.mouth_estimate()

    def waiting_for(self) -> str:
        return status_report.waiting_for(self)

    def status(self) -> dict[str, Any]:
        return status_report.status(self)

    def refusal_reason(self, kind: CommandKind, state: StrEnum) -> str:
        return refusal_reason(kind, state, self.table, self._reasons, self.not_yet)

    async def submit(self, command: Command) -> CommandResult:
        """The only way a command reaches the machine."""
        return await self.router.submit(command)

    async def emergency_stop(self, source: str = "") -> None:
        await self.router.emergency_stop(source)

    def update_settings(self, changes: dict[str, Any]) -> MealSettings:
        if self.busy:
            doing = self.table.descriptions[self.state]
            raise MotionLocked(f"settings change only while the robot is not moving (now {doing})")
        merged = {**self.settings.model_dump(mode="json"), **changes}
        settings = parse_meal_settings(merged)
        for flow in self.flows:
            flow.check_settings(settings)  # e.g. a bite size the spoon cannot hold of this food
        self.settings = settings
        self.bus.publish(EventKind.SETTINGS, settings=settings.model_dump(mode="json"))
        return settings

    # ------------------------------------------------------------------ lifecycle

    async def start(self, *, arm_watchdog: bool = True) -> None:
        """Enable the arm and start ticking. ``arm_watchdog=False`` leaves the driver's watchdog off
        until ``arm_watchdog()``: the daemon arms it once its inputs are up (an input's start may block
        the loop, and nothing can ask for motion before then)."""
        if arm_watchdog:
            self.arm_watchdog()
        await self.driver.arm.enable()
        self.halt_expected = False
        self._check_start_pose()
        self.perception.set_camera("scene", self.config.vision.scene_rate_hz)
        self.perception.set_camera("spoon", 0.0)
        self.loop.start()
        self.publish_state(Core.IDLE, "start")

    def arm_watchdog(self) -> None:
        """From now on the driver halts the arm after ``control.watchdog_s`` without a command."""
        self.driver.arm.set_watchdog(self.config.control.watchdog_s)

    async def stop(self) -> None:
        """Halt the arm and stop every task (shutdown: inputs stop first, the driver closes after)."""
        self.halt_expected = True
        self.driver.arm.halt()
        self.loop.stop_ticking()
        await self.supervisor.stop()
        await self.perception.stop()
        await self.loop.stop()
        for flow in self.flows:
            flow.shutdown()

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

    # ------------------------------------------------------------------ what the parts call back

    def publish_state(self, state: StrEnum, trigger: str, previous: StrEnum | None = None) -> None:
        status_report.publish_state(self, state, trigger, previous)

    def report_fault(self, code: str, message: str) -> None:
        self.bus.publish(
            EventKind.FAULT,
            code=code,
            message=message,
            state=self.state.value,
            meal_id=self.supervisor.active.run_id(),
        )

    async def _after_tick(self, error: DriverError | None) -> None:
        await self._check_arm(error)
        await self._check_contact()
        self.perception.poll_scene()

    async def _check_contact(self) -> None:
        """Too hard a push on the person stops the arm and backs it off (the state's cancel, which
        always finishes its retreat), and the fault is logged with the force. Where the state has no
        cancel: a motion under way is a retreat already and goes on; an arm standing still faults."""
        try:
            joints = self.driver.arm.joint_state()
        except DriverError:
            return  # the link: _check_arm's business
        if joints.person_contact_n is None:
            return
        tool = self.kin.tool_pose(joints.positions)[:3, 3]
        mouth, age = self.perception.mouth_estimate()
        near = mouth.position if mouth is not None and age <= self.config.safety.mouth_max_age_s else None
        # Observed in every state (the peaks stay true across a fault); a trip only while the runtime
        # runs the arm, so a push still on after a reset trips then.
        acting = not self.halt_expected and self.state not in (Core.ESTOPPED, Core.FAULT)
        trip = self.contact.observe(joints.person_contact_n, tool, near, act=acting)
        if trip is None:
            return
        log.warning("%s (in %s)", trip.message, self.state.value)
        self.report_fault("contact_force", trip.message)
        backed_off = await self.supervisor.fire("cancel", source=CommandSource.AUTO)
        if self.moving or self.state in (Core.ESTOPPED, Core.FAULT):
            return  # backing off (or a motion under way is a retreat already), or stopped anyway
        self.supervisor.cancel_step()
        why = "the cancel led to no back-off" if backed_off else "there is no back-off from here"
        await self.supervisor.fault(SafetyFault(f"{trip.message}, but {why}"))

    async def _check_arm(self, error: DriverError | None) -> None:
        """A halt the runtime did not ask for (the driver's watchdog, a lost link) is a fault: the
        machine stops with the driver's reason and nothing resumes by itself."""
        if self.halt_expected or self.state in (Core.ESTOPPED, Core.FAULT):
            return
        if error is None and not self.driver.arm.halted:
            return
        try:
            detail = self.driver.arm.health().detail
        except Exception as err:  # a driver that cannot even say why
            detail = str(err)
        reason = str(error) if error is not None and not isinstance(error, DriverHalted) else detail
        if (error is None or isinstance(error, DriverHalted)) and await self._recover_at_rest(detail):
            return
        self.supervisor.cancel_step()
        await self.supervisor.fault(SafetyFault(f"the driver stopped the arm: {reason or 'halted'}"))

    def _at_rest(self) -> bool:
        """No step holds the machine, no motion ran in the last two ticks (a motion the halt itself
        ended, or one a pause stopped during the stall, is not rest), and the joints are still."""
        if self.state in self.table.busy or self.loop.motion is not None:
            return False
        if self.loop.tick_count - self.loop.motion_ended_tick < 2:
            return False
        try:
            speed = float(np.max(np.abs(self.driver.arm.joint_state().velocities), initial=0.0))
        except DriverError:
            return False
        return speed <= AT_REST_SPEED_RAD_S

    async def _recover_at_rest(self, detail: str) -> bool:
        """The daemon was late with its heartbeat while the arm stood still (the computer was busy: a
        browser starting, a long recognition). The halt stopped nothing; enable the arm again and
        publish why. True if recovered; False leaves the halt to be a fault."""
        if not detail.startswith("watchdog:") or not self._at_rest():
            return False
        now = time.monotonic()
        while self._recent_recoveries and now - self._recent_recoveries[0] > AT_REST_RECOVERY_WINDOW_S:
            self._recent_recoveries.popleft()
        if len(self._recent_recoveries) >= AT_REST_RECOVERIES_MAX:
            return False
        generation = self.router.estop_generation
        try:
            await self.driver.arm.enable()
        except DriverError as err:
            log.warning("could not enable the arm again after a watchdog halt at rest: %s", err)
            return False
        stopped = self.halt_expected or self.state in (Core.ESTOPPED, Core.FAULT)
        if stopped or generation != self.router.estop_generation:
            self.driver.arm.halt()  # an e-stop or fault came while the driver enabled: it wins
            return True
        self._recent_recoveries.append(now)
        self.at_rest_recoveries += 1
        message = f"the arm stood still when the driver's {detail}; it is enabled again"
        log.warning("%s (%d in %.0f s)", message, len(self._recent_recoveries), AT_REST_RECOVERY_WINDOW_S)
        self.bus.publish(
            EventKind.FAULT,
            code="watchdog_at_rest",
            message=message,
            state=self.state.value,
            meal_id=self.supervisor.active.run_id(),
        )
        return True
