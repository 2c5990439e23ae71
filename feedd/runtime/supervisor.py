"""The supervisor: the one AsyncMachine, and the step task of the state it is in.

It fires triggers (never across an e-stop), starts the step a flow declares for the entered state and
cancels the one of the state left, pauses and resumes, holds a step for a go in step autonomy (the
pending step), and continues by itself in auto autonomy.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import Awaitable, Callable
from enum import StrEnum
from typing import TYPE_CHECKING, Any

from transitions.core import MachineError
from transitions.extensions.asyncio import AsyncMachine

from feedd.commands import Command, CommandKind, CommandSource
from feedd.config import Autonomy
from feedd.drivers.protocol import DriverHalted
from feedd.events import EventKind
from feedd.runtime.context import Flow, Step
from feedd.runtime.machine import Core, Transition, common_transitions, safety_transitions

if TYPE_CHECKING:
    from feedd.runtime.runtime import Runtime

log = logging.getLogger(__name__)


class _FsmModel:
    """The object transitions decorates with ``state`` and ``trigger``; kept apart for type checking."""

    state: str
    trigger: Callable[..., Awaitable[bool]]


class Supervisor:
    def __init__(self, runtime: Runtime) -> None:
        self._rt = runtime
        self.table = runtime.table
        self.flows = runtime.flows
        self.active: Flow = self.flows[0]  # the flow whose state was entered last
        self._owner: dict[str, Flow] = {s.state.value: f for f in self.flows for s in f.states}
        self.pending: StrEnum | None = None  # the step a go starts from awaiting_go
        self.paused_from: StrEnum | None = None
        self._fsm = _FsmModel()
        self._machine = AsyncMachine(
            model=self._fsm,
            states=[s.value for s in self.table],
            initial=Core.IDLE.value,
            auto_transitions=False,
        )
        transitions = self._transitions()
        # Internal transitions (no state change) still tell the bus what they did.
        self._internal = {(t.trigger, s.value) for t in transitions if t.dest is None for s in t.source}
        for t in transitions:
            kwargs: dict[str, Any] = {"conditions": [t.condition]} if t.condition else {}
            self._machine.add_transition(
                t.trigger, [s.value for s in t.source], t.dest.value if t.dest else None, **kwargs
            )
        self._fire_lock = asyncio.Lock()
        self._step_task: asyncio.Task[None] | None = None
        self._auto_task: asyncio.Task[None] | None = None

    def _transitions(self) -> list[Transition]:
        found: list[Transition] = []
        for flow in self.flows:
            found += flow.transitions()
            found += common_transitions(
                flow.states,
                hold_cancel_to=flow.hold_cancel_to,
                pending_is=lambda s: lambda: self.pending is s,
                paused_from=lambda s: lambda: self.paused_from is s,
                flow_active=lambda f=flow: self.active is f,  # type: ignore[misc]
            )
        return [*found, *safety_transitions(self.table)]

    @property
    def state(self) -> StrEnum:
        return self.table(self._fsm.state)

    def force_state(self, state: StrEnum) -> None:
        """Put the machine in ``state`` without a transition or a step (tests, recovery tools)."""
        self._machine.set_state(state.value, model=self._fsm)
        self.active = self._owner.get(state.value, self.active)

    def owner(self, state: StrEnum) -> Flow | None:
        return self._owner.get(state.value)

    @property
    def auto_pending(self) -> bool:
        return self._auto_task is not None

    async def fire(self, trigger: str, source: CommandSource | None = None) -> bool:
        rt = self._rt
        generation = rt.router.estop_generation
        async with self._fire_lock:
            voided = trigger != "estop" and generation != rt.router.estop_generation
            if voided:
                return False  # an e-stop came while this waited for the machine
            before = self.state
            if before is Core.ESTOPPED and trigger == "estop":
                return True  # latched already: taken, nothing changes
            if trigger not in self._machine.get_triggers(before.value):
                return False  # not from this state: refused by the caller, with its reason
            try:
                ok = await self._fsm.trigger(trigger)
            except MachineError:
                return False
            if not ok:
                return False
            voided = trigger != "estop" and generation != rt.router.estop_generation
            # The state moved, but after an e-stop no step may start: the e-stop's own fire is next.
            self._entered(before, self.state, trigger, source, start_step=not voided)
            return not voided

    def _entered(
        self, before: StrEnum, after: StrEnum, trigger: str, source: CommandSource | None, *, start_step: bool
    ) -> None:
        self.active = self._owner.get(after.value, self.active)
        self.active.entered(before, after, trigger)
        if after is Core.PAUSED:
            self.paused_from = before
            self.cancel_step()
            self._rt.loop.stop_motion()
        elif before is Core.PAUSED:
            self.paused_from = None
        if after is not before or (trigger, before.value) in self._internal:
            self._rt.publish_state(after, trigger, previous=before)
        if start_step:
            self._start_step(after, trigger)

    def cancel_step(self) -> None:
        for task in (self._step_task, self._auto_task):
            if task is not None and task is not asyncio.current_task() and not task.done():
                task.cancel()
        self._step_task = None
        self._auto_task = None

    def _start_step(self, state: StrEnum, trigger: str) -> None:
        self.cancel_step()  # one step at a time; halted or holding states run none
        if state in (Core.ESTOPPED, Core.FAULT, Core.PAUSED):
            return
        loop = asyncio.get_running_loop()
        owner = self._owner.get(state.value)
        step = owner.step(state) if owner is not None else None
        auto = self._rt.settings.autonomy is Autonomy.AUTO
        if step is not None:
            self._step_task = loop.create_task(self._guarded(step), name=f"feedd-step-{state.value}")
        elif auto and (state is Core.AWAITING_GO or self.active.auto_continues(state, trigger)):
            self._auto_task = loop.create_task(self._auto_continue(), name="feedd-auto-continue")

    async def _guarded(self, step: Step) -> None:
        """A step that fails puts the machine in fault with the reason, and the arm holds."""
        try:
            await step()
        except asyncio.CancelledError:
            raise
        except DriverHalted:
            pass  # e-stop: the machine is latched already
        except Exception as err:
            log.exception("step failed in %s", self.state)
            await self.fault(err)

    async def fault(self, err: BaseException) -> None:
        rt = self._rt
        rt.halt_expected = True
        rt.loop.stop_motion()
        rt.driver.arm.halt()
        rt.fault_message = str(err) or type(err).__name__
        code = getattr(err, "code", "internal_error")
        rt.bus.publish(
            EventKind.FAULT,
            code=code,
            message=rt.fault_message,
            state=self.state.value,
            meal_id=self.active.run_id(),
        )
        await self.fire("fail")

    async def _auto_continue(self) -> None:
        await self._rt.timers.sleep(self._rt.settings.auto_continue_s)
        await self._rt.router.submit(Command(CommandKind.GO, CommandSource.AUTO))

    async def next(self, trigger: str, step: StrEnum) -> None:
        if self._rt.settings.autonomy is Autonomy.STEP and self.table.spec(step.value).gated:
            self.pending = step
            await self.fire("hold")
        else:
            self.pending = None
            await self.fire(trigger)

    async def stop(self) -> None:
        for task in (self._step_task, self._auto_task):
            if task is not None:
                task.cancel()
                with contextlib.suppress(asyncio.CancelledError, Exception):
                    await task
