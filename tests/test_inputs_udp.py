"""The EEG go-bit over UDP, with real sockets and senders in other processes."""

from __future__ import annotations

import asyncio
import json
import shutil
import sys
from collections.abc import AsyncIterator, Sequence
from typing import Any

import pytest

from feedd.commands import Command, CommandKind, CommandResult, CommandSource
from feedd.events import Event, EventBus, EventKind
from feedd.inputs.gobit_packet import sign, signed_packet
from feedd.inputs.settings import GoGuardConfig, SwitchConfig, UdpGoBitConfig
from feedd.inputs.switch import SwitchInput
from feedd.inputs.udp import UdpGoBitInput

KEY = "a shared key of the decoder"

# A sender in its own process: payloads as hex on argv, optional source address to bind, optional
# pause between packets (s), optional repeat count.
SENDER = """
import socket, sys, time
port, source, pause, repeat = int(sys.argv[1]), sys.argv[2], float(sys.argv[3]), int(sys.argv[4])
payloads = [bytes.fromhex(h) for h in sys.argv[5:]]
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
if source:
    s.bind((source, 0))
for _ in range(repeat):
    for p in payloads:
        s.sendto(p, ("127.0.0.1", port))
        if pause:
            time.sleep(pause)
"""

# Garbage of every kind, as fast as the sender can go.
FLOOD = """
import os, socket, sys
port, count = int(sys.argv[1]), int(sys.argv[2])
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
junk = [b"\\xff\\xfe\\x00", b"x" * 2000, b"dance", b'{"cmd": "fly"}', b"{not json", b"", b"\\x02"]
for i in range(count):
    s.sendto(junk[i % len(junk)] if i % 3 else os.urandom(1 + i % 64), ("127.0.0.1", port))
"""


class Clock:
    def __init__(self) -> None:
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t


class RecordingRouter:
    def __init__(self) -> None:
        self.commands: list[Command] = []
        self.changed = asyncio.Event()

    async def submit(self, command: Command) -> CommandResult:
        self.commands.append(command)
        self.changed.set()
        return CommandResult(command, True, "waiting", "moving")

    async def wait_for(self, count: int, within_s: float = 10.0) -> list[Command]:
        async with asyncio.timeout(within_s):
            while len(self.commands) < count:
                self.changed.clear()
                await self.changed.wait()
        return self.commands


async def send(
    port: int, payloads: Sequence[bytes], *, source: str = "", pause: float = 0.0, repeat: int = 1
) -> None:
    process = await asyncio.create_subprocess_exec(
        sys.executable,
        "-c",
        SENDER,
        str(port),
        source,
        str(pause),
        str(repeat),
        *(p.hex() for p in payloads),
    )
    assert await process.wait() == 0


async def received(udp: UdpGoBitInput, count: int, within_s: float = 10.0) -> dict[str, Any]:
    """Wait until the input has read ``count`` datagrams (there is no reply to wait for)."""
    async with asyncio.timeout(within_s):
        while udp.health()["received"] < count:  # noqa: ASYNC110 - polling a counter, nothing to await
            await asyncio.sleep(0.01)
    await asyncio.sleep(0.05)  # let the command queue hand the last command to the router
    return udp.health()


@pytest.fixture
def clock() -> Clock:
    return Clock()


@pytest.fixture
def router() -> RecordingRouter:
    return RecordingRouter()


@pytest.fixture
def bus(clock: Clock) -> EventBus:
    return EventBus(clock)


async def started(
    config: UdpGoBitConfig, router: RecordingRouter, bus: EventBus, clock: Clock
) -> UdpGoBitInput:
    udp = UdpGoBitInput(config, router, bus, clock)
    await udp.start()
    return udp


@pytest.fixture
async def udp(router: RecordingRouter, bus: EventBus, clock: Clock) -> AsyncIterator[UdpGoBitInput]:
    config = UdpGoBitConfig(port=0, guard=GoGuardConfig(refractory_s=0.0))
    udp = await started(config, router, bus, clock)
    yield udp
    await udp.stop()


def port_of(udp: UdpGoBitInput) -> int:
    assert udp.bound_address is not None
    return udp.bound_address[1]


async def test_the_paper_go_bit_and_ascii_and_json_become_commands(
    udp: UdpGoBitInput, router: RecordingRouter
) -> None:
    payloads = [b"\x01", b"go\n", b"1", b"CANCEL", json.dumps({"cmd": "pause", "seq": 3}).encode()]
    await send(port_of(udp), payloads)
    commands = await router.wait_for(5)
    assert [c.kind for c in commands] == [
        CommandKind.GO,
        CommandKind.GO,
        CommandKind.GO,
        CommandKind.CANCEL,
        CommandKind.PAUSE,
    ]
    assert all(c.source is CommandSource.UDP for c in commands)
    assert commands[0].args["address"] == "127.0.0.1"
    assert commands[0].args["form"] == "bit"
    assert commands[4].args["seq"] == 3
    health = udp.health()
    assert health["listening"] is True
    assert health["accepted"] == 5
    assert health["refused"] == 0
    assert health["commands_taken"] == 5


