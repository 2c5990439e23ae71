"""The meal log against a real EventBus and a real SQLite file."""

from __future__ import annotations

import asyncio
import itertools
import logging
import random
import sqlite3
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from feedd.errors import BadInput, FeeddError, NotFound
from feedd.events import EventBus, EventKind
from feedd.store import INTERRUPTED_CODE, SCHEMA_VERSION, MealLog


class StepClock:
    """A daemon clock that moves 0.25 s per reading, so durations are known from the events."""

    def __init__(self) -> None:
        self._ticks = itertools.count()

    def __call__(self) -> float:
        return next(self._ticks) * 0.25


@pytest.fixture
def bus() -> EventBus:
    return EventBus(StepClock())


@pytest.fixture
def meal_log(tmp_path: Path, bus: EventBus) -> Iterator[MealLog]:
    log = MealLog(tmp_path / "data" / "meals.sqlite3")
    log.attach(bus)
    yield log
    log.close()


def publish_meal(bus: EventBus, meal_id: str, bites: int, seed: int, *, end: bool = True) -> dict[str, Any]:
    """Publish a meal as the controller would; returns the published payloads to compare against."""
    rng = random.Random(seed)
    sent: dict[str, Any] = {"scoops": [], "bites": [], "commands": []}
    sent["start"] = bus.publish(
        EventKind.MEAL, action="started", meal_id=meal_id, food="rice", autonomy="bite", reason="caregiver"
    )
    for index in range(bites):
        rescoops = rng.randint(0, 2)
        for attempt in range(1, rescoops + 2):
            enough = attempt == rescoops + 1
            scoop = {
                "meal_id": meal_id,
                "bite_index": index,
                "attempt": attempt,
                "scoop_point": [rng.uniform(0.42, 0.48), rng.uniform(-0.215, -0.185), 0.03],
                "correlation": rng.uniform(0.1, 0.9),
                "estimated_grams": rng.uniform(1.0, 6.0),
                "enough": enough,
                "true_grams": rng.uniform(1.0, 6.0),
                "path_length_m": rng.uniform(0.1, 0.3),
            }
            bus.publish(EventKind.SCOOP, **scoop)
            sent["scoops"].append(scoop)
        command = {
            "id": 100 + index,
            "command": "go",
            "source": rng.choice(["http", "switch", "udp"]),
            "args": {"bite": index},
            "accepted": True,
            "state_before": "waiting_for_go",
            "state_after": "delivering",
            "reason": "",
            "code": "ok",
        }
        bus.publish(EventKind.COMMAND, **command)
        sent["commands"].append(command)
        bus.publish(
            EventKind.STATE,
            state="at_mouth",
            previous="delivering",
            moving=False,
            waiting_for="bite",
            trigger="arrived",
            meal_id=meal_id,
        )
        bite = {
            "meal_id": meal_id,
            "bite_index": index,
            "result": rng.choice(["taken", "taken", "timeout"]),
            "estimated_grams": rng.uniform(1.0, 6.0),
            "true_grams": rng.uniform(1.0, 6.0),
            "rescoops": rescoops,
            "mouth_error_m": rng.uniform(0.0, 0.03),
            "mouth_estimate": [rng.uniform(0.6, 0.8), rng.uniform(-0.1, 0.1), rng.uniform(0.3, 0.5)],
            "path_length_m": rng.uniform(0.8, 1.5),
            "duration_s": rng.uniform(5.0, 20.0),
        }
        bus.publish(EventKind.BITE, **bite)
        bus.publish(EventKind.MOTION, progress=0.5, phase="return")  # telemetry: not stored
        sent["bites"].append(bite)
    if end:
        sent["end"] = bus.publish(
            EventKind.MEAL, action="ended", meal_id=meal_id, food="rice", autonomy="bite", reason="finished"
        )
    return sent


