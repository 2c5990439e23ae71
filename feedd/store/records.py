"""What the meal log reads back: frozen records with ``as_dict()`` for the API.

Times: ``*_at`` and ``wall_time`` are wall-clock seconds since the epoch (when it happened for a
person); ``stamp`` is the daemon's clock (the sim's clock may run faster than real time), and
durations come from it.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Literal

Point = tuple[float, float, float]
MealStatus = Literal["open", "ended", "interrupted"]


@dataclass(frozen=True)
class _Record:
    def as_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class MealSummary(_Record):
    """One meal with its totals.

    A BITE event summarises its whole bite (its re-scoops, its path, its duration); the SCOOP rows of
    a bite only count toward the totals when the bite never finished (the meal was interrupted).
    """

    id: str
    status: MealStatus
    food: str | None
    autonomy: str | None
    started_at: float
    ended_at: float | None
    duration_s: float | None  # clock time from start to end (or to the last event, if interrupted)
    bites_taken: int
    bite_attempts: int  # bites offered, whatever their result (taken, timeout, skipped, cancelled)
    rescoops: int
    grams_estimated: float  # over taken bites
    grams_true: float | None  # over taken bites; None without ground truth (hardware)
    path_length_m: float  # spoon-tip distance travelled
    end_reason: str | None


@dataclass(frozen=True)
class ResumableMeal(_Record):
    """A meal cut short by a crash, offered for resuming: the same id, its bites counted on."""

    meal_id: str
    food: str | None
    autonomy: str | None
    bites_taken: int
    last_bite_index: int  # the next bite is last_bite_index + 1
    started: float  # wall-clock seconds since the epoch


@dataclass(frozen=True)
class ScoopRecord(_Record):
    meal_id: str
    bite_index: int | None
    attempt: int | None  # 1 = first scoop, 2.. = re-scoops
    scoop_point: Point | None
    correlation: float | None
    estimated_grams: float | None
    enough: bool | None
    true_grams: float | None
    path_length_m: float | None
    stamp: float | None
    wall_time: float
    # What the bowl held and which bowl it was (a meal may scoop from several); None in an older log.
    food: str | None = None
    bowl: str | None = None


@dataclass(frozen=True)
class BiteRecord(_Record):
    meal_id: str
    bite_index: int | None
    result: str | None  # taken, timeout, skipped, cancelled
    estimated_grams: float | None
    true_grams: float | None
    rescoops: int | None
    mouth_error_m: float | None
    mouth_estimate: Point | None
    path_length_m: float | None
    duration_s: float | None
    stamp: float | None
    wall_time: float
    food: str | None = None  # as ScoopRecord: the bowl the bite came from
    bowl: str | None = None


@dataclass(frozen=True)
class ResultRecord(_Record):
    """A flow's result of any kind (a sip, a hand-over, a tool change), as the generic path stored it:
    the fields every result has, and the event's own fields in ``data`` (nested ones decoded)."""

    kind: str
    meal_id: str | None
    run_id: str | None
    source: str | None  # the command that led to it: speech, http, udp, ... (when the flow says)
    command_id: int | str | None
    stamp: float | None
    wall_time: float
    data: dict[str, Any]

    def as_dict(self) -> dict[str, Any]:
        own = {k: v for k, v in dataclasses.asdict(self).items() if k != "data"}
        return {**self.data, **own}


@dataclass(frozen=True)
class Meal(_Record):
    summary: MealSummary
    bites: tuple[BiteRecord, ...]
    scoops: tuple[ScoopRecord, ...]
    # The meal's results of other kinds, by table: {"sips": (...), "handovers": (...), "tools": (...)}
    results: dict[str, tuple[ResultRecord, ...]] = dataclasses.field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        return {
            **self.summary.as_dict(),
            "bites": [b.as_dict() for b in self.bites],
            "scoops": [s.as_dict() for s in self.scoops],
            **{table: [r.as_dict() for r in rows] for table, rows in self.results.items()},
        }


@dataclass(frozen=True)
class CommandRecord(_Record):
    meal_id: str | None
    command_id: int | str | None
    command: str | None
    source: str | None
    args: dict[str, Any]
    accepted: bool | None
    state_before: str | None
    state_after: str | None
    reason: str | None
    code: str | None
    stamp: float | None
    wall_time: float


@dataclass(frozen=True)
class FaultRecord(_Record):
    meal_id: str | None
    code: str
    message: str | None
    state: str | None
    stamp: float | None
    wall_time: float


@dataclass(frozen=True)
class EventRecord(_Record):
    """A stored event as it was published; ``error`` says why its typed row could not be written."""

    id: int
    kind: str
    seq: int | None
    stamp: float | None
    wall_time: float
    meal_id: str | None
    data: dict[str, Any]
    error: str | None


@dataclass(frozen=True)
class Profile(_Record):
    name: str
    settings: dict[str, Any]
    created_at: float
    updated_at: float
