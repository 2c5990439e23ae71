"""What the API uses of the daemon, as protocols: feedd.daemon.Daemon satisfies them, and so does the
small fake of the API's unit tests. Nothing else of the core is reached from api/."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Protocol

from feedd.commands import Command, CommandResult
from feedd.config import Config, MealSettings
from feedd.drivers.protocol import Camera
from feedd.events import EventBus
from feedd.flows import CameraOverlays
from feedd.inputs import SpeechInput, SwitchInput
from feedd.store import MealLog
from feedd.vision.mouth_finder import MouthEstimate


class ServedController(Protocol):
    settings: MealSettings

    @property
    def state(self) -> str: ...

    @property
    def moving(self) -> bool: ...

    def status(self) -> dict[str, Any]: ...

    def update_settings(self, changes: dict[str, Any]) -> MealSettings: ...

    def mouth_estimate(self) -> tuple[MouthEstimate | None, float]: ...

    def camera_overlays(self) -> CameraOverlays: ...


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

    async def calibrate_camera(self) -> dict[str, Any]:
        """Run the workspace camera's calibration; raises FeeddError (code not_available) without one."""
        ...

    @property
    def active_profile(self) -> str | None:
        """The profile whose settings the daemon put in force at start (None: the config's)."""
        ...

    @property
    def speech(self) -> SpeechInput | None: ...

    @property
    def switch(self) -> SwitchInput | None: ...
