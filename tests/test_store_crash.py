"""The meal log survives SIGKILL mid-meal: a real daemon-like process, killed while it writes."""

from __future__ import annotations

import os
import signal
import sqlite3
import subprocess
import sys
from pathlib import Path

from feedd.store import INTERRUPTED_CODE, MealLog

REPO = Path(__file__).resolve().parents[1]

# Publishes a meal through a real EventBus forever; after each flush it prints how many bites are
# known to be committed. The kill lands wherever the writer happens to be.
FEEDER = r"""
import itertools, sys
from pathlib import Path
from feedd.events import EventBus, EventKind
from feedd.store import MealLog

ticks = itertools.count()
bus = EventBus(lambda: next(ticks) * 0.1)
log = MealLog(Path(sys.argv[1]))
log.attach(bus)
bus.publish(EventKind.MEAL, action="started", meal_id="killed", food="rice", autonomy="auto", reason="")
for index in itertools.count():
    bus.publish(EventKind.SCOOP, meal_id="killed", bite_index=index, attempt=1,
                scoop_point=[0.45, -0.2, 0.03], correlation=0.3, estimated_grams=4.0, enough=True,
                true_grams=3.8, path_length_m=0.2)
    bus.publish(EventKind.COMMAND, id=index, command="go", source="switch", args={}, accepted=True,
                state_before="waiting", state_after="delivering", reason="", code="ok")
    bus.publish(EventKind.BITE, meal_id="killed", bite_index=index, result="taken", estimated_grams=4.0,
                true_grams=3.8, rescoops=0, mouth_error_m=0.01, mouth_estimate=[0.7, 0.0, 0.4],
                path_length_m=1.0, duration_s=8.0)
    if index % 7 == 6:
        log.flush()
        print(index + 1, flush=True)
"""

ENOUGH_FLUSHED = 60


def _integrity(path: Path) -> str:
    conn = sqlite3.connect(path)
    try:
        return str(conn.execute("PRAGMA integrity_check").fetchone()[0])
    finally:
        conn.close()


def test_sigkill_mid_meal_loses_nothing_flushed(tmp_path: Path) -> None:
    path = tmp_path / "meals.sqlite3"
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join(filter(None, [str(REPO), os.environ.get("PYTHONPATH")])),
    }
    feeder = subprocess.Popen(
        [sys.executable, "-c", FEEDER, str(path)], stdout=subprocess.PIPE, text=True, env=env, cwd=tmp_path
    )
    flushed = 0
    try:
        assert feeder.stdout is not None
        for line in feeder.stdout:
            flushed = int(line)
            if flushed >= ENOUGH_FLUSHED:
                break
        feeder.send_signal(signal.SIGKILL)
    finally:
        feeder.kill()
        feeder.wait(timeout=30)
    assert feeder.returncode == -signal.SIGKILL
    assert flushed >= ENOUGH_FLUSHED, "the feeder stopped before it had flushed enough bites"

    assert _integrity(path) == "ok"
    log = MealLog(path)
    try:
        assert log.recovered_meals == ("killed",)
        meal = log.get_meal("killed")
        indices = [b.bite_index for b in meal.bites]
        # Every flushed bite is there, and what made it past the last flush is a gap-free prefix.
        assert len(indices) >= flushed
        assert indices == list(range(len(indices)))
        assert meal.summary.status == "interrupted"
        assert [f.code for f in log.list_faults(meal_id="killed")] == [INTERRUPTED_CODE]
        assert len(log.list_commands(meal_id="killed", limit=1000)) >= flushed
    finally:
        log.close()
    assert _integrity(path) == "ok"
