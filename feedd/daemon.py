"""The daemon: driver, event bus, meal log, controller and inputs, started and stopped in order.

Start: driver (connect, settle), bus, store, controller (the active profile's settings put in force,
then enable and ticker), inputs. Every way of running feedd (``feedd run``, ``feedd demo``, the tests)
goes through here, so the active profile holds for all of them, with or without the API. Stop is the reverse:
inputs first (no new commands), then the controller (halt the arm), the driver, and the store last
so that the final events are on disk.
"""

from __future__ import annotations

import asyncio
import json
import logging
from pathlib import Path
from typing import Any, Protocol

from pydantic import ValidationError

from feedd.commands import Command, CommandResult
from feedd.config import Config, MealSettings
from feedd.drivers.protocol import Driver, DriverOptions
from feedd.drivers.registry import load_driver_factory
from feedd.errors import FeeddError
from feedd.events import EventBus
from feedd.flows import MealController
from feedd.flows.feed import FeedState, TruthProbe
from feedd.inputs import LslMarkerInput, MouthOpenInput, SpeechInput, SwitchInput, UdpGoBitInput
from feedd.store import MealLog

log = logging.getLogger(__name__)


class Input(Protocol):
    async def start(self) -> None: ...

    async def stop(self) -> None: ...

    def health(self) -> dict[str, Any]: ...


class SettingsTarget(Protocol):
    def update_settings(self, changes: dict[str, Any]) -> MealSettings: ...


def apply_active_profile(store: MealLog, target: SettingsTarget) -> str | None:
    """Put the active profile's settings in force (before the robot moves); returns its name.

    A profile this version refuses (a setting renamed or out of bounds since it was saved) must not keep
    the robot from starting: it is logged and no longer active, and the config's settings stay."""
    profile = store.active_profile()
    if profile is None:
        return None
    try:
        settings = MealSettings.model_validate_json(json.dumps(profile.settings))
        target.update_settings(settings.model_dump(mode="json"))
    except (ValidationError, FeeddError) as err:
        why = err.message if isinstance(err, FeeddError) else str(err).splitlines()[0]
        log.warning(
            "the active profile %r is not applied (%s); the config's settings stay", profile.name, why
        )
        store.set_active_profile(None)
        return None
    log.info("settings of profile %r in force", profile.name)
    return profile.name