@pytest.mark.skipif(shutil.which("socat") is None, reason="socat is not installed")
async def test_the_shell_commands_of_the_docs_send_a_go_bit(
    udp: UdpGoBitInput, router: RecordingRouter
) -> None:
    for shell in ("printf '\\001' | socat - UDP:127.0.0.1:{port}", "echo go | socat - UDP:127.0.0.1:{port}"):
        process = await asyncio.create_subprocess_shell(shell.format(port=port_of(udp)))
        assert await process.wait() == 0
    commands = await router.wait_for(2)
    assert [(c.kind, c.args["form"]) for c in commands] == [
        (CommandKind.GO, "bit"),
        (CommandKind.GO, "ascii"),
    ]


async def test_malformed_oversized_and_unknown_packets_are_refused_counted_and_change_nothing(
    udp: UdpGoBitInput, router: RecordingRouter, bus: EventBus
) -> None:
    events: list[Event] = []
    bus.listen(events.append)
    garbage = [
        b"\xff\xfe\x80",  # not ASCII
        b"{not json",
        b"[1, 2]",  # not a JSON object: an unknown word
        b'{"cmd": 7}',
        b'{"cmd": "go", "seq": -1}',
        b'{"cmd": "go", "seq": true}',
        b"dance",
        b'{"cmd": "estop"}',  # a known command that packets may not carry
        b"g" * 300,
        b"\x00",
    ]
    await send(port_of(udp), garbage)
    health = await received(udp, len(garbage))
    assert router.commands == []
    assert health["accepted"] == 0
    assert health["refused"] == len(garbage)
    assert health["refused_by_reason"] == {"malformed": 6, "unknown_command": 3, "oversized": 1}
    refused_events = [e.data for e in events if e.kind is EventKind.INPUT and e.data["event"] == "refused"]
    # One event per reason and interval, not one per packet; each says what and how many.
    assert {e["reason"] for e in refused_events} == {"malformed", "unknown_command", "oversized"}
    assert len(refused_events) == 3
    assert all(e["input"] == "udp" for e in refused_events)

    # Still listening and still taking a valid go afterwards.
    await send(port_of(udp), [b"\x01"])
    assert [c.kind for c in await router.wait_for(1)] == [CommandKind.GO]


async def test_sources_outside_the_allow_list_are_refused(
    router: RecordingRouter, bus: EventBus, clock: Clock
) -> None:
    config = UdpGoBitConfig(port=0, allowed_sources=["127.0.0.1/32"])
    udp = await started(config, router, bus, clock)
    try:
        await send(port_of(udp), [b"\x01"], source="127.0.0.2")
        health = await received(udp, 1)
        assert health["refused_by_reason"] == {"source_not_allowed": 1}
        assert router.commands == []
        await send(port_of(udp), [b"\x01"], source="127.0.0.1")
        assert [c.kind for c in await router.wait_for(1)] == [CommandKind.GO]
    finally:
        await udp.stop()


async def test_with_a_shared_key_only_fresh_signed_packets_count(
    router: RecordingRouter, bus: EventBus, clock: Clock
) -> None:
    config = UdpGoBitConfig(port=0, shared_key=KEY, guard=GoGuardConfig(refractory_s=0.0))
    udp = await started(config, router, bus, clock)
    key = KEY.encode()
    try:
        good = signed_packet(key, "go", 41)
        forged = json.dumps(
            {"cmd": "go", "seq": 1000, "mac": sign(b"not the key at all!", "go", 1000)}
        ).encode()
        tampered = json.dumps({"cmd": "cancel", "seq": 42, "mac": sign(key, "go", 42)}).encode()
        await send(port_of(udp), [b"\x01", b"go", forged, tampered, good, good, signed_packet(key, "go", 40)])
        health = await received(udp, 7)
        assert health["refused_by_reason"] == {"unauthenticated": 2, "bad_mac": 2, "replayed": 2}
        commands = await router.wait_for(1)
        assert [(c.kind, c.args["seq"]) for c in commands] == [(CommandKind.GO, 41)]
        # The forged seq 1000 did not raise the replay floor: the sender's next seq still counts.
        await send(port_of(udp), [signed_packet(key, "cancel", 42)])
        commands = await router.wait_for(2)
        assert commands[1].kind is CommandKind.CANCEL
    finally:
        await udp.stop()


