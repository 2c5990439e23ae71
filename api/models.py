"""What the API answers and accepts, as pydantic models: they are the OpenAPI schema at /docs.

Response models allow extra fields where the daemon's dictionaries may grow (status, events), so a new
field in the core reaches clients without breaking the schema; request models forbid them.
"""

from __future__ import annotations

import json
import math
from typing import Any

from pydantic import BaseModel, ConfigDict, Field

from feedd.config import MealSettings


class Open(BaseModel):
    model_config = ConfigDict(extra="allow")


class Closed(BaseModel):
    model_config = ConfigDict(extra="forbid")


class ErrorOut(Closed):
    code: str = Field(description="Stable error code a UI keys on (command_refused, robot_moving, ...).")
    message: str = Field(description="Why, in words for a person.")
    status: int = Field(description="The HTTP status (also in WebSocket error frames).")
    details: list[dict[str, Any]] | None = Field(
        None, description="Field errors of a 422: loc, message, type."
    )
    result: CommandResultOut | None = Field(None, description="The refused command's result.")


class CommandResultOut(Closed):
    id: int
    command: str
    source: str
    args: dict[str, Any]
    accepted: bool
    state_before: str
    state_after: str
    reason: str
    code: str


class CommandBody(Closed):
    args: dict[str, Any] = Field(
        default_factory=dict, description='Arguments of the command, e.g. {"food": "rice"} for start_meal.'
    )


class MealNow(Open):
    meal_id: str
    food: str | None = None
    bite_index: int = 0
    bites_taken: int = 0
    attempt: int = 0
    path_length_m: float | None = None


class MouthNow(Open):
    position: list[float] = Field(description="Mouth in the robot base frame, m.")
    age_s: float = Field(description="Age of the estimate in clock seconds.")
    method: str | None = None


class HealthOut(Open):
    arm: str = Field(description="ok, degraded, fault or disconnected.")
    cameras: dict[str, str] = Field(default_factory=dict)
    inputs: dict[str, Any] | None = Field(None, description="Health of the input adapters, when they run.")


class StatusOut(Open):
    state: str = Field(description="The state machine's state.")
    description: str = Field(description="The state in words for a caregiver.")
    moving: bool = Field(description="The arm is moving: settings are locked.")
    busy: bool = Field(False, description="Moving, or in the middle of a step (the spoon check).")
    waiting_for: str = Field(description="What the robot waits for (empty while it works).")
    pending: str | None = Field(None, description="The step a go starts, while waiting for go.")
    autonomy: str
    estopped: bool = False
    fault: str | None = None
    clock: float = Field(description="The daemon's clock, s.")
    meal: MealNow | None = None
    flow: str | None = Field(None, description="The flow that runs now: feed, drink, give.")
    drink: dict[str, Any] | None = Field(
        None, description="The drink flow's part: sub_task, tilt_deg, tilt_max_deg, sips, cup."
    )
    give: dict[str, Any] | None = Field(None, description="The give flow's part: object, stage, handed_over.")
    objects: list[dict[str, Any]] | None = Field(
        None,
        description="The object table: name, kind, colours, position, side, age_s, bbox_px [x, y, w, h] "
        "in the workspace camera image.",
    )
    mouth: MouthNow | None = Field(None, description="The last mouth estimate and its age.")
    mouth_age_s: float | None = Field(None, description="Age of the last mouth estimate, s (null: none yet).")
    health: HealthOut
    profile: str | None = Field(None, description="The active settings profile.")
    clients: int = Field(0, description="WebSocket clients connected.")


class SettingsOut(Closed):
    profile: str | None = Field(description="The active profile (null: the config file's settings).")
    locked: bool = Field(description="True while the robot moves: changes are refused with 409.")
    settings: MealSettings


class ProfileOut(Closed):
    name: str
    settings: dict[str, Any]
    created_at: float = Field(description="Wall-clock seconds since the epoch.")
    updated_at: float = Field(description="Wall-clock seconds since the epoch.")
    active: bool = False


class ProfilesOut(Closed):
    active: str | None
    items: list[ProfileOut]


class ProfileBody(Closed):
    settings: dict[str, Any] | None = Field(
        None,
        description="Settings to store, merged over the current ones (omit to store the current settings). "
        "Checked like PATCH /settings.",
    )


