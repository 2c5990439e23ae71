"""A bounded queue between a packet callback and the router.

Datagram callbacks and LSL threads cannot await; they put commands here and one task submits them in
order. The bound keeps a flood of valid packets from building a backlog of stale commands: when the
queue is full the new command is refused (busy) instead of queued.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging

from feedd.commands import Command, CommandRouter
from feedd.inputs.health import InputHealth

log = logging.getLogger("feedd.inputs")


class CommandQueue:
    def __init__(self, router: CommandRouter, health: InputHealth, maxsize: int) -> None:
        self._router = router
        self._health = health
        self._queue: asyncio.Queue[Command] = asyncio.Queue(maxsize)
        self._task: asyncio.Task[None] | None = None
        self.router_errors = 0  # the first is logged with its traceback, all are counted in health

    def start(self) -> None:
        if self._task is None:
            self._task = asyncio.get_running_loop().create_task(
                self._drain(), name=f"{self._health.name}-commands"
            )

    async def stop(self) -> None:
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
            self._task = None

    def offer(self, command: Command) -> bool:
        """Queue a command; False when the queue is full (the caller counts it as busy)."""
        try:
            self._queue.put_nowait(command)
        except asyncio.QueueFull:
            return False
        return True

    async def _drain(self) -> None:
        while True:
            command = await self._queue.get()
            try:
                result = await self._router.submit(command)
            except Exception as exc:  # a broken router must not stop the input, nor log per packet
                self.router_errors += 1
                if self.router_errors == 1:
                    log.exception("%s: router failed on %s", self._health.name, command.kind.value)
                self._health.refuse("internal_error", f"router failed on {command.kind.value}: {exc!r}")
                continue
            self._health.routed(result)
