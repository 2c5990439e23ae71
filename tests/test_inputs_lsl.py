"""Lab Streaming Layer: a real outlet (liblsl) drives commands through the marker inlet."""

from __future__ import annotations

import asyncio
import uuid

import pytest

from feedd.commands import Command, CommandKind, CommandResult, CommandSource
from feedd.events import EventBus
from feedd.inputs.lsl import LslMarkerInput, pylsl_missing
from feedd.inputs.settings import GoGuardConfig, LslConfig


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


class RecordingRouter:
    def __init__(self) -> None:
        self.commands: list[Command] = []

    async def submit(self, command: Command) -> CommandResult:
        self.commands.append(command)
        return CommandResult(command, True, "waiting", "moving")


async def until(condition: object, within_s: float = 15.0) -> None:
    assert callable(condition)
    async with asyncio.timeout(within_s):
        while not condition():  # noqa: ASYNC110 - the inlet thread has nothing to await on
            await asyncio.sleep(0.02)


@pytest.mark.skipif(pylsl_missing() is not None, reason=pylsl_missing() or "")
async def test_an_lsl_outlet_drives_a_go_and_unknown_markers_are_refused() -> None:
    import pylsl

    name = f"feedd-test-{uuid.uuid4().hex[:8]}"  # other streams on this network must not interfere
    outlet = pylsl.StreamOutlet(pylsl.StreamInfo(name, "Markers", 1, 0, "string", name))
    clock, router = Clock(), RecordingRouter()
    config = LslConfig(enabled=True, stream_name=name, guard=GoGuardConfig(refractory_s=3.0))
    lsl = LslMarkerInput(config, router, EventBus(clock), clock)
    await lsl.start()
    try:
        await until(lambda: lsl.health()["listening"])
        await until(outlet.have_consumers)
        outlet.push_sample(["go"])
        await until(lambda: len(router.commands) == 1)
        outlet.push_sample(["dance"])
        outlet.push_sample(["go"])  # within the refractory time
        outlet.push_sample(["cancel"])
        await until(lambda: len(router.commands) == 2)
        await until(lambda: lsl.health()["received"] == 4)
        clock.t += 3.0
        outlet.push_sample(["go"])
        await until(lambda: len(router.commands) == 3)
    finally:
        await lsl.stop()
    assert [c.kind for c in router.commands] == [CommandKind.GO, CommandKind.CANCEL, CommandKind.GO]
    assert all(c.source is CommandSource.LSL for c in router.commands)
    assert router.commands[0].args["marker"] == "go" and router.commands[0].args["stream"] == name
    health = lsl.health()
    assert health["refused_by_reason"] == {"unknown_marker": 1, "refractory": 1}
    assert health["accepted"] == 3
    assert health["listening"] is False


async def test_disabled_lsl_input_reports_it() -> None:
    clock = Clock()
    lsl = LslMarkerInput(LslConfig(), RecordingRouter(), EventBus(clock), clock)
    await lsl.start()
    assert lsl.health()["listening"] is False
    assert lsl.health()["detail"] == "disabled"
    await lsl.stop()
