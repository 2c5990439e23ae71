"""The mouth held open as a go at the mouth: an input for a person who has no other (issue 13).

Perception measures the lips' opening on each scene frame when this input is on (dlib's landmarks,
feedd/vision/lips.py) and publishes it with the frame's mouth (``mouth_opening`` on the PERCEPTION
event). This adapter reads those events. Only while the spoon waits at the mouth does an opening
count: there a mouth held open for ``hold_s`` (with hysteresis, a lost face starting it over, and a
refractory time) is one go, which the feed flow takes as "tilt the spoon in" (``spoon_tilt = on_go``)
or, once tilted, "done" (the spoon leaves). Anywhere else the hold starts over, so a mouth open while
the spoon comes in is not counted; and the feed flow refuses a go from the mouth in any other state,
or while the spoon does not tilt on go (an open mouth would send the spoon away with the food), so
nothing this input does can start a motion towards the face.
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Callable
from typing import Any

from feedd.commands import Command, CommandKind, CommandRouter, CommandSource
from feedd.events import Event, EventBus, EventKind
from feedd.inputs.health import InputHealth
from feedd.inputs.settings import MouthOpenConfig
from feedd.vision.lips import MouthOpenDetector, MouthOpenParams, load_lips

log = logging.getLogger("feedd.inputs.mouth_open")


def detector_params(config: MouthOpenConfig) -> MouthOpenParams:
    return MouthOpenParams(
        open_ratio=config.open_ratio,
        close_ratio=config.close_ratio,
        hold_s=config.hold_s,
        refractory_s=config.refractory_s,
        max_gap_s=config.max_gap_s,
    )


class MouthOpenInput:
    name = "mouth_open"

    def __init__(
        self,
        config: MouthOpenConfig,
        router: CommandRouter,
        bus: EventBus,
        now: Callable[[], float],
        at_mouth: Callable[[], bool],
    ) -> None:
        self._config = config
        self._router = router
        self._bus = bus
        self._at_mouth = at_mouth
        self._health = InputHealth(self.name, bus, now)
        self._detector = MouthOpenDetector(detector_params(config))
        self._unlisten: Callable[[], None] | None = None
        self._tasks: set[asyncio.Task[None]] = set()
        self.last_opening: float | None = None

    async def start(self) -> None:
        """Refuses to start, with a ConfigError naming the extra, without dlib and its model (perception
        loaded them already when it could; this is where their absence is reported)."""
        if not self._config.enabled:
            self._health.set_listening(False, "disabled")
            return
        await asyncio.to_thread(load_lips)
        self._unlisten = self._bus.listen(self._on_event)
        self._health.set_listening(True, f"open {self._config.hold_s:g} s at the mouth is a go")

    async def stop(self) -> None:
        if self._unlisten is not None:
            self._unlisten()
            self._unlisten = None
        for task in list(self._tasks):
            task.cancel()
        self._tasks.clear()
        self._health.set_listening(False, "stopped")

    def health(self) -> dict[str, Any]:
        return self._health.as_dict() | {
            "opening": self.last_opening,
            "open": self._detector.is_open,
            "open_ratio": self._config.open_ratio,
        }

    def _on_event(self, event: Event) -> None:
        if event.kind is not EventKind.PERCEPTION or event.data.get("sensor") != "scene":
            return
        if "mouth_opening" not in event.data:
            return  # perception is not measuring lips (it could not load them)
        opening = event.data["mouth_opening"]
        self.last_opening = opening
        stamp = float(event.data.get("frame_stamp", event.stamp))
        if not self._at_mouth():
            self._detector.elsewhere(stamp, opening)  # only a hold at the mouth counts
            return
        self._health.packet()
        if self._detector.update(stamp, opening):
            task = asyncio.get_running_loop().create_task(self._go(opening))
            self._tasks.add(task)
            task.add_done_callback(self._tasks.discard)

    async def _go(self, opening: float | None) -> None:
        held = self._config.hold_s
        result = await self._router.submit(
            Command(CommandKind.GO, CommandSource.MOUTH, {"mouth_opening": opening, "held_s": held})
        )
        self._health.routed(result)
        log.info("mouth open %.1f s at the mouth: go %s", held, "taken" if result.accepted else "refused")
