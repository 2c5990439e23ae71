"""The EEG go-bit over UDP: an asyncio datagram endpoint that turns packets into commands.

Each datagram is checked cheapest first (size, source, then content) inside the loop's read callback,
which asyncio calls once per datagram and loop iteration, so a flood interleaves with the control
loop and the other inputs instead of starving them; commands go to the router through a bounded queue.

No exception escapes a datagram: anything unexpected is counted as the refusal ``internal_error`` and
logged rate-limited (one traceback for the first, for whoever fixes it). The socket asks the kernel
for a large receive buffer (``receive_buffer_bytes``), so a burst waits in the kernel rather than being
dropped, and health reports what the kernel granted and how many datagrams it dropped for this socket
(Linux: the ``drops`` column of /proc/net/udp for the socket's inode; asyncio's datagram transport
reads with recvfrom, so the per-packet SO_RXQ_OVFL counter is out of reach).
"""

from __future__ import annotations

import asyncio
import ipaddress
import logging
import os
import socket
import sys
from collections.abc import Callable
from pathlib import Path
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
# Linux's SO_RCVBUFFORCE (not exported by the socket module): exceeds net.core.rmem_max with CAP_NET_ADMIN.
SO_RCVBUFFORCE = getattr(socket, "SO_RCVBUFFORCE", 33 if sys.platform.startswith("linux") else None)


def set_receive_buffer(sock: socket.socket, requested: int) -> int:
    """Ask for ``requested`` bytes of receive buffer, forcing past the system cap when allowed, and
    return what the kernel granted (Linux reports twice the usable size: it counts its bookkeeping)."""
    if SO_RCVBUFFORCE is not None:
        try:
            sock.setsockopt(socket.SOL_SOCKET, SO_RCVBUFFORCE, requested)
            return int(sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF))
        except OSError:
            pass  # not privileged: the plain option, capped at net.core.rmem_max
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, requested)
    except OSError as exc:
        log.warning("udp go-bit: cannot set a receive buffer of %d bytes: %s", requested, exc)
    return int(sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF))


def kernel_drops(sock: socket.socket) -> int | None:
    """Datagrams the kernel dropped for ``sock`` (its receive buffer was full), or None where the
    figure is not available (not Linux, or /proc not mounted)."""
    try:
        inode = str(os.fstat(sock.fileno()).st_ino)
    except OSError:
        return None
    table = "/proc/net/udp6" if sock.family == socket.AF_INET6 else "/proc/net/udp"
    try:
        lines = Path(table).read_text().splitlines()[1:]
    except OSError:
        return None
    for line in lines:
        fields = line.split()
        # sl local rem st tx:rx tr:when retrnsmt uid timeout inode ref pointer drops
        if len(fields) >= 13 and fields[9] == inode:
            try:
                return int(fields[-1])
            except ValueError:
                return None
    return None


class _GoBitProtocol(asyncio.DatagramProtocol):
    def __init__(self, on_datagram: Callable[[bytes, tuple[Any, ...]], None]) -> None:
        self._on_datagram = on_datagram

    def datagram_received(self, data: bytes, addr: tuple[Any, ...]) -> None:
        self._on_datagram(data, addr)

    def error_received(self, exc: Exception) -> None:
        log.debug("udp go-bit socket error: %s", exc)  # ICMP errors of a peer; nothing to act on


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
        self._socket: socket.socket | None = None
        self.bound_address: tuple[str, int] | None = None
        self.receive_buffer_bytes: int | None = None  # as granted by the kernel
        self.internal_errors = 0

    async def start(self) -> None:
        if self._transport is not None:
            return
        if not self._config.enabled:
            self._health.set_listening(False, "disabled")
            return
        loop = asyncio.get_running_loop()
        family = socket.AF_INET6 if ":" in self._config.bind_address else socket.AF_INET
        sock = socket.socket(family, socket.SOCK_DGRAM)
        try:
            self.receive_buffer_bytes = set_receive_buffer(sock, self._config.receive_buffer_bytes)
            sock.bind((self._config.bind_address, self._config.port))
            sock.setblocking(False)
            transport, _ = await loop.create_datagram_endpoint(
                lambda: _GoBitProtocol(self._on_datagram), sock=sock
            )
        except OSError as exc:
            sock.close()
            self._health.set_listening(False, f"cannot bind: {exc}")
            raise
        self._socket = sock
        self._transport = transport
        host, port = transport.get_extra_info("sockname")[:2]
        self.bound_address = (host, port)
        self._queue.start()
        self._health.set_listening(True, f"{host}:{port}")

    async def stop(self) -> None:
        if self._transport is not None:
            self._transport.close()  # closes the socket too
            self._transport = None
            self._socket = None
        await self._queue.stop()
        self._health.set_listening(False, "stopped")

    def health(self) -> dict[str, Any]:
        bound = self.bound_address if self._transport is not None else None
        return self._health.as_dict() | {
            "address": f"{bound[0]}:{bound[1]}" if bound else None,
            "receive_buffer_requested": self._config.receive_buffer_bytes,
            "receive_buffer_bytes": self.receive_buffer_bytes,
            # Datagrams the kernel dropped before feedd read them (None: not measurable here).
            "kernel_drops": kernel_drops(self._socket) if self._socket is not None else None,
        }

    def _on_datagram(self, data: bytes, addr: tuple[Any, ...]) -> None:
        try:
            self._check_and_route(data, addr)
        except Exception as exc:  # a bug must cost one refusal, never the input or a log per packet
            self.internal_errors += 1
            if self.internal_errors == 1:
                log.error("udp go-bit: internal error on a datagram (counted from now on)", exc_info=True)
            self._health.refuse("internal_error", f"{type(exc).__name__}: {exc}")

    def _check_and_route(self, data: bytes, addr: tuple[Any, ...]) -> None:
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
