"""The daemon: driver, event bus, meal log, controller and inputs, started and stopped in order.

Start: driver (connect, settle), bus, store, controller (enable, ticker), inputs. Stop is the reverse:
inputs first (no new commands), then the controller (halt the arm), the driver, and the store last
so that the final events are on disk.
"""

from __future__ import annotations

import logging
from pathlib import Path

from feedd.commands import Command, CommandResult
from feedd.config import Config
from feedd.drivers.protocol import Driver, DriverOptions
from feedd.drivers.registry import load_driver_factory
from feedd.events import EventBus
from feedd.meal.controller import MealController
from feedd.meal.evaluation import TruthProbe
from feedd.store import MealLog

log = logging.getLogger(__name__)


class Daemon:
    def __init__(self, config: Config, *, data_dir: Path | None = None) -> None:
        self.config = config
        self.data_dir = data_dir or config.data_dir
        self._driver: Driver | None = None
        self._bus: EventBus | None = None
        self._store: MealLog | None = None
        self._controller: MealController | None = None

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
        self._driver = await factory(
            DriverOptions(realtime=cfg.driver.realtime, seed=cfg.driver.seed, settings=cfg.driver.settings)
        )
        self._bus = EventBus(self._driver.clock.now)
        self.data_dir.mkdir(parents=True, exist_ok=True)
        self._store = MealLog(self.data_dir / "meals.sqlite3")
        self._store.attach(self._bus)
        truth = self._driver.truth
        probe = TruthProbe(truth, self._driver.arm) if truth is not None else None
        self._controller = MealController(
            self._driver, cfg, self._bus, lockstep=not cfg.driver.realtime, probe=probe
        )
        await self._controller.start()
        log.info("feedd started: driver %s, data in %s", cfg.driver.name, self.data_dir)

    async def stop(self) -> None:
        if self._controller is not None:
            await self._controller.stop()
        if self._driver is not None:
            await self._driver.close()
        if self._store is not None:
            self._store.close()
        log.info("feedd stopped")
