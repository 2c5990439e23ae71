"""Lab Streaming Layer: an inlet on a string marker stream, its markers mapped to commands.

pylsl blocks (stream look-up, pull_sample), so the inlet lives in its own thread and hands each
marker to the event loop; from there it goes through the same false-positive guard as the UDP
go-bit and a bounded queue to the router. pylsl is optional: without it the input reports why.
"""

from __future__ import annotations

import asyncio
import logging
import threading
from collections.abc import Callable
from typing import Any

from feedd.commands import Command, CommandKind, CommandRouter, CommandSource
from feedd.events import EventBus
from feedd.inputs.command_queue import CommandQueue
from feedd.inputs.go_guard import GoGuard, GoVerdict
from feedd.inputs.health import InputHealth
from feedd.inputs.settings import LslConfig

log = logging.getLogger("feedd.inputs.lsl")

_MAX_MARKER_CHARS = 64


def pylsl_missing() -> str | None:
    try:
        import pylsl  # noqa: F401
    except (ImportError, OSError, RuntimeError) as exc:  # RuntimeError: liblsl failed to load
        return f"pylsl cannot load ({exc}); pip install pylsl"
    return None


class LslMarkerInput:
    name = "lsl"

    def __init__(
        self, config: LslConfig, router: CommandRouter, bus: EventBus, now: Callable[[], float]
    ) -> None:
        self._config = config
        self._health = InputHealth(self.name, bus, now)
        self._queue = CommandQueue(router, self._health, config.queue_size)
        self._guard = GoGuard(config.guard, now)
        self._markers = {marker: CommandKind(kind) for marker, kind in config.markers.items()}
        self._stopping = threading.Event()
        self._thread: threading.Thread | None = None
        self._loop: asyncio.AbstractEventLoop | None = None

    async def start(self) -> None:
        if not self._config.enabled:
            self._health.set_listening(False, "disabled")
            return
        missing = pylsl_missing()
        if missing:
            self._health.set_listening(False, missing)
            return
        self._loop = asyncio.get_running_loop()
        self._queue.start()
        self._stopping.clear()
        self._thread = threading.Thread(target=self._run, name="lsl-inlet", daemon=True)
        self._thread.start()
        self._health.set_listening(False, f"looking for stream {self._config.stream_name!r}")

    async def stop(self) -> None:
        self._stopping.set()
        if self._thread is not None:
            await asyncio.to_thread(self._thread.join, self._config.resolve_timeout_s + 1.0)
            self._thread = None
        await self._queue.stop()
        self._health.set_listening(False, "stopped")

    def health(self) -> dict[str, Any]:
        return self._health.as_dict() | {"stream": self._config.stream_name}

    # -- the inlet thread ----------------------------------------------------------------------------

    def _run(self) -> None:
        import pylsl

        try:
            while not self._stopping.is_set():
                found = pylsl.resolve_byprop(
                    "name", self._config.stream_name, 1, self._config.resolve_timeout_s
                )
                if not found:
                    continue
                inlet = pylsl.StreamInlet(found[0], recover=True)
                try:
                    self._pull(inlet, found[0].source_id())
                finally:
                    inlet.close_stream()
        except Exception as exc:
            log.exception("lsl inlet stopped")
            self._from_thread(self._health.set_listening, False, f"inlet failed: {exc}")

    def _pull(self, inlet: Any, source_id: str) -> None:
        import pylsl

        inlet.open_stream(timeout=self._config.resolve_timeout_s)
        self._from_thread(
            self._health.set_listening, True, f"stream {self._config.stream_name!r} ({source_id})"
        )
        while not self._stopping.is_set():
            try:
                sample, stamp = inlet.pull_sample(timeout=0.2)
            except pylsl.LostError:
                self._from_thread(self._health.set_listening, False, "stream lost; looking again")
                return
            if sample is not None:
                self._from_thread(self._on_marker, sample, stamp)

    def _from_thread(self, callback: Callable[..., None], *args: Any) -> None:
        loop = self._loop
        if loop is not None and not loop.is_closed():
            loop.call_soon_threadsafe(callback, *args)

    # -- on the event loop ---------------------------------------------------------------------------

    def _on_marker(self, sample: list[Any], lsl_stamp: float) -> None:
        self._health.packet()
        if len(sample) != 1 or not isinstance(sample[0], str):
            self._health.refuse("malformed", f"not a single string marker: {sample!r:.64}")
            return
        marker = sample[0].strip()
        if len(marker) > _MAX_MARKER_CHARS:
            self._health.refuse("oversized", f"marker of {len(marker)} characters")
            return
        kind = self._markers.get(marker)
        if kind is None:
            self._health.refuse("unknown_marker", repr(marker))
            return
        if kind is CommandKind.GO:
            verdict = self._guard.offer_go()
            self._health.pending = self._guard.pending
            if verdict is GoVerdict.REFRACTORY:
                self._health.refuse("refractory", "go marker too soon after the last go")
                return
            if verdict is GoVerdict.PENDING:
                return
        else:
            self._guard.cancelled()
            self._health.pending = 0
        command = Command(
            kind,
            CommandSource.LSL,
            {"marker": marker, "stream": self._config.stream_name, "lsl_time": lsl_stamp},
        )
        if not self._queue.offer(command):
            self._health.refuse("busy", f"{kind.value}: commands queue full")
            return
        self._health.accept(kind.value, marker=marker)
