"""The caregiver's settings and named profiles, checked strictly against ``MealSettings``.

A change is a partial object of MealSettings' fields, validated in JSON mode (a string is never taken
for a number, an unknown key is refused with its name), merged over the current settings, and applied
by the controller (which refuses while the robot moves). With a profile active, the change is saved to
it too, so it survives a restart.
"""

from __future__ import annotations

import asyncio
import json
import logging
from typing import TYPE_CHECKING, Annotated, Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError, create_model

from api.errors import ApiError, validation_details
from feedd.config import MealSettings
from feedd.store import Profile

if TYPE_CHECKING:
    from api.daemon_surface import ServedDaemon

log = logging.getLogger(__name__)


def _patch_model() -> type[BaseModel]:
    """MealSettings with every field optional: the same bounds, units and descriptions, never copied."""
    fields: dict[str, Any] = {}
    for name, info in MealSettings.model_fields.items():
        annotation: Any = Annotated[(info.annotation, *info.metadata)] if info.metadata else info.annotation
        fields[name] = (annotation | None, Field(None, description=info.description))
    return create_model(
        "SettingsChange",
        __config__=ConfigDict(extra="forbid", strict=True),
        __doc__="Settings to change; a missing or null field keeps its value.",
        **fields,
    )


SettingsChange = _patch_model()


def _inline_refs(schema: dict[str, Any]) -> dict[str, Any]:
    defs = schema.pop("$defs", {})

    def walk(node: Any) -> Any:
        if isinstance(node, dict):
            ref = node.get("$ref")
            if isinstance(ref, str) and ref.startswith("#/$defs/"):
                return walk(defs[ref.removeprefix("#/$defs/")])
            return {k: walk(v) for k, v in node.items()}
        if isinstance(node, list):
            return [walk(v) for v in node]
        return node

    return dict(walk(schema))


CHANGE_SCHEMA = _inline_refs(SettingsChange.model_json_schema())
CHANGE_SCHEMA["description"] = (
    "Settings to change; a missing or null field keeps its value. speed_near_mps may not exceed "
    "speed_far_mps. Refused with 409 while the robot moves."
)


def parse_change(raw: Any) -> dict[str, Any]:
    """The fields a change sets, or a 422 naming each bad field."""
    if not isinstance(raw, dict):
        raise ApiError("config_invalid", "settings must be an object of fields to change", status=422)
    try:
        change = SettingsChange.model_validate_json(json.dumps(raw))
    except ValidationError as err:
        raise _invalid(err) from None
    except (TypeError, ValueError) as err:
        raise ApiError("config_invalid", f"settings are not plain JSON: {err}", status=422) from None
    return {k: v for k, v in change.model_dump(mode="json", exclude_unset=True).items() if v is not None}


def merged_settings(current: MealSettings, change: dict[str, Any]) -> MealSettings:
    """``current`` with ``change`` applied, checked as a whole (cross-field rules included)."""
    data = {**current.model_dump(mode="json"), **change}
    try:
        return MealSettings.model_validate_json(json.dumps(data))
    except ValidationError as err:
        raise _invalid(err) from None


def _invalid(err: ValidationError) -> ApiError:
    details = validation_details(err.errors())
    first = details[0] if details else {"loc": [], "message": str(err)}
    where = ".".join(first["loc"]) or "settings"
    more = f" (and {len(details) - 1} more)" if len(details) > 1 else ""
    return ApiError("config_invalid", f"{where}: {first['message']}{more}", status=422, details=details)


class SettingsService:
    """Settings and profiles of one daemon; every store call runs off the event loop."""

    def __init__(self, daemon: ServedDaemon) -> None:
        self._daemon = daemon
        self._lock = asyncio.Lock()  # one settings change at a time (controller + profile row agree)
        self.active: str | None = None  # the active profile's name, kept here so status reads no disk

    @property
    def current(self) -> MealSettings:
        return self._daemon.controller.settings

    async def change(self, raw: Any) -> MealSettings:
        change = parse_change(raw)
        async with self._lock:
            settings = merged_settings(self.current, change)
            self._apply(settings)
            if self.active is not None:
                await asyncio.to_thread(
                    self._daemon.store.save_profile, self.active, settings.model_dump(mode="json")
                )
            return self.current

    def _apply(self, settings: MealSettings) -> None:
        # The controller checks "not while moving" and validates again; its errors map to 409 / 422.
        self._daemon.controller.update_settings(settings.model_dump(mode="json"))

    async def save_profile(self, name: str, raw: dict[str, Any] | None) -> Profile:
        """Store ``raw`` merged over the current settings as profile ``name`` (create or replace)."""
        change = parse_change(raw or {})
        settings = merged_settings(self.current, change)
        async with self._lock:
            if self.active == name:
                self._apply(settings)  # first: while the robot moves the active profile cannot change
            return await asyncio.to_thread(
                self._daemon.store.save_profile, name, settings.model_dump(mode="json")
            )

    async def activate(self, name: str) -> MealSettings:
        async with self._lock:
            profile = await asyncio.to_thread(self._daemon.store.load_profile, name)
            settings = self._stored(profile)
            self._apply(settings)
            await asyncio.to_thread(self._daemon.store.set_active_profile, name)
            self.active = name
            return self.current

    async def delete(self, name: str) -> None:
        async with self._lock:
            await asyncio.to_thread(self._daemon.store.delete_profile, name)
            if self.active == name:
                self.active = None  # the settings in force stay; no profile records them any more

    def adopt_daemon_profile(self) -> str | None:
        """The profile the daemon put in force at its start (feedd.daemon.apply_active_profile): the
        daemon applies it, so ``feedd demo`` and a daemon without the API honour it too."""
        self.active = self._daemon.active_profile
        return self.active

    @staticmethod
    def _stored(profile: Profile) -> MealSettings:
        try:
            return MealSettings.model_validate_json(json.dumps(profile.settings))
        except ValidationError as err:
            bad = _invalid(err)
            raise ApiError(
                "config_invalid",
                f"profile {profile.name!r} holds settings this version refuses: {bad.message}",
                status=422,
                details=bad.details,
            ) from None
