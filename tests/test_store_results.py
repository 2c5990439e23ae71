"""The generic result path of the meal log: any FlowResult kind is stored with no ingest case of its own."""

from __future__ import annotations

import itertools
import sqlite3
from collections.abc import Iterator
from dataclasses import dataclass, field
from enum import StrEnum
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import pytest

from feedd.events import EventBus, EventKind
from feedd.runtime.context import FlowResult
from feedd.store import MealLog
from feedd.store import results as result_store
from feedd.store.schema import MIGRATIONS, SCHEMA_VERSION, connect


class MadeUp(StrEnum):
    STIR = "stir"  # a kind no part of feedd knows
    EVENT = "event"  # its table name ("events") is the log's own


@dataclass(frozen=True)
class Stirred(FlowResult):
    """A result of a flow that does not exist: stirring the bowl."""

    event_kind: ClassVar[EventKind] = MadeUp.STIR  # type: ignore[assignment]
    meal_id: str
    turns: int
    speed_rps: float
    direction: str
    scraped: bool
    bowl: dict[str, Any]
    path: list[float]
    source: str = "speech"
    command_id: int = 0
    truth: dict[str, Any] = field(default_factory=dict)


@pytest.fixture
def bus() -> EventBus:
    ticks = itertools.count()
    return EventBus(lambda: next(ticks) * 0.5)


@pytest.fixture
def meal_log(tmp_path: Path, bus: EventBus) -> Iterator[MealLog]:
    log = MealLog(tmp_path / "meals.sqlite3")
    log.attach(bus)
    yield log
    log.close()


def publish(bus: EventBus, result: FlowResult) -> None:
    bus.publish(result.event_kind, **result.as_event())


def start_meal(bus: EventBus, meal_id: str) -> None:
    bus.publish(EventKind.MEAL, action="started", meal_id=meal_id, food="rice", autonomy="bite", reason="")


def test_a_made_up_result_kind_gets_its_own_typed_table(bus: EventBus, meal_log: MealLog) -> None:
    start_meal(bus, "m")
    first = Stirred(
        meal_id="m",
        turns=3,
        speed_rps=0.5,
        direction="clockwise",
        scraped=True,
        bowl={"name": "rice", "centre": [0.45, -0.2]},
        path=[0.1, 0.2, 0.3],
        command_id=7,
        truth={"true_turns": np.int64(3)},
    )
    publish(bus, first)
    publish(bus, Stirred("m", 2, 1, "anticlockwise", False, {}, [], source="udp", command_id=8))
    meal_log.flush()

    rows = meal_log.list_results("stir", meal_id="m")
    assert [r.data["turns"] for r in rows] == [2, 3]  # newest first
    newest, oldest = rows
    assert oldest.data["bowl"] == {"name": "rice", "centre": [0.45, -0.2]}  # nested: JSON, decoded
    assert oldest.data["scraped"] is True and newest.data["scraped"] is False
    assert oldest.data["true_turns"] == 3  # the sim's truth merged into the fields
    assert isinstance(newest.data["speed_rps"], float)  # an int in a REAL column reads back a float
    assert (oldest.source, oldest.command_id, newest.source, newest.command_id) == ("speech", 7, "udp", 8)
    assert oldest.run_id == "m" and oldest.meal_id == "m"
    assert "stir" in meal_log.result_kinds()

    conn = sqlite3.connect(meal_log.path)
    try:
        declared = {r[1]: r[2] for r in conn.execute("PRAGMA table_info(stirs)")}
    finally:
        conn.close()
    assert declared["turns"] == "INTEGER" and declared["speed_rps"] == "REAL"
    assert declared["direction"] == "TEXT" and declared["scraped"] == "BOOLEAN" and declared["bowl"] == "JSON"

    meal = meal_log.get_meal("m").as_dict()
    assert [s["turns"] for s in meal["stirs"]] == [3, 2]  # in the meal, in the order they happened


