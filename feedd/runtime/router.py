"""The one command router: every input's Command comes in here, and nowhere else into the machine.

E-stop bypasses everything: it bumps the e-stop generation first (whatever is in flight is void from
that line), halts the driver, cancels the step and the motion, and only then tells the machine. While
latched (e-stop or fault) only reset is taken. Any other command goes to the flows (which may take it,
answer it, or turn it into a trigger) and then fires the trigger of its name. A command that awaited
across an e-stop ends refused with code ``estopped``, whatever it had begun.
"""

from __future__ import annotations

import logging
from typing import TYPE_CHECKING

from feedd.commands import Command, CommandKind, CommandResult
from feedd.errors import FeeddError
from feedd.events import EventKind
from feedd.runtime.context import Outcome
from feedd.runtime.machine import CORE_COMMANDS, Core

if TYPE_CHECKING:
    from feedd.runtime.runtime import Runtime

log = logging.getLogger(__name__)

ESTOPPED_REASON = "the emergency stop arrived while this command was being taken; it was not carried out"


class Router:
    def __init__(self, runtime: Runtime) -> None:
        self._rt = runtime
        self.commands = CORE_COMMANDS.union(*(flow.commands for flow in runtime.flows))
        # Bumped (first thing) by every e-stop: a command or step that awaited across one is void.
        self.estop_generation = 0

    async def submit(self, command: Command) -> CommandResult:
        rt = self._rt
        if command.kind is not CommandKind.ESTOP:  # the e-stop acts now, mid-step too
            await rt.loop.world_still()
        before = rt.state
        generation = self.estop_generation
        try:
            accepted, reason, code = await self._dispatch(command)
        except FeeddError as err:
            accepted, reason, code = False, err.message, err.code
        if command.kind is not CommandKind.ESTOP and generation != self.estop_generation:
            # An e-stop came while this command awaited: whatever it had begun was undone by the e-stop.
            accepted, reason, code = False, ESTOPPED_REASON, "estopped"
        result = CommandResult(
            command=command,
            accepted=accepted,
            state_before=before.value,
            state_after=rt.state.value,
            reason=reason,
            code=code,
        )
        rt.bus.publish(EventKind.COMMAND, **result.as_dict())
        if not accepted:
            log.info("refused %s from %s in %s: %s", command.kind, command.source, before, reason)
        return result

    async def _dispatch(self, command: Command) -> Outcome:
        rt = self._rt
        kind = command.kind
        if kind is CommandKind.ESTOP:
            await self.emergency_stop(command.source.value)
            return True, "", "ok"
        if rt.state in (Core.ESTOPPED, Core.FAULT) and kind is not CommandKind.RESET:
            return False, rt.refusal_reason(kind, rt.state), "command_refused"
        if kind in rt.not_yet:
            return False, rt.not_yet[kind], "not_available"
        for flow in rt.flows:
            prepared = flow.prepare(command)
            if isinstance(prepared, tuple):
                return prepared
            if prepared is not None:
                kind = prepared
                break
        if kind not in self.commands:
            return False, f"unknown command {kind.value}", "unknown_command"
        if kind is CommandKind.RESET:
            return await self._reset()
        state = rt.state
        if not await rt.supervisor.fire(kind.value, source=command.source):
            return False, rt.refusal_reason(kind, state), "command_refused"
        return True, "", "ok"

    async def emergency_stop(self, source: str = "") -> None:
        """Halt first (any state, within one tick), then latch the machine in estopped.

        Everything in flight is void from the first line: a command or step awaiting across this
        sees the generation change and neither transitions nor starts a step."""
        rt = self._rt
        self.estop_generation += 1
        rt.halt_expected = True
        rt.driver.arm.halt()
        rt.estop_source = source
        rt.supervisor.cancel_step()
        rt.loop.stop_motion()
        await rt.supervisor.fire("estop")
        rt.supervisor.cancel_step()  # anything that slipped in while the estop waited for the machine
        rt.loop.stop_motion()

    async def _reset(self) -> Outcome:
        rt = self._rt
        state = rt.state
        if state not in (Core.ESTOPPED, Core.FAULT):
            return False, rt.refusal_reason(CommandKind.RESET, state), "command_refused"
        generation = self.estop_generation
        await rt.driver.arm.enable()
        if generation != self.estop_generation:
            rt.driver.arm.halt()  # an e-stop came during enable: it wins
            return False, ESTOPPED_REASON, "estopped"
        rt.halt_expected = False
        rt.fault_message = ""
        rt.displaced = True  # the arm stopped wherever it was: the next go retreats home first
        await rt.supervisor.fire("reset")
        return True, "", "ok"
