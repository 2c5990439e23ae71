"""The EEG go-bit over UDP, with real sockets and senders in other processes."""

from __future__ import annotations

import asyncio
import json
import logging
import shutil
import sqlite3
import subprocess
import sys
import time
from collections.abc import AsyncIterator, Sequence
from pathlib import Path
from typing import Any

import pytest
from pydantic import ValidationError

from feedd.commands import Command, CommandKind, CommandResult, CommandSource
from feedd.events import Event, EventBus, EventKind
from feedd.inputs.gobit_packet import GoBitPacket, sign, signed_packet
from feedd.inputs.settings import GoGuardConfig, LslConfig, SwitchConfig, UdpGoBitConfig
from feedd.inputs.switch import SwitchInput
from feedd.inputs.udp import UdpGoBitInput
from feedd.store import MealLog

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


# -- hardening: what an attacker sends, and what the input does with it -------------------------------


def udp_log_lines(caplog: pytest.LogCaptureFixture) -> list[logging.LogRecord]:
    return [r for r in caplog.records if r.name.startswith("feedd.inputs")]


async def test_a_non_ascii_mac_is_refused_as_bad_mac_without_an_exception(
    router: RecordingRouter, bus: EventBus, clock: Clock, caplog: pytest.LogCaptureFixture
) -> None:
    """The report: 611 packets with a JSON-escaped non-ASCII mac raised 611 TypeErrors (tracebacks)."""
    caplog.set_level(logging.INFO, logger="feedd")
    config = UdpGoBitConfig(port=0, shared_key=KEY, guard=GoGuardConfig(refractory_s=0.0))
    udp = await started(config, router, bus, clock)
    try:
        hostile = [
            b'{"cmd": "go", "seq": 7, "mac": "\\u00e9\\u00e9"}',
            b'{"cmd": "go", "seq": 8, "mac": "' + b"\\u2603" * 20 + b'"}',
            b'{"cmd": "go", "seq": 9, "mac": "\\ud800"}',  # a lone surrogate
        ]
        await send(port_of(udp), hostile, repeat=204)  # 612 packets
        health = await received(udp, 612)
        assert health["refused_by_reason"] == {"bad_mac": 612}
        assert router.commands == []
        # The decoder still takes a good packet afterwards.
        await send(port_of(udp), [signed_packet(KEY.encode(), "go", 10)])
        assert [c.args["seq"] for c in await router.wait_for(1)] == [10]
    finally:
        await udp.stop()
    lines = udp_log_lines(caplog)
    assert not any(r.exc_info for r in caplog.records)
    assert len([r for r in lines if "bad_mac" in r.getMessage()]) == 1