def test_a_value_of_another_type_is_refused_and_kept_raw(bus: EventBus, meal_log: MealLog) -> None:
    bus.publish(
        EventKind.SIP, sip_index=0, ml=12.5, spilled_ml=0.0, tilt_deg=20.0, source="speech", command_id=3
    )
    bus.publish(EventKind.SIP, sip_index="second", ml=10.0)  # sip_index is an INTEGER column now
    bus.publish(EventKind.SIP, sip_index=1, ml=float("nan"), cup={"ml_left": float("nan")})  # NaN in JSON
    bus.publish(EventKind.SIP, sip_index=2, ml=9.0, source=5)  # source is a string
    bus.publish(EventKind.SIP, sip_index=3, ml=8.0, **{"Odd Key": 1, "x" * 80: 2, "stamp": "mine"})
    meal_log.flush()

    stored = meal_log.list_results(EventKind.SIP)
    assert [r.data["sip_index"] for r in stored] == [3, 0]
    assert stored[1].source == "speech" and stored[1].command_id == 3 and stored[1].meal_id is None
    assert set(stored[0].data) == {"sip_index", "ml"}  # odd names and the store's own stay raw only
    errors = [e.error for e in meal_log.list_events(kind="sip") if e.error]
    assert len(errors) == 3 and meal_log.stats["malformed"] == 3
    assert any("sip_index must be an integer" in e for e in errors)
    assert any("source must be a string" in e for e in errors)
    raw = {e.data.get("sip_index"): e.data for e in meal_log.list_events(kind="sip")}
    assert raw["second"]["ml"] == 10.0  # the refused event is there as published


def test_a_kind_cannot_take_over_a_table_of_the_log(bus: EventBus, meal_log: MealLog) -> None:
    bus.publish(MadeUp.EVENT, anything=1)  # type: ignore[arg-type]
    bus.publish(EventKind.HANDOVER, object="red jar", handed_over=True, source="speech", command_id=1)
    meal_log.flush()
    (refused,) = meal_log.list_events(kind="event")
    assert refused.error is not None and "events" in refused.error
    assert "anything" not in {c for c in _columns(meal_log.path, "events")}
    (handover,) = meal_log.list_results("handover")
    assert handover.data == {"object": "red jar", "handed_over": True}


def test_a_kind_with_ever_new_fields_stops_growing(bus: EventBus, meal_log: MealLog) -> None:
    for i in range(result_store.MAX_DATA_COLUMNS + 20):
        bus.publish(EventKind.TOOL, **{f"f{i}": i})
    meal_log.flush()
    data_columns = set(_columns(meal_log.path, "tools")) - result_store.OWN_COLUMNS
    assert len(data_columns) == result_store.MAX_DATA_COLUMNS
    assert len(meal_log.list_results("tool", limit=1000)) == result_store.MAX_DATA_COLUMNS + 20


def _columns(path: Path, table: str) -> list[str]:
    conn = sqlite3.connect(path)
    try:
        return [r[1] for r in conn.execute(f"PRAGMA table_info({table})")]
    finally:
        conn.close()


def test_a_version_2_log_keeps_its_bites_and_scoops(tmp_path: Path) -> None:
    path = tmp_path / "meals.sqlite3"
    conn = connect(path)
    conn.execute("CREATE TABLE schema_version (version INTEGER NOT NULL, applied_wall REAL NOT NULL)")
    for version, statements in enumerate(MIGRATIONS[:2], start=1):
        for statement in statements:
            conn.execute(statement)
        conn.execute("INSERT INTO schema_version VALUES (?, 0)", (version,))
    conn.execute(
        "INSERT INTO meals (id, status, started_wall, started_stamp, ended_stamp)"
        " VALUES ('old', 'ended', 1, 0, 9)"
    )
    conn.execute(
        "INSERT INTO bites (event_id, meal_id, bite_index, result, estimated_grams,"
        " mouth_x, mouth_y, mouth_z, wall_time) VALUES (1, 'old', 0, 'taken', 4.5, 0.7, 0.1, 0.4, 2)"
    )
    conn.execute(
        "INSERT INTO scoops (event_id, meal_id, bite_index, attempt, scoop_x, scoop_y, scoop_z, enough,"
        " wall_time) VALUES (2, 'old', 0, 1, 0.45, -0.2, 0.03, 1, 2)"
    )
    conn.close()

    with MealLog(path) as log:
        meal = log.get_meal("old")
        assert meal.summary.bites_taken == 1 and meal.summary.grams_estimated == pytest.approx(4.5)
        assert meal.bites[0].mouth_estimate == pytest.approx((0.7, 0.1, 0.4))
        assert meal.scoops[0].scoop_point == pytest.approx((0.45, -0.2, 0.03)) and meal.scoops[0].enough
    check = sqlite3.connect(path)
    try:
        assert check.execute("SELECT max(version) FROM schema_version").fetchone()[0] == SCHEMA_VERSION
    finally:
        check.close()
