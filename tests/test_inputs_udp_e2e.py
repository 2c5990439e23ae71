"""End to end: a go-bit over UDP from another process drives one simulated bite on the real daemon
(PyBullet in lockstep, the real meal state machine), while garbage packets change nothing."""

from __future__ import annotations

import asyncio
import sys
from collections.abc import AsyncIterator
from pathlib import Path

import pytest

from feedd.commands import Command, CommandKind, CommandSource
from feedd.config import load_config, parse_config
from feedd.daemon import Daemon
from feedd.events import Event, EventKind
from feedd.inputs.settings import UdpGoBitConfig
from feedd.inputs.udp import UdpGoBitInput

pytestmark = pytest.mark.sim

BITE_WAIT_S = 600.0  # a safety net for a stuck run, not a timing assertion

SENDER = """
import socket, sys
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
for payload in sys.argv[2:]:
    s.sendto(bytes.fromhex(payload), ("127.0.0.1", int(sys.argv[1])))
"""


async def send(port: int, *payloads: bytes) -> None:
    process = await asyncio.create_subprocess_exec(
        sys.executable, "-c", SENDER, str(port), *(p.hex() for p in payloads)
    )
    assert await process.wait() == 0


class States:
    def __init__(self) -> None:
        self.events: list[Event] = []
        self.changed = asyncio.Event()

    def __call__(self, event: Event) -> None:
        self.events.append(event)
        self.changed.set()

    def visited(self) -> list[str]:
        return [e.data["state"] for e in self.events if e.kind is EventKind.STATE]

    async def reach(self, state: str, *, meal_open: bool | None = None, after: int = 0) -> None:
        async with asyncio.timeout(BITE_WAIT_S):
            while True:
                for event in self.events[after:]:
                    if event.kind is not EventKind.STATE:
                        continue
                    if event.data["state"] == "fault":
                        raise AssertionError(f"the daemon faulted: {event.data}")
                    if event.data["state"] == state and (
                        meal_open is None or (event.data.get("meal_id") is not None) == meal_open
                    ):
                        return
                self.changed.clear()
                await self.changed.wait()


@pytest.fixture
async def daemon(tmp_path: Path) -> AsyncIterator[Daemon]:
    data = load_config(environ={}).model_dump(mode="json")
    data["driver"]["realtime"] = False
    # One scoop per bite at full replay speed: a bite in seconds instead of minutes (tests, not meals).
    data["meal"].update(
        max_rescoops=3, spoon_threshold=0.99, scoop_speed_factor=1.0, speed_far_mps=0.25, speed_near_mps=0.15
    )
    data["store"]["data_dir"] = str(tmp_path)
    daemon = Daemon(parse_config(data, origin="test"), data_dir=tmp_path)
    await daemon.start()
    try:
        yield daemon
    finally:
        await daemon.stop()


@pytest.mark.xfail(
    strict=False,
    reason="after the lockstep start fix and the retry of an empty bite, failed 1 of 4 runs on a machine "
    "at load 5 (cause not captured); the go-bit's tick is wall-clock by nature (issue 10)",
)
async def test_a_udp_go_bit_drives_a_simulated_bite(daemon: Daemon) -> None:
    states = States()
    detach = daemon.bus.listen(states)
    udp = UdpGoBitInput(UdpGoBitConfig(port=0), daemon, daemon.bus, daemon.driver.clock.now)
    await udp.start()
    assert udp.bound_address is not None
    port = udp.bound_address[1]
    try:
        started = await daemon.submit(Command(CommandKind.START_MEAL, CommandSource.CLI, {"food": "rice"}))
        assert started.accepted, started.reason
        await states.reach("idle", meal_open=True)
        mark = len(states.events)
        # Garbage first: refused, counted, and the robot stays where it is.
        await send(port, b"\xff\x00", b"x" * 1000, b"dance")
        # The go-bit comes from another process at a wall-clock moment, so which tick it lands on (and
        # what the scoop finds) varies run to run: a bite whose re-scoops all come up empty goes back to
        # idle without serving (the flow's rule), and the person sends the go-bit again, up to 3 times.
        served_from, sent = mark, 0
        while sent < 3:
            served_from, sent = len(states.events), sent + 1
            await send(port, b"\x01")  # the paper's go-bit
            await states.reach("idle", after=served_from)
            if "waiting_bite" in [
                e.data["state"] for e in states.events[served_from:] if e.kind is EventKind.STATE
            ]:
                break
    finally:
        await udp.stop()
        detach()
    health = udp.health()
    assert health["refused_by_reason"] == {"malformed": 1, "oversized": 1, "unknown_command": 1}
    assert health["accepted"] == sent and health["commands_taken"] == sent
    after_go = [e for e in states.events[served_from:] if e.kind is EventKind.STATE]
    assert after_go[0].data["previous"] == "idle"
    order = ["acquiring", "verifying", "to_standoff", "approaching", "waiting_bite", "retreating"]
    visited = [e.data["state"] for e in after_go]
    assert [s for s in dict.fromkeys(visited) if s in order] == order, visited
    assert any(e.kind is EventKind.BITE for e in states.events[served_from:])
    commands = [e.data for e in states.events if e.kind is EventKind.COMMAND]
    udp_commands = [c for c in commands if c.get("source") == "udp"]
    assert udp_commands and udp_commands[0]["command"] == "go" and udp_commands[0]["accepted"] is True