async def test_five_thousand_refused_packets_log_one_line_per_reason_and_interval(
    router: RecordingRouter, bus: EventBus, clock: Clock, caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level(logging.DEBUG, logger="feedd")
    udp = await started(UdpGoBitConfig(port=0, event_interval_s=1.0), router, bus, clock)
    try:
        garbage = [b"dance", b"{not json", b'{"cmd": "reset"}', b"x" * 300, b"\xff"]
        await send(port_of(udp), garbage, repeat=1000)
        health = await received(udp, 5000)
        assert health["refused"] == 5000 and router.commands == []
        assert health["refused_by_reason"] == {"unknown_command": 2000, "malformed": 2000, "oversized": 1000}
        first = udp_log_lines(caplog)
        assert len(first) == 3  # one per reason: the clock did not move
        clock.t += 1.5
        await send(port_of(udp), [b"dance"])
        await received(udp, 5001)
    finally:
        await udp.stop()
    later = [r.getMessage() for r in udp_log_lines(caplog)[len(first) :] if "refused" in r.getMessage()]
    assert later == [
        "udp refused (unknown_command): 'dance' from 127.0.0.1 [2001 so far] "
        "(1999 more not logged since the last line)"
    ]
    print(f"5000 refused packets: {len(first)} log lines")


async def test_an_unexpected_exception_is_one_refusal_not_a_traceback_per_packet(
    udp: UdpGoBitInput,
    router: RecordingRouter,
    caplog: pytest.LogCaptureFixture,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    caplog.set_level(logging.INFO, logger="feedd")

    def broken(payload: bytes) -> GoBitPacket:
        raise RuntimeError("a bug in the decoder")

    decoder = udp._decoder
    monkeypatch.setattr(decoder, "decode", broken)
    await send(port_of(udp), [b"\x01"], repeat=300)
    health = await received(udp, 300)
    assert health["refused_by_reason"] == {"internal_error": 300}
    assert len([r for r in caplog.records if r.exc_info]) == 1  # the first, for whoever fixes it
    assert len(udp_log_lines(caplog)) <= 3
    monkeypatch.undo()
    await send(port_of(udp), [b"\x01"])
    assert [c.kind for c in await router.wait_for(1)] == [CommandKind.GO]


class RefusingRouter(RecordingRouter):
    """Refuses every command and publishes it as the controller does (so the store sees it)."""

    def __init__(self, bus: EventBus) -> None:
        super().__init__()
        self._bus = bus

    async def submit(self, command: Command) -> CommandResult:
        self.commands.append(command)
        result = CommandResult(command, False, "idle", "idle", "nothing to cancel", "command_refused")
        self._bus.publish(EventKind.COMMAND, **result.as_dict())
        return result


async def test_a_flood_of_valid_but_refused_commands_is_bounded_in_the_log_and_the_meal_log(
    bus: EventBus, clock: Clock, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """The report: 960 rows in 2 s from "cancel" datagrams the router refused while idle."""
    caplog.set_level(logging.INFO, logger="feedd")
    store = MealLog(tmp_path / "meals.sqlite3", synchronous="OFF")
    store.attach(bus)
    router = RefusingRouter(bus)
    udp = await started(UdpGoBitConfig(port=0, queue_size=1024), router, bus, clock)
    try:
        await send(port_of(udp), [b"cancel"], repeat=2000)
        health = await received(udp, 2000)
        async with asyncio.timeout(10):
            while health["commands_refused"] + health["refused"] < 2000:
                await asyncio.sleep(0.02)
                health = udp.health()
        store.flush()
    finally:
        await udp.stop()
        store.close()
    with sqlite3.connect(tmp_path / "meals.sqlite3") as db:
        rows = db.execute("SELECT count(*) FROM commands").fetchone()[0]
        events = db.execute("SELECT count(*) FROM events WHERE kind = 'command'").fetchone()[0]
    routed = len(router.commands)
    print(f"{routed} refused commands routed: {rows} command rows, {events} event rows stored")
    assert routed > 1000
    assert 1 <= rows <= 5 and events == rows  # one a second, not one a packet
    refused_lines = [r for r in udp_log_lines(caplog) if "command cancel" in r.getMessage()]
    assert len(refused_lines) == 1  # the test clock did not move: one line for this command and code


def test_reset_over_udp_or_lsl_is_refused_at_config_time() -> None:
    with pytest.raises(ValidationError) as info:
        UdpGoBitConfig(commands=["go", "cancel", "reset", "estop"])
    assert "commands[2]" in str(info.value) and "reset" in str(info.value)
    with pytest.raises(ValidationError):
        LslConfig(markers={"go": "go", "r": "reset"})
    assert UdpGoBitConfig(commands=["go", "estop"]).commands == ["go", "estop"]  # stopping is safe


async def test_health_reports_the_granted_buffer_and_the_kernel_drops(
    router: RecordingRouter, bus: EventBus, clock: Clock
) -> None:
    """A tiny buffer and a loop that does not read (blocked by a synchronous send): the kernel drops,
    and health counts exactly what it dropped."""
    udp = await started(UdpGoBitConfig(port=0, receive_buffer_bytes=4096), router, bus, clock)
    try:
        health = udp.health()
        assert health["receive_buffer_requested"] == 4096
        assert health["receive_buffer_bytes"] >= 4096
        if health["kernel_drops"] is None:
            pytest.skip("no per-socket drop figure on this system (/proc/net/udp)")
        assert health["kernel_drops"] == 0
        sent = 2000
        subprocess.run(  # noqa: ASYNC221 - blocks the loop on purpose: nothing is read meanwhile
            [sys.executable, "-c", SENDER, str(port_of(udp)), "", "0", str(sent), b"dance".hex()], check=True
        )
        await asyncio.sleep(0.3)
        health = udp.health()
    finally:
        await udp.stop()
    print(
        f"buffer {health['receive_buffer_bytes']} B: read {health['received']}, "
        f"dropped {health['kernel_drops']}"
    )
    assert health["kernel_drops"] > 0
    assert health["received"] + health["kernel_drops"] == sent


async def test_a_burst_of_ten_thousand_datagrams_with_the_default_buffer(
    router: RecordingRouter, bus: EventBus, clock: Clock
) -> None:
    udp = await started(UdpGoBitConfig(port=0), router, bus, clock)
    sent = 10_000
    try:
        t0 = time.perf_counter()
        await send(port_of(udp), [b"dance"], repeat=sent)
        sending_s = time.perf_counter() - t0
        last = -1
        async with asyncio.timeout(20):
            while udp.health()["received"] != last:
                last = udp.health()["received"]
                await asyncio.sleep(0.1)
        health = udp.health()
    finally:
        await udp.stop()
    print(
        f"burst: sent {sent} in {sending_s:.2f} s, read {health['received']}, kernel drops "
        f"{health['kernel_drops']}, buffer granted {health['receive_buffer_bytes']} B "
        f"(asked {health['receive_buffer_requested']})"
    )
    assert health["received"] <= sent
    if health["kernel_drops"] is not None:
        assert health["received"] + health["kernel_drops"] <= sent
