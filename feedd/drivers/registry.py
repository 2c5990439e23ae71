"""Find a driver by its entry-point name in the group ``feedd.drivers``.

The sim registers itself as ``pybullet``; a hardware plugin installed from another distribution adds
its own entry point and is chosen the same way, by name in the config.
"""

from __future__ import annotations

from importlib.metadata import entry_points
from typing import cast

from feedd.drivers.protocol import DriverFactory
from feedd.errors import ConfigError

GROUP = "feedd.drivers"


def available_drivers() -> list[str]:
    return sorted(ep.name for ep in entry_points(group=GROUP))


def load_driver_factory(name: str) -> DriverFactory:
    matches = [ep for ep in entry_points(group=GROUP) if ep.name == name]
    if not matches:
        known = ", ".join(available_drivers()) or "none installed"
        raise ConfigError(f"driver.name: no driver called {name!r} (available: {known})")
    return cast(DriverFactory, matches[0].load())