class Daemon:
    def __init__(self, config: Config, *, data_dir: Path | None = None) -> None:
        self.config = config
        self.data_dir = data_dir or config.data_dir
        self._driver: Driver | None = None
        self._bus: EventBus | None = None
        self._store: MealLog | None = None
        self._controller: MealController | None = None
        self.inputs: dict[str, Input] = {}
        self.input_errors: dict[str, str] = {}
        self._active_profile: str | None = None

    @property
    def active_profile(self) -> str | None:
        """The profile whose settings were put in force at start (the API tracks changes after)."""
        return self._active_profile

    @property
    def driver(self) -> Driver:
        assert self._driver is not None, "daemon not started"
        return self._driver

    @property
    def bus(self) -> EventBus:
        assert self._bus is not None, "daemon not started"
        return self._bus

    @property
    def store(self) -> MealLog:
        assert self._store is not None, "daemon not started"
        return self._store

    @property
    def controller(self) -> MealController:
        assert self._controller is not None, "daemon not started"
        return self._controller

    async def submit(self, command: Command) -> CommandResult:
        """The command router every input uses."""
        return await self.controller.submit(command)

    async def start(self) -> None:
        cfg = self.config
        factory = load_driver_factory(cfg.driver.name)
        self.data_dir.mkdir(parents=True, exist_ok=True)
        # The log first: one in use by another feedd is refused before any driver is started.
        store = MealLog(self.data_dir / "meals.sqlite3")
        driver = cfg.driver
        options = DriverOptions(realtime=driver.realtime, seed=driver.seed, settings=driver.settings)
        try:
            self._driver = await factory(options)
        except BaseException:
            store.close()
            raise
        self._store = store
        try:
            await self._start_on(self._driver)
        except BaseException:
            await self.stop()  # what was opened is closed: the driver, the log (its lock), any input
            raise
        log.info("feedd started: driver %s, data in %s", cfg.driver.name, self.data_dir)

    async def _start_on(self, driver: Driver) -> None:
        cfg = self.config
        assert self._store is not None
        self._bus = EventBus(driver.clock.now)
        self._store.attach(self._bus)
        truth = driver.truth
        probe = TruthProbe(truth, driver.arm) if truth is not None else None
        self._controller = MealController(
            driver,
            cfg,
            self._bus,
            lockstep=not cfg.driver.realtime,
            probe=probe,
            resumable=self._store.resumable_meal(),  # the meal a crash cut short, offered for resuming
        )
        self._active_profile = apply_active_profile(self._store, self._controller)
        # Lockstep: the clock stands at 0 until the daemon is up. How many ticks ran while an input
        # started (a recogniser loading in a thread) was the machine's speed, and it moved the meal.
        started: asyncio.Future[None] = asyncio.get_running_loop().create_future()
        self._controller.loop.hold(started)
        try:
            await self._controller.start(arm_watchdog=False)
            await self._start_inputs()
            self._controller.arm_watchdog()  # nothing could ask for motion before the inputs were up
        finally:
            started.set_result(None)

    @property
    def speech(self) -> SpeechInput | None:
        found = self.inputs.get("speech")
        return found if isinstance(found, SpeechInput) else None

    @property
    def switch(self) -> SwitchInput | None:
        found = self.inputs.get("switch")
        return found if isinstance(found, SwitchInput) else None

    async def _start_inputs(self) -> None:
        cfg, bus, now = self.config.inputs, self.bus, self.driver.clock.now
        controller = self.controller
        candidates: dict[str, Input] = {}
        if cfg.udp.enabled:
            candidates["udp"] = UdpGoBitInput(cfg.udp, self, bus, now)
        if cfg.speech.enabled:
            candidates["speech"] = SpeechInput(cfg.speech, self, bus, now)
        if cfg.switch.enabled:
            moving = lambda: controller.moving  # noqa: E731 - the switch asks at each press
            candidates["switch"] = SwitchInput(cfg.switch, self, bus, now, is_moving=moving)
        if cfg.lsl.enabled:
            candidates["lsl"] = LslMarkerInput(cfg.lsl, self, bus, now)
        if cfg.mouth_open.enabled:
            at_mouth = lambda: controller.state is FeedState.WAITING_BITE  # noqa: E731 - asked per frame
            candidates["mouth_open"] = MouthOpenInput(cfg.mouth_open, self, bus, now, at_mouth=at_mouth)
        for name, adapter in candidates.items():
            try:
                await adapter.start()
            except Exception as err:  # one broken input must not take the others (or the e-stop) down
                log.error("input %s did not start: %s", name, err)
                self.input_errors[name] = str(err)
                continue
            self.inputs[name] = adapter

    async def calibrate_camera(self) -> dict[str, Any]:
        """The workspace camera's three-point calibration (feedd.flows.give): the arm moves."""
        from feedd.flows.give import calibrate_workspace_camera

        return await calibrate_workspace_camera(self.controller)

    def status(self) -> dict[str, Any]:
        """The controller's status with the health of each input."""
        status = self.controller.status()
        inputs: dict[str, Any] = {name: adapter.health() for name, adapter in self.inputs.items()}
        for name, error in self.input_errors.items():
            inputs[name] = {"listening": False, "error": error}
        status["health"]["inputs"] = inputs
        return status

    async def stop(self) -> None:
        for name, adapter in self.inputs.items():
            try:
                await adapter.stop()
            except Exception:
                log.exception("input %s did not stop cleanly", name)
        self.inputs.clear()
        if self._controller is not None:
            await self._controller.stop()
        if self._driver is not None:
            await self._driver.close()
        if self._store is not None:
            self._store.close()
        log.info("feedd stopped")
