"""Assistive switches: presses from the dashboard, the API or a Linux input device → commands.

The meaning of presses lives in feedd.inputs.switch_modes; this adapter feeds it events, asks whether
the robot is moving, submits the resulting command and, in scan mode, publishes which choice is
highlighted so that the dashboard can show it. evdev is optional: without it (or without a device)
the dashboard and the API still work.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from feedd.commands import Command, CommandResult, CommandRouter, CommandSource
from feedd.events import EventBus, EventKind
from feedd.inputs.health import InputHealth
from feedd.inputs.settings import SwitchConfig
from feedd.inputs.switch_modes import SwitchAction, SwitchEvent, SwitchIgnored, SwitchInterpreter

log = logging.getLogger("feedd.inputs.switch")


@dataclass(frozen=True)
class SwitchOutcome:
    event: SwitchEvent
    command: Command | None = None
    result: CommandResult | None = None
    ignored: str = ""  # reason code when the event did nothing
    detail: str = ""

    def as_dict(self) -> dict[str, Any]:
        return {
            "switch": self.event.switch,
            "pressed": self.event.pressed,
            "stamp": self.event.stamp,
            "ignored": self.ignored,
            "detail": self.detail,
            "command": self.result.as_dict() if self.result is not None else None,
        }


class SwitchInput:
    name = "switch"

    def __init__(
        self,
        config: SwitchConfig,
        router: CommandRouter,
        bus: EventBus,
        now: Callable[[], float],
        is_moving: Callable[[], bool],
        choices: Callable[[], Sequence[str]] = list,
    ) -> None:
        self._config = config
        self._router = router
        self._bus = bus
        self._now = now
        self._is_moving = is_moving
        self._choices = choices
        self._health = InputHealth(self.name, bus, now)
        self._interpreter = SwitchInterpreter(config, scan_started=now())
        self._lock = asyncio.Lock()  # events are interpreted one at a time, in arrival order
        self._tasks: list[asyncio.Task[None]] = []
        self._last_highlight: tuple[int, str] | None = None

    async def start(self) -> None:
        if not self._config.enabled:
            self._health.set_listening(False, "disabled")
            return
        self._interpreter.scan_started = self._now()
        detail = f"{self._config.mode} mode; dashboard and API"
        if self._config.evdev_device:
            try:
                reader = EvdevSwitchReader(self._config, self._now)
            except (ImportError, OSError) as exc:
                detail += f"; no input device ({exc})"
            else:
                self._tasks.append(asyncio.create_task(self._read_device(reader), name="switch-evdev"))
                detail += f"; {self._config.evdev_device}"
        if self._config.mode == "scan":
            self._tasks.append(asyncio.create_task(self._publish_scan(), name="switch-scan"))
        self._health.set_listening(True, detail)

    async def stop(self) -> None:
        for task in self._tasks:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task
        self._tasks.clear()
        self._health.set_listening(False, "stopped")

    def health(self) -> dict[str, Any]:
        return self._health.as_dict() | {"mode": self._config.mode, "highlight": self.highlight()}

    async def press(self, switch: str = "main", stamp: float | None = None) -> SwitchOutcome:
        return await self.handle(SwitchEvent(switch, True, self._now() if stamp is None else stamp))

    async def release(self, switch: str = "main", stamp: float | None = None) -> SwitchOutcome:
        return await self.handle(SwitchEvent(switch, False, self._now() if stamp is None else stamp))

    async def handle(self, event: SwitchEvent) -> SwitchOutcome:
        async with self._lock:
            self._health.packet()
            if not self._config.enabled:
                self._health.refuse("disabled", "switch input is disabled")
                return SwitchOutcome(event, ignored="disabled")
            action = self._interpreter.handle(event, moving=self._is_moving(), choices=list(self._choices()))
            if action is None:
                return SwitchOutcome(event)
            if isinstance(action, SwitchIgnored):
                self._health.refuse(action.reason, f"{event.switch}: {action.detail}")
                return SwitchOutcome(event, ignored=action.reason, detail=action.detail)
            return await self._submit(event, action)

    def highlight(self) -> dict[str, Any] | None:
        """Scan mode: the choice highlighted now."""
        if self._config.mode != "scan":
            return None
        choices = list(self._choices())
        index = self._interpreter.highlighted(self._now(), choices)
        return None if index is None else {"index": index, "choice": choices[index]}

    async def _submit(self, event: SwitchEvent, action: SwitchAction) -> SwitchOutcome:
        command = Command(action.kind, CommandSource.SWITCH, action.args)
        self._health.accept(action.kind.value, switch=event.switch)
        result = await self._router.submit(command)
        self._health.routed(result)
        return SwitchOutcome(event, command, result)

    async def _publish_scan(self) -> None:
        # Display only: which choice a press picks is computed from the press's own timestamp.
        while True:
            highlight = self.highlight()
            key = (highlight["index"], highlight["choice"]) if highlight else None
            if key != self._last_highlight:
                self._last_highlight = key
                self._bus.publish(EventKind.INPUT, input=self.name, event="scan", highlight=highlight)
            await asyncio.sleep(self._config.scan_interval_s / 5)

    async def _read_device(self, reader: EvdevSwitchReader) -> None:
        try:
            async for event in reader.events():
                await self.handle(event)
        except OSError as exc:
            self._health.set_listening(self._health.listening, f"input device lost: {exc}")
        finally:
            reader.close()


class EvdevSwitchReader:
    """Key presses of a Linux input device as switch events (needs the optional evdev package)."""

    def __init__(self, config: SwitchConfig, now: Callable[[], float]) -> None:
        import evdev

        assert config.evdev_device is not None
        self._evdev = evdev
        self._device = evdev.InputDevice(config.evdev_device)
        self._keys = config.evdev_keys
        self._now = now

    async def events(self) -> Any:
        async for raw in self._device.async_read_loop():
            event = self.translate(raw.type, raw.code, raw.value, raw.timestamp())
            if event is not None:
                yield event

    def translate(self, type_: int, code: int, value: int, kernel_stamp: float) -> SwitchEvent | None:
        if type_ != self._evdev.ecodes.EV_KEY or value == 2:  # 2 is auto-repeat while held
            return None
        names = self._evdev.ecodes.KEY.get(code, ())  # a name, or a list when codes share a value
        for name in [names] if isinstance(names, str) else names:
            if name in self._keys:
                return SwitchEvent(self._keys[name], value == 1, self._daemon_time(kernel_stamp))
        return None

    def _daemon_time(self, kernel_stamp: float) -> float:
        # The kernel stamps input events on the wall clock; carry the event's age over to the daemon's
        # clock so that hold durations come from the device, not from when the loop got round to them.
        age = max(0.0, time.time() - kernel_stamp)
        return self._now() - age

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self._device.close()