async def test_refractory_time_refuses_a_second_go_but_never_a_cancel(
    router: RecordingRouter, bus: EventBus, clock: Clock
) -> None:
    config = UdpGoBitConfig(port=0, guard=GoGuardConfig(refractory_s=3.0))
    udp = await started(config, router, bus, clock)
    try:
        await send(port_of(udp), [b"\x01", b"\x01", b"cancel"])
        health = await received(udp, 3)
        assert [c.kind for c in router.commands] == [CommandKind.GO, CommandKind.CANCEL]
        assert health["refused_by_reason"] == {"refractory": 1}
        clock.t += 3.0
        await send(port_of(udp), [b"\x01"])
        assert [c.kind for c in await router.wait_for(3)][-1] is CommandKind.GO
    finally:
        await udp.stop()


async def test_k_of_n_confirmation_needs_enough_gos_within_the_window(
    router: RecordingRouter, bus: EventBus, clock: Clock
) -> None:
    guard = GoGuardConfig(refractory_s=0.0, confirm_count=3, confirm_window_s=1.0)
    udp = await started(UdpGoBitConfig(port=0, guard=guard), router, bus, clock)
    try:
        await send(port_of(udp), [b"\x01", b"\x01"])
        health = await received(udp, 2)
        assert router.commands == []
        assert health["pending"] == 2
        clock.t += 1.5  # the first two fall out of the window
        await send(port_of(udp), [b"\x01", b"\x01"])
        health = await received(udp, 4)
        assert router.commands == []
        await send(port_of(udp), [b"cancel"])  # withdraws the pending gos
        await router.wait_for(1)
        await send(port_of(udp), [b"\x01", b"\x01"])
        await received(udp, 7)
        assert [c.kind for c in router.commands] == [CommandKind.CANCEL]
        await send(port_of(udp), [b"\x01"])
        assert [c.kind for c in await router.wait_for(2)] == [CommandKind.CANCEL, CommandKind.GO]
    finally:
        await udp.stop()


async def test_a_flood_of_garbage_does_not_stop_a_valid_go_or_starve_the_loop_and_other_inputs(
    router: RecordingRouter, bus: EventBus, clock: Clock
) -> None:
    udp = await started(UdpGoBitConfig(port=0), router, bus, clock)
    switch = SwitchInput(SwitchConfig(), router, bus, clock, is_moving=lambda: False)
    await switch.start()
    ticks = 0
    longest_gap = 0.0
    loop = asyncio.get_running_loop()

    async def control_loop() -> None:
        nonlocal ticks, longest_gap
        last = loop.time()
        while True:
            await asyncio.sleep(0.01)
            ticks += 1
            longest_gap = max(longest_gap, loop.time() - last)
            last = loop.time()

    ticker = asyncio.create_task(control_loop())
    try:
        flood = await asyncio.create_subprocess_exec(sys.executable, "-c", FLOOD, str(port_of(udp)), "60000")
        # The decoder keeps sending its go (as a decoder holding a detection does) while the flood runs.
        go_sender = asyncio.create_task(send(port_of(udp), [b"\x01"], pause=0.05, repeat=40))
        await asyncio.sleep(0.1)
        flood_running_at_press = flood.returncode is None
        ticks_before_press = ticks
        await switch.press("main", stamp=clock.t)
        await switch.release("main", stamp=clock.t + 0.2)
        assert await flood.wait() == 0
        await go_sender
        await asyncio.sleep(0.2)
    finally:
        ticker.cancel()
        await udp.stop()
        await switch.stop()
    udp_gos = [c for c in router.commands if c.source is CommandSource.UDP]
    switch_gos = [c for c in router.commands if c.source is CommandSource.SWITCH]
    health = udp.health()
    print(
        f"flood: {health['received']} datagrams read, refused {health['refused_by_reason']}, "
        f"control loop ticks {ticks}, longest gap {longest_gap * 1000:.1f} ms, "
        f"flood still running at the switch press: {flood_running_at_press}"
    )
    assert [c.kind for c in udp_gos] == [CommandKind.GO]  # taken once; the repeats are refractory
    assert [c.kind for c in switch_gos] == [CommandKind.GO]
    assert health["refused"] > 1000
    assert {"malformed", "oversized", "unknown_command"} <= set(health["refused_by_reason"])
    assert ticks_before_press > 0 and ticks > ticks_before_press


async def test_health_reports_listening_and_stop_closes_the_socket(
    router: RecordingRouter, bus: EventBus, clock: Clock
) -> None:
    udp = await started(UdpGoBitConfig(port=0), router, bus, clock)
    port = port_of(udp)
    assert udp.health()["listening"] is True
    assert bus.last[EventKind.INPUT].data["event"] == "health"
    await udp.stop()
    assert udp.health()["listening"] is False
    # The port is free again: another endpoint can bind it.
    again = await started(UdpGoBitConfig(port=port), router, bus, clock)
    assert port_of(again) == port
    await again.stop()


async def test_disabled_input_does_not_listen(router: RecordingRouter, bus: EventBus, clock: Clock) -> None:
    udp = await started(UdpGoBitConfig(enabled=False, port=0), router, bus, clock)
    assert udp.bound_address is None
    assert udp.health()["listening"] is False
    await udp.stop()