async def test_whole_meal_round_trip(bus: EventBus, meal_log: MealLog) -> None:
    sent = publish_meal(bus, "meal-1", bites=6, seed=1)
    bus.publish(
        EventKind.FAULT, code="face_lost", message="no face for 5 s", state="delivering", meal_id=None
    )
    await asyncio.to_thread(meal_log.flush)

    meal = await asyncio.to_thread(meal_log.get_meal, "meal-1")
    taken = [b for b in sent["bites"] if b["result"] == "taken"]
    summary = meal.summary
    assert summary.status == "ended"
    assert summary.food == "rice" and summary.autonomy == "bite" and summary.end_reason == "finished"
    assert summary.bites_taken == len(taken)
    assert summary.bite_attempts == len(sent["bites"])
    assert summary.rescoops == sum(b["rescoops"] for b in sent["bites"])
    assert summary.grams_estimated == pytest.approx(sum(b["estimated_grams"] for b in taken))
    assert summary.grams_true == pytest.approx(sum(b["true_grams"] for b in taken))
    assert summary.path_length_m == pytest.approx(sum(b["path_length_m"] for b in sent["bites"]))
    assert summary.duration_s == pytest.approx(sent["end"].stamp - sent["start"].stamp)
    assert summary.ended_at is not None and summary.ended_at >= summary.started_at

    assert [b.bite_index for b in meal.bites] == list(range(6))
    for stored, published in zip(meal.bites, sent["bites"], strict=True):
        assert stored.result == published["result"]
        assert stored.estimated_grams == pytest.approx(published["estimated_grams"])
        assert stored.mouth_estimate == pytest.approx(tuple(published["mouth_estimate"]))
        assert stored.duration_s == pytest.approx(published["duration_s"])
    assert [(s.bite_index, s.attempt, s.enough) for s in meal.scoops] == [
        (s["bite_index"], s["attempt"], s["enough"]) for s in sent["scoops"]
    ]
    assert meal.scoops[0].scoop_point == pytest.approx(tuple(sent["scoops"][0]["scoop_point"]))

    commands = await asyncio.to_thread(meal_log.list_commands, "meal-1")
    assert [c.command_id for c in reversed(commands)] == [c["id"] for c in sent["commands"]]
    assert [c.source for c in reversed(commands)] == [c["source"] for c in sent["commands"]]
    assert commands[0].args == sent["commands"][-1]["args"] and commands[0].accepted is True

    # The fault came after the meal ended: it belongs to no meal.
    faults = meal_log.list_faults()
    assert [(f.code, f.meal_id, f.state) for f in faults] == [("face_lost", None, "delivering")]
    assert meal_log.list_faults(meal_id="meal-1") == []
    assert meal_log.list_events(kind=EventKind.MOTION) == []
    assert len(meal_log.list_events(meal_id="meal-1", kind="state", limit=1000)) == 6

    as_dict = meal.as_dict()
    assert as_dict["id"] == "meal-1" and len(as_dict["bites"]) == 6 and as_dict["bites_taken"] == len(taken)


def test_commands_and_faults_without_meal_id_belong_to_the_open_meal(
    bus: EventBus, meal_log: MealLog
) -> None:
    bus.publish(EventKind.COMMAND, id=1, command="start_meal", source="cli", accepted=True)
    bus.publish(EventKind.MEAL, action="started", meal_id="m", food="peanuts", autonomy="auto", reason="")
    bus.publish(EventKind.COMMAND, id=2, command="pause", source="speech", accepted=False, reason="moving")
    bus.publish(EventKind.FAULT, code="stall", message="no progress", state="scooping")
    meal_log.flush()
    assert [c.command_id for c in meal_log.list_commands(meal_id="m")] == [2]
    assert [c.command_id for c in meal_log.list_commands()] == [2, 1]
    assert meal_log.list_commands()[1].meal_id is None
    assert [f.code for f in meal_log.list_faults(meal_id="m")] == ["stall"]


def test_unknown_fields_kept_and_missing_optional_fields_tolerated(bus: EventBus, meal_log: MealLog) -> None:
    bus.publish(EventKind.MEAL, action="started", meal_id="m", food="rice", autonomy="auto", reason="")
    bus.publish(EventKind.BITE, meal_id="m", bite_index=0, result="skipped", spoon_temperature_c=31.5)
    bus.publish(
        EventKind.SCOOP, bite_index=1, attempt=1, estimated_grams=np.float32(2.5), enough=np.bool_(True)
    )
    meal_log.flush()

    meal = meal_log.get_meal("m")
    (bite,) = meal.bites
    assert bite.result == "skipped" and bite.true_grams is None and bite.mouth_estimate is None
    (scoop,) = meal.scoops
    assert scoop.meal_id == "m" and scoop.estimated_grams == pytest.approx(2.5) and scoop.enough is True
    assert meal.summary.bites_taken == 0 and meal.summary.grams_true is None
    raw = meal_log.list_events(meal_id="m", kind="bite")
    assert raw[0].data["spoon_temperature_c"] == 31.5 and raw[0].error is None


