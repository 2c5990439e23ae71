"""The EEG go-bit over UDP: an asyncio datagram endpoint that turns packets into commands.

Each datagram is checked cheapest first (size, source, then content) inside the loop's read callback,
which asyncio calls once per datagram and loop iteration, so a flood interleaves with the control
loop and the other inputs instead of starving them; commands go to the router through a bounded queue.
"""

from __future__ import annotations

import asyncio
import ipaddress
import logging
import socket
from collections.abc import Callable
from typing import Any

from feedd.commands import Command, CommandKind, CommandRouter, CommandSource
from feedd.events import EventBus
from feedd.inputs.command_queue import CommandQueue
from feedd.inputs.go_guard import GoGuard, GoVerdict
from feedd.inputs.gobit_packet import GoBitDecoder, PacketRefusal
from feedd.inputs.health import InputHealth
from feedd.inputs.settings import UdpGoBitConfig

log = logging.getLogger("feedd.inputs.udp")

_Network = ipaddress.IPv4Network | ipaddress.IPv6Network


class _GoBitProtocol(asyncio.DatagramProtocol):
    def __init__(self, on_datagram: Callable[[bytes, tuple[Any, ...]], None]) -> None:
        self._on_datagram = on_datagram

    def datagram_received(self, data: bytes, addr: tuple[Any, ...]) -> None:
        self._on_datagram(data, addr)

    def error_received(self, exc: Exception) -> None:
        log.warning("udp go-bit socket error: %s", exc)


class UdpGoBitInput:
    name = "udp"

    def __init__(
        self, config: UdpGoBitConfig, router: CommandRouter, bus: EventBus, now: Callable[[], float]
    ) -> None:
        self._config = config
        self._health = InputHealth(self.name, bus, now, event_interval_s=config.event_interval_s)
        self._queue = CommandQueue(router, self._health, config.queue_size)
        self._guard = GoGuard(config.guard, now)
        key = config.shared_key.get_secret_value().encode() if config.shared_key else None
        self._decoder = GoBitDecoder(frozenset(CommandKind(c) for c in config.commands), key)
        self._allowed: list[_Network] = [
            ipaddress.ip_network(a, strict=False) for a in config.allowed_sources
        ]
        self._transport: asyncio.DatagramTransport | None = None
        self.bound_address: tuple[str, int] | None = None

    async def start(self) -> None:
        if self._transport is not None:
            return
        if not self._config.enabled:
            self._health.set_listening(False, "disabled")
            return
        loop = asyncio.get_running_loop()
        family = socket.AF_INET6 if ":" in self._config.bind_address else socket.AF_INET
        try:
            transport, _ = await loop.create_datagram_endpoint(
                lambda: _GoBitProtocol(self._on_datagram),
                local_addr=(self._config.bind_address, self._config.port),
                family=family,
            )
        except OSError as exc:
            self._health.set_listening(False, f"cannot bind: {exc}")
            raise
        self._transport = transport
        host, port = transport.get_extra_info("sockname")[:2]
        self.bound_address = (host, port)
        self._queue.start()
        self._health.set_listening(True, f"{host}:{port}")

    async def stop(self) -> None:
        if self._transport is not None:
            self._transport.close()
            self._transport = None
        await self._queue.stop()
        self._health.set_listening(False, "stopped")

    def health(self) -> dict[str, Any]:
        bound = self.bound_address if self._transport is not None else None
        return self._health.as_dict() | {"address": f"{bound[0]}:{bound[1]}" if bound else None}

    def _on_datagram(self, data: bytes, addr: tuple[Any, ...]) -> None:
        self._health.packet()
        host, port = str(addr[0]), int(addr[1])
        if len(data) > self._config.max_packet_bytes:
            self._health.refuse("oversized", f"{len(data)} bytes from {host}")
            return
        if not self._source_allowed(host):
            self._health.refuse("source_not_allowed", host)
            return
        packet = self._decoder.decode(data)
        if isinstance(packet, PacketRefusal):
            self._health.refuse(packet.reason, f"{packet.detail} from {host}")
            return
        if packet.kind is CommandKind.GO:
            verdict = self._guard.offer_go()
            self._health.pending = self._guard.pending
            if verdict is GoVerdict.REFRACTORY:
                self._health.refuse("refractory", f"go from {host} too soon after the last go")
                return
            if verdict is GoVerdict.PENDING:
                return
        else:
            self._guard.cancelled()
            self._health.pending = 0
        args: dict[str, Any] = {"address": host, "port": port, "form": packet.form}
        if packet.seq is not None:
            args["seq"] = packet.seq
        if not self._queue.offer(Command(packet.kind, CommandSource.UDP, args)):
            self._health.refuse("busy", f"{packet.kind.value} from {host}: commands queue full")
            return
        self._health.accept(packet.kind.value, address=host)

    def _source_allowed(self, host: str) -> bool:
        try:
            address = ipaddress.ip_address(host.split("%", 1)[0])
        except ValueError:
            return False
        if isinstance(address, ipaddress.IPv6Address) and address.ipv4_mapped is not None:
            address = address.ipv4_mapped
        return any(address in network for network in self._allowed)
