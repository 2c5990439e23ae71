"""One process records in a meal log at a time (feedd/store/owner.py): a second feedd on the same data
directory is refused with the holder's pid and the way out, and cannot mark the live meal interrupted;
a killed holder's meals are still recovered by the next start."""

from __future__ import annotations

import os
import signal
import sqlite3
import subprocess
import sys
from pathlib import Path

import pytest

from feedd.events import EventBus, EventKind
from feedd.store import MealLog
from feedd.store.owner import MealLogInUse

REPO = Path(__file__).resolve().parents[1]

# Opens the log, starts a meal, says so, and records until killed.
HOLDER = r"""
import sys, time
from pathlib import Path
from feedd.events import EventBus, EventKind
from feedd.store import MealLog

bus = EventBus(time.monotonic)
log = MealLog(Path(sys.argv[1]))
log.attach(bus)
bus.publish(EventKind.MEAL, action="started", meal_id="live", food="rice", autonomy="bite", reason="")
log.flush()
print("ready", flush=True)
time.sleep(600)
"""


def _env() -> dict[str, str]:
    return {
        **os.environ,
        "PYTHONPATH": os.pathsep.join(filter(None, [str(REPO), os.environ.get("PYTHONPATH")])),
    }


def _status(path: Path, meal_id: str) -> str:
    with sqlite3.connect(path) as conn:
        return str(conn.execute("select status from meals where id = ?", (meal_id,)).fetchone()[0])


@pytest.fixture
def holder(tmp_path: Path) -> subprocess.Popen[str]:
    path = tmp_path / "meals.sqlite3"
    proc = subprocess.Popen(
        [sys.executable, "-c", HOLDER, str(path)], stdout=subprocess.PIPE, text=True, env=_env(), cwd=tmp_path
    )
    assert proc.stdout is not None and proc.stdout.readline().strip() == "ready"
    yield proc
    proc.kill()
    proc.wait(timeout=30)


def test_a_second_process_is_refused_and_the_live_meal_stays_open(
    tmp_path: Path, holder: subprocess.Popen[str]
) -> None:
    path = tmp_path / "meals.sqlite3"
    with pytest.raises(MealLogInUse) as refused:
        MealLog(path)
    assert f"pid {holder.pid}" in refused.value.message and "FEEDD_STORE__DATA_DIR" in refused.value.message
    assert refused.value.code == "store_in_use"
    assert _status(path, "live") == "open", "the refused open marked a live meal interrupted"
    # Killed, the holder's lock goes with it: the next open recovers its meal.
    holder.send_signal(signal.SIGKILL)
    holder.wait(timeout=30)
    with MealLog(path) as log:
        assert log.recovered_meals == ("live",)
    assert _status(path, "live") == "interrupted"


def test_logs_in_one_process_share_the_file_and_the_last_close_lets_it_go(tmp_path: Path) -> None:
    path = tmp_path / "meals.sqlite3"
    first, second = MealLog(path), MealLog(path)  # the daemon's and a reader's
    bus = EventBus(lambda: 0.0)
    first.attach(bus)
    bus.publish(EventKind.MEAL, action="started", meal_id="m", food="rice", autonomy="bite", reason="")
    first.flush()
    assert second.get_meal("m").summary.status == "open"

    def other_process_opens() -> str:
        code = "import sys; from pathlib import Path; from feedd.store import MealLog; "
        code += "MealLog(Path(sys.argv[1])).close(); print('opened')"
        done = subprocess.run(
            [sys.executable, "-c", code, str(path)], env=_env(), capture_output=True, text=True
        )
        return done.stdout.strip() or done.stderr.strip().splitlines()[-1]

    first.close()
    assert other_process_opens().startswith("feedd.store.owner.MealLogInUse: another feedd process")
    second.close()
    assert other_process_opens() == "opened"


def test_feedd_demo_on_a_log_in_use_says_so_in_one_line_and_exits_2(
    tmp_path: Path, holder: subprocess.Popen[str]
) -> None:
    env = {**_env(), "FEEDD_STORE__DATA_DIR": str(tmp_path)}
    done = subprocess.run(
        [sys.executable, "-m", "feedd.cli", "demo", "--bites", "1", "--food", "peanuts"],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 2, done.stderr[-2000:]
    last = done.stderr.strip().splitlines()[-1]
    assert last.startswith("another feedd process (pid ") and str(holder.pid) in last
    assert "Traceback" not in done.stderr
    assert _status(tmp_path / "meals.sqlite3", "live") == "open"