def test_malformed_event_is_logged_and_kept_raw(
    bus: EventBus, meal_log: MealLog, caplog: pytest.LogCaptureFixture
) -> None:
    bus.publish(EventKind.MEAL, action="started", meal_id="m", food="rice", autonomy="auto", reason="")
    with caplog.at_level(logging.WARNING, logger="feedd.store"):
        bus.publish(EventKind.BITE, meal_id="m", bite_index="three", result="taken", estimated_grams=3.0)
        bus.publish(EventKind.SCOOP, meal_id="m", bite_index=0, scoop_point="left of the bowl")
        bus.publish(EventKind.MEAL, action="paused", meal_id="m")
        bus.publish(EventKind.COMMAND, id=object(), command="go", source="http")
        bus.publish(EventKind.BITE, meal_id="m", bite_index=1, result="taken", estimated_grams=2.0)
        meal_log.flush()

    rejected = [r.getMessage() for r in caplog.records if "raw JSON only" in r.getMessage()]
    assert len(rejected) == 4
    assert any("bite_index must be an integer" in m for m in rejected)
    meal = meal_log.get_meal("m")
    assert [b.bite_index for b in meal.bites] == [1]  # the writer went on after the bad ones
    assert meal.scoops == () and meal.summary.status == "open"
    assert meal.summary.grams_estimated == pytest.approx(2.0)
    assert meal_log.list_commands() == []
    errors = {(e.kind, e.data.get("bite_index")): e.error for e in meal_log.list_events(meal_id="m")}
    assert "bite_index" in (errors[("bite", "three")] or "")
    assert errors[("bite", 1)] is None
    command_event = meal_log.list_events(kind="command")[0]
    assert command_event.data["id"].startswith("<object") and command_event.error is not None
    assert meal_log.stats["malformed"] == 4 and meal_log.stats["dropped"] == 0


def test_paging(bus: EventBus, meal_log: MealLog) -> None:
    ids = [f"meal-{i}" for i in range(7)]
    for seed, meal_id in enumerate(ids):
        publish_meal(bus, meal_id, bites=1, seed=seed)
    meal_log.flush()

    pages = [meal_log.list_meals(limit=3, offset=offset) for offset in (0, 3, 6, 9)]
    assert [len(p) for p in pages] == [3, 3, 1, 0]
    assert [m.id for page in pages for m in page] == list(reversed(ids))  # newest first, no overlap
    commands = [c.command_id for off in range(0, 7, 2) for c in meal_log.list_commands(limit=2, offset=off)]
    assert commands == [c.command_id for c in meal_log.list_commands(limit=100)]
    with pytest.raises(BadInput):
        meal_log.list_meals(limit=0)
    with pytest.raises(BadInput):
        meal_log.list_faults(offset=-1)


def test_unknown_meal_is_not_found(meal_log: MealLog) -> None:
    with pytest.raises(NotFound) as caught:
        meal_log.get_meal("no-such-meal")
    assert caught.value.code == "not_found" and caught.value.http_status == 404


def test_meal_left_open_reads_back_interrupted(tmp_path: Path) -> None:
    path = tmp_path / "meals.sqlite3"
    bus = EventBus(StepClock())
    with MealLog(path) as first:
        first.attach(bus)
        publish_meal(bus, "cut-short", bites=2, seed=3, end=False)
        first.flush()
        assert first.get_meal("cut-short").summary.status == "open"
        # A scoop of a bite that never finished still counts toward the path travelled.
        bus.publish(EventKind.SCOOP, meal_id="cut-short", bite_index=2, attempt=2, path_length_m=0.25)
    reopened = MealLog(path)
    try:
        assert reopened.recovered_meals == ("cut-short",)
        summary = reopened.get_meal("cut-short").summary
        assert summary.status == "interrupted" and summary.ended_at is None
        bites_path = sum(b.path_length_m or 0.0 for b in reopened.get_meal("cut-short").bites)
        assert summary.path_length_m == pytest.approx(bites_path + 0.25)
        (fault,) = reopened.list_faults(meal_id="cut-short")
        assert fault.code == INTERRUPTED_CODE
    finally:
        reopened.close()
    assert MealLog(path).recovered_meals == ()  # recovery happens once


def test_new_meal_while_one_is_open_interrupts_it(bus: EventBus, meal_log: MealLog) -> None:
    publish_meal(bus, "first", bites=1, seed=1, end=False)
    publish_meal(bus, "second", bites=1, seed=2)
    meal_log.flush()
    assert {m.id: m.status for m in meal_log.list_meals()} == {"first": "interrupted", "second": "ended"}
    assert [f.code for f in meal_log.list_faults(meal_id="first")] == [INTERRUPTED_CODE]


