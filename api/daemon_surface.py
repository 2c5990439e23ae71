"""What the API uses of the daemon, as protocols: feedd.daemon.Daemon satisfies them, and so does the
small fake of the API's unit tests. Nothing else of the core is reached from api/."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Protocol

from feedd.commands import Command, CommandResult
from feedd.config import Config, MealSettings
from feedd.drivers.protocol import Camera
from feedd.events import EventBus
from feedd.inputs import SpeechInput, SwitchInput
from feedd.store import MealLog
from feedd.vision.mouth_finder import MouthEstimate
from feedd.vision.spoon import SpoonCalibration, SpoonCheck


class ServedMeal(Protocol):
    @property
    def last_check(self) -> SpoonCheck | None: ...


class ServedController(Protocol):
    settings: MealSettings

    @property
    def state(self) -> str: ...

    @property
    def moving(self) -> bool: ...

    def status(self) -> dict[str, Any]: ...

    def update_settings(self, changes: dict[str, Any]) -> MealSettings: ...

    def mouth_estimate(self) -> tuple[MouthEstimate | None, float]: ...

    @property
    def spoon_cal(self) -> SpoonCalibration | None: ...

    @property
    def meal(self) -> ServedMeal | None: ...


class ServedDriver(Protocol):
    @property
    def cameras(self) -> Mapping[str, Camera]: ...


class ServedDaemon(Protocol):
    @property
    def config(self) -> Config: ...

    @property
    def controller(self) -> ServedController: ...

    @property
    def bus(self) -> EventBus: ...

    @property
    def store(self) -> MealLog: ...

    @property
    def driver(self) -> ServedDriver: ...

    async def submit(self, command: Command) -> CommandResult: ...

    def status(self) -> dict[str, Any]: ...

    @property
    def speech(self) -> SpeechInput | None: ...

    @property
    def switch(self) -> SwitchInput | None: ...