class BiteOut(Open):
    meal_id: str
    bite_index: int | None = None
    result: str | None = None
    estimated_grams: float | None = None
    true_grams: float | None = None
    rescoops: int | None = None
    mouth_error_m: float | None = None
    path_length_m: float | None = None
    duration_s: float | None = None
    wall_time: float | None = None
    food: str | None = Field(None, description="What the bowl the bite came from held.")
    bowl: str | None = Field(None, description="The bowl the bite came from (a meal may use several).")


class ScoopOut(Open):
    meal_id: str
    bite_index: int | None = None
    attempt: int | None = None
    correlation: float | None = None
    estimated_grams: float | None = None
    enough: bool | None = None
    food: str | None = Field(None, description="What the bowl the scoop came from held.")
    bowl: str | None = Field(None, description="The bowl the scoop came from.")


class ResultOut(Open):
    """A flow's result of any kind, as the meal log stored it: these fields, and the event's own fields
    (a sip: ml, spilled_ml, tilt_deg, ...; a hand-over: object, handed_over, ...)."""

    kind: str = Field(description="The result kind: sip, handover, tool, scoop, bite, ...")
    meal_id: str | None = Field(None, description="The meal it happened in (null: none was open).")
    run_id: str | None = Field(None, description="The flow's run (the meal id when the flow gives none).")
    source: str | None = Field(None, description="Where its command came from: speech, http, ...")
    command_id: int | str | None = Field(None, description="The id of that command (see GET /commands).")
    stamp: float | None = Field(None, description="The daemon's clock, s.")
    wall_time: float = Field(description="Wall-clock seconds since the epoch.")


class ResultsPage(Closed):
    kind: str
    items: list[ResultOut]
    limit: int
    offset: int
    next_offset: int | None


class MealSummaryOut(Open):
    id: str
    status: str = Field(description="open, ended or interrupted.")
    food: str | None = None
    autonomy: str | None = None
    started_at: float
    ended_at: float | None = None
    duration_s: float | None = None
    bites_taken: int
    bite_attempts: int
    rescoops: int
    grams_estimated: float
    grams_true: float | None = None
    path_length_m: float
    end_reason: str | None = None


class MealOut(MealSummaryOut):
    bites: list[BiteOut]
    scoops: list[ScoopOut]
    sips: list[ResultOut] = Field(default_factory=list, description="Sips in this meal (drink flow).")
    handovers: list[ResultOut] = Field(default_factory=list, description="Hand-overs in this meal.")
    tools: list[ResultOut] = Field(default_factory=list, description="Tool changes in this meal.")


class Page(Closed):
    limit: int
    offset: int
    next_offset: int | None = Field(description="Offset of the next page (null: this is the last one).")


def page(rows: list[Any], limit: int, offset: int) -> dict[str, Any]:
    """One page from ``limit + 1`` rows: the extra row only says that there is a next page."""
    more = len(rows) > limit
    return {
        "items": rows[:limit],
        "limit": limit,
        "offset": offset,
        "next_offset": offset + limit if more else None,
    }


class MealsPage(Page):
    items: list[MealSummaryOut]


class CommandRecordOut(Open):
    meal_id: str | None = None
    command: str | None = None
    source: str | None = None
    accepted: bool | None = None
    reason: str | None = None
    code: str | None = None
    wall_time: float | None = None


class CommandsPage(Page):
    items: list[CommandRecordOut]


class CalibrationOut(Open):
    """The camera-to-robot calibration's outcome (fields from the calibration: residuals, error, ...)."""


class FaultOut(Open):
    meal_id: str | None = None
    code: str
    message: str | None = None
    state: str | None = None
    wall_time: float | None = None


class FaultsPage(Page):
    items: list[FaultOut]


ErrorOut.model_rebuild()


def _jsonable(value: Any) -> Any:
    """What json.dumps cannot encode by itself: numpy scalars and arrays, tuples inside sets."""
    if hasattr(value, "tolist"):
        return value.tolist()
    if isinstance(value, set | frozenset):
        return sorted(value, key=str)
    return str(value)


def _finite(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(v) for v in value]
    return value


def to_json(frame: dict[str, Any]) -> str:
    """A frame as strict JSON (a browser's JSON.parse refuses NaN): non-finite numbers become null."""
    try:
        return json.dumps(frame, default=_jsonable, allow_nan=False)
    except ValueError:
        return json.dumps(_finite(json.loads(json.dumps(frame, default=_jsonable))), allow_nan=False)