def test_close_commits_what_is_queued(tmp_path: Path) -> None:
    path = tmp_path / "meals.sqlite3"
    bus = EventBus(StepClock())
    log = MealLog(path)
    log.attach(bus)
    sent = publish_meal(bus, "m", bites=20, seed=5)
    log.close()
    bus.publish(
        EventKind.MEAL, action="started", meal_id="after-close", food="rice", autonomy="auto", reason=""
    )
    log.flush()  # a no-op once closed
    conn = sqlite3.connect(path)
    assert conn.execute("SELECT count(*) FROM bites").fetchone()[0] == len(sent["bites"])
    assert conn.execute("SELECT count(*) FROM meals").fetchone()[0] == 1
    conn.close()


def test_commits_without_flush(bus: EventBus, meal_log: MealLog) -> None:
    bus.publish(EventKind.MEAL, action="started", meal_id="m", food="rice", autonomy="auto", reason="")
    deadline = time.monotonic() + 10.0  # generous: this checks that it happens, not how fast
    while not meal_log.list_meals() and time.monotonic() < deadline:
        time.sleep(0.01)
    assert [m.id for m in meal_log.list_meals()] == ["m"]


def test_reads_from_other_threads_while_writing(bus: EventBus, meal_log: MealLog) -> None:
    failures: list[BaseException] = []
    stop = threading.Event()

    def read_loop() -> None:
        while not stop.is_set():
            try:
                for summary in meal_log.list_meals(limit=5):
                    meal_log.get_meal(summary.id)
                meal_log.list_commands(limit=5)
            except BaseException as err:
                failures.append(err)
                return

    readers = [threading.Thread(target=read_loop) for _ in range(2)]
    for reader in readers:
        reader.start()
    for seed in range(10):
        publish_meal(bus, f"m{seed}", bites=5, seed=seed)
    meal_log.flush()
    stop.set()
    for reader in readers:
        reader.join()
    assert failures == []
    assert sum(m.bite_attempts for m in meal_log.list_meals()) == 50


def test_schema_is_versioned_and_in_wal_mode(tmp_path: Path) -> None:
    path = tmp_path / "meals.sqlite3"
    MealLog(path).close()
    conn = sqlite3.connect(path)
    assert conn.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    assert conn.execute("SELECT max(version) FROM schema_version").fetchone()[0] == SCHEMA_VERSION
    conn.execute("INSERT INTO schema_version VALUES (?, 0)", (SCHEMA_VERSION + 1,))
    conn.commit()
    conn.close()
    with pytest.raises(FeeddError) as caught:
        MealLog(path)
    assert caught.value.code == "store_too_new"


def test_profiles(meal_log: MealLog) -> None:
    seated = {"autonomy": "bite", "speed_near_mps": 0.05, "max_rescoops": 2}
    assert meal_log.list_profiles() == [] and meal_log.active_profile() is None
    saved = meal_log.save_profile("seated", seated)
    assert saved.settings == seated and saved.name == "seated"
    meal_log.save_profile("bed", {"autonomy": "step"})
    assert [p.name for p in meal_log.list_profiles()] == ["bed", "seated"]

    updated = meal_log.save_profile("seated", {**seated, "max_rescoops": 3})
    assert meal_log.load_profile("seated").settings["max_rescoops"] == 3
    assert updated.created_at == saved.created_at and updated.updated_at >= saved.updated_at

    assert meal_log.set_active_profile("bed") is not None
    active = meal_log.active_profile()
    assert active is not None and active.settings == {"autonomy": "step"}
    meal_log.delete_profile("bed")
    assert meal_log.active_profile() is None  # deleting the active profile clears it
    meal_log.set_active_profile("seated")
    assert meal_log.set_active_profile(None) is None and meal_log.active_profile() is None

    with pytest.raises(NotFound):
        meal_log.load_profile("bed")
    with pytest.raises(NotFound):
        meal_log.delete_profile("bed")
    with pytest.raises(NotFound):
        meal_log.set_active_profile("bed")
    with pytest.raises(BadInput):
        meal_log.save_profile("", {})
    with pytest.raises(BadInput):
        meal_log.save_profile("odd", {"speed": float("nan")})
    with pytest.raises(BadInput):
        meal_log.save_profile("odd", {"when": object()})
    assert [p.name for p in meal_log.list_profiles()] == ["seated"]
