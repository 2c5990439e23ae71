"""Find a driver by its entry-point name in the group ``feedd.drivers``, and what it declares.

The sim registers itself as ``pybullet``; a hardware plugin installed from another distribution adds
its own entry point and is chosen the same way, by name in the config.

Each driver also declares, under the same name in the group ``feedd.driver_settings``, a
``DriverDeclaration``: the pydantic model of its ``[driver.settings]`` table and the number of arm
joints. A declaration is data in a light module, separate from the factory, so ``feedd check-config``
validates the driver's table and the joint vectors without importing the driver (PyBullet, a hardware
SDK) or starting it, and feedd itself never imports sim.

A driver made of other drivers (the composite, feedd/drivers/composite.py) declares ``check_parts``
instead of a fixed joint count: it checks its parts' tables by their own declarations and says how
many joints its arm part has.

Camera-only plugins (a RealSense) register in ``feedd.cameras`` (a function of the cameras' table and
the clock that opens them) and ``feedd.camera_settings`` (the pydantic model of that table): they are
not drivers, only the cameras part of a composite.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from importlib.metadata import EntryPoint, entry_points
from typing import TypeVar, cast

from pydantic import BaseModel, ValidationError

from feedd.drivers.protocol import DriverFactory
from feedd.errors import ConfigError

M = TypeVar("M", bound=BaseModel)

GROUP = "feedd.drivers"
SETTINGS_GROUP = "feedd.driver_settings"
CAMERAS_GROUP = "feedd.cameras"
CAMERA_SETTINGS_GROUP = "feedd.camera_settings"

KeyProblem = tuple[str, str]  # (key path relative to the table checked, message)


@dataclass(frozen=True)
class PartsReport:
    """What a composite driver's ``check_parts`` found: problems keyed relative to [driver.settings],
    and its arm part's joint count (None when the arm part itself is unknown)."""

    problems: list[KeyProblem] = field(default_factory=list)
    arm_dof: int | None = None


@dataclass(frozen=True)
class DriverDeclaration:
    """What a driver states about itself before it runs: checked at config time."""

    settings_model: type[BaseModel]  # validates [driver.settings]; strict, unknown keys refused
    # Controlled arm joints: the length of every joint vector in the config (home_joints). None only
    # for a driver with ``check_parts``, whose arm part says it.
    arm_dof: int | None = None
    check_parts: Callable[[Mapping[str, object]], PartsReport] | None = None

    def __post_init__(self) -> None:
        if not (isinstance(self.settings_model, type) and issubclass(self.settings_model, BaseModel)):
            raise TypeError("settings_model must be a pydantic model class")
        if self.arm_dof is None:
            if self.check_parts is None:
                raise TypeError("arm_dof is needed unless check_parts gives it")
        elif isinstance(self.arm_dof, bool) or not isinstance(self.arm_dof, int) or self.arm_dof < 1:
            raise TypeError("arm_dof must be a positive integer")


def available_drivers() -> list[str]:
    return sorted(ep.name for ep in entry_points(group=GROUP))


def _named(group: str, name: str) -> EntryPoint | None:
    return next((ep for ep in entry_points(group=group) if ep.name == name), None)


def _unknown_driver(name: str) -> ConfigError:
    known = ", ".join(available_drivers()) or "none installed"
    return ConfigError(f"driver.name: no driver called {name!r} (available: {known})")


def load_driver_factory(name: str) -> DriverFactory:
    entry = _named(GROUP, name)
    if entry is None:
        raise _unknown_driver(name)
    return cast(DriverFactory, entry.load())


def load_driver_declaration(name: str) -> DriverDeclaration:
    """The declaration of driver ``name``; ConfigError (naming driver.name) if there is none.

    A driver without one is refused rather than trusted: its table and the joint vectors could then
    only fail once the arm is powered.
    """
    if _named(GROUP, name) is None:
        raise _unknown_driver(name)
    entry = _named(SETTINGS_GROUP, name)
    if entry is None:
        raise ConfigError(
            f"driver.name: driver {name!r} declares no settings (entry point {name} in the group "
            f"{SETTINGS_GROUP}), so driver.settings and poses.home_joints cannot be checked"
        )
    try:
        declaration = entry.load()
    except Exception as err:  # a broken plugin is a config problem, not a traceback
        raise ConfigError(
            f"driver.name: the declaration of driver {name!r} cannot be loaded: {err}"
        ) from None
    if not isinstance(declaration, DriverDeclaration):
        raise ConfigError(
            f"driver.name: {entry.value} is a {type(declaration).__name__}, not a DriverDeclaration"
        )
    return declaration


def _validated(model: type[M], raw: Mapping[str, object]) -> tuple[M | None, list[KeyProblem]]:
    try:
        return model.model_validate_json(json.dumps(dict(raw))), []
    except (TypeError, ValueError) as error:
        if not isinstance(error, ValidationError):
            return None, [("", str(error))]
        problems = []
        for item in error.errors():
            where = "".join(f"[{part}]" if isinstance(part, int) else f".{part}" for part in item["loc"])
            reason = "unknown setting" if item["type"] == "extra_forbidden" else item["msg"]
            problems.append((where.removeprefix("."), reason.removeprefix("Value error, ")))
        return None, problems


def settings_problems(model: type[BaseModel], raw: Mapping[str, object]) -> list[KeyProblem]:
    """The problems of a table against a driver's (or camera plugin's) model, keyed relative to it."""
    return _validated(model, raw)[1]


def join_key(prefix: str, relative: str) -> str:
    if not relative:
        return prefix
    return prefix + relative if relative.startswith("[") else f"{prefix}.{relative}"


def parse_driver_settings(model: type[M], raw: Mapping[str, object], path: str = "driver.settings") -> M:
    """Validate a driver's own table strictly: a bad key raises ConfigError naming its full path
    (``driver.settings.objects``). JSON mode, as feedd.config validates the file: TOML lists fill
    tuples and nothing is coerced. Drivers and plugins share this one parser."""
    value, problems = _validated(model, raw)
    if value is None:
        raise ConfigError("; ".join(f"{join_key(path, where)}: {reason}" for where, reason in problems))
    return value
