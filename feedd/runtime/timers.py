"""Sleeping on the daemon's clock.

No meal logic calls asyncio.sleep() or time.time() for its own timing: it waits on these timers, which
the control ticker fires after each ``clock.advance``. In the sim's fast mode, time therefore passes
only as fast as the ticker steps the physics, and a 3 s auto-continue takes 3 s of sim time.
"""

from __future__ import annotations

import asyncio
import heapq
import itertools
from collections.abc import Callable


class ClockTimers:
    def __init__(self, now: Callable[[], float]) -> None:
        self.now = now
        self._heap: list[tuple[float, int, asyncio.Future[None]]] = []
        self._ids = itertools.count()

    async def sleep_until(self, deadline: float) -> None:
        if deadline <= self.now():
            await asyncio.sleep(0)  # still a suspension point, like asyncio.sleep(0)
            return
        fut: asyncio.Future[None] = asyncio.get_running_loop().create_future()
        heapq.heappush(self._heap, (deadline, next(self._ids), fut))
        await fut

    async def sleep(self, seconds: float) -> None:
        await self.sleep_until(self.now() + seconds)

    async def next_tick(self) -> None:
        """Wake after the next clock advance."""
        await self.sleep_until(self.now() + 1e-9)

    def fire(self) -> None:
        now = self.now()
        while self._heap and self._heap[0][0] <= now:
            _, _, fut = heapq.heappop(self._heap)
            if not fut.done():
                fut.set_result(None)
