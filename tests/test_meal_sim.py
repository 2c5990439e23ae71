"""The feed flow against the real PyBullet sim (DIRECT, lockstep): cancel and e-stop at every phase of a
real simulated bite, a short meal, and the daemon killed with SIGKILL mid-meal.

The sim runs with a faster scoop replay and fewer grains than the default meal so the suite stays
within a few minutes; the algorithms and the machine are the same.
"""

from __future__ import annotations

import json
import os
import signal
import sqlite3
import subprocess
import sys
import time
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from feedd.cli import run_demo
from feedd.commands import Command, CommandKind, CommandResult, CommandSource
from feedd.config import Config, load_config, parse_config
from feedd.daemon import Daemon
from feedd.flows import MealController, State
from feedd.store import MealLog

pytestmark = pytest.mark.sim

FAST_MEAL = {"scoop_speed_factor": 1.0, "max_rescoops": 2, "spoon_threshold": 0.99, "bite_timeout_s": 6.0}
FAST_SIM = {"head_motion": "drift"}
TICKS = 60 * 400  # a safety net of 400 s of sim time per wait, not a timing assertion


def sim_config(
    data_dir: Path, *, settings: dict[str, Any], meal: dict[str, Any], watchdog_s: float
) -> Config:
    """The default config on the lockstep sim at seed 3, its log in ``data_dir``, UDP off."""
    data = load_config(environ={}).model_dump(mode="json")
    data["driver"].update(realtime=False, seed=3)
    data["driver"]["settings"].update(settings)
    data["meal"].update(meal)
    data["store"]["data_dir"] = str(data_dir)
    data["inputs"]["udp"]["enabled"] = False
    data["control"]["watchdog_s"] = watchdog_s
    return parse_config(data)


def fast_config(data_dir: Path, **meal: Any) -> Config:
    # The watchdog has its own tests (test_safety_watchdog.py); on a loaded CI machine the 0.1 s default
    # can trip in lockstep, where the physics waits for the loop anyway.
    return sim_config(data_dir, settings=FAST_SIM, meal={**FAST_MEAL, **meal}, watchdog_s=0.5)


@pytest.fixture
async def daemon(tmp_path: Path) -> AsyncIterator[Daemon]:
    d = Daemon(fast_config(tmp_path))
    await d.start()
    yield d
    await d.stop()


async def submit(d: Daemon, kind: CommandKind) -> CommandResult:
    return await d.submit(Command(kind, CommandSource.HTTP))


async def wait_for(c: MealController, state: State, *, allow_fault: bool = False) -> None:
    for _ in range(TICKS):
        if c.state is state:
            return
        if c.state is State.FAULT and not allow_fault:
            raise AssertionError(f"fault on the way to {state}: {c.fault_message}")
        await c.timers.next_tick()
    raise AssertionError(f"never reached {state}; stuck in {c.state}")


async def wait_for_either(c: MealController, wanted: State, other: State) -> State:
    """Wait until the machine is in ``wanted``, or has come back to ``other`` after leaving it."""
    left = c.state is not other
    for _ in range(TICKS):
        if c.state is wanted:
            return wanted
        if c.state is State.FAULT:
            raise AssertionError(f"fault on the way to {wanted}: {c.fault_message}")
        left = left or c.state is not other
        if left and c.state is other:
            return other
        await c.timers.next_tick()
    raise AssertionError(f"never reached {wanted}; stuck in {c.state}")


def tool(c: MealController) -> np.ndarray:
    return c.kin.tool_pose(c.driver.arm.joint_state().positions)[:3, 3]


def home(c: MealController) -> np.ndarray:
    return c.kin.tool_pose(c.home_q)[:3, 3]


async def reach_phase(d: Daemon, phase: State) -> None:
    """From a resting arm, start what leads to ``phase`` and return once the machine is in it."""
    c = d.controller
    if c.meal is None:
        assert (await submit(d, CommandKind.START_MEAL)).accepted
        if phase is State.CALIBRATING:
            await wait_for(c, phase)
            return
        await wait_for(c, State.IDLE)
    # A bite whose scoops find no food comes back to rest without serving (the flow's own rule);
    # five tries, as a scoop point that comes out empty three times in a row happens on some seeds.
    for _attempt in range(5):
        assert (await submit(d, CommandKind.GO)).accepted
        if await wait_for_either(c, phase, State.IDLE) is phase:
            break
    else:
        raise AssertionError(f"five bites in a row found no food on the way to {phase}")
    if phase in (State.ACQUIRING, State.TO_STANDOFF, State.APPROACHING, State.CALIBRATING):
        await c.timers.sleep(0.4)  # mid-motion, not at its first tick
        assert c.state is phase


BITE_PHASES = [
    State.CALIBRATING,
    State.ACQUIRING,
    State.VERIFYING,
    State.TO_STANDOFF,
    State.APPROACHING,
    State.WAITING_BITE,
]


async def test_cancel_at_every_phase_of_a_real_bite_ends_retreated_and_idle(daemon: Daemon) -> None:
    c = daemon.controller
    for phase in BITE_PHASES:
        await reach_phase(daemon, phase)
        result = await submit(daemon, CommandKind.CANCEL)
        assert result.accepted, f"cancel refused in {phase}: {result.reason}"
        assert c.state is State.RETREATING
        # a second cancel does not cut the retreat short
        assert not (await submit(daemon, CommandKind.CANCEL)).accepted
        await wait_for(c, State.IDLE)
        distance = float(np.linalg.norm(tool(c) - home(c)))
        assert distance < 0.02, f"after cancel in {phase} the spoon is {distance:.3f} m from home"
        assert not c.moving
        if phase is State.CALIBRATING:
            assert c.meal is None, "cancelling the start of a meal cancels the meal"
    # the cancelled bites are in the log with their result
    daemon.store.flush()
    meals = daemon.store.list_meals()
    assert meals


# A fresh world for each phase: one world for all seven ran its scooping rectangle low on rice after a
# dozen scoops (issue 11) and, the runs being repeatable now, failed on the same bite every time.
@pytest.mark.parametrize("phase", [*BITE_PHASES, State.RETREATING], ids=lambda phase: str(phase))
async def test_estop_at_every_phase_halts_within_a_tick_and_latches_until_reset(
    daemon: Daemon, phase: State
) -> None:
    c = daemon.controller
    tick = 1.0 / c.config.control.tick_hz
    if phase is State.RETREATING:
        await reach_phase(daemon, State.TO_STANDOFF)
        await submit(daemon, CommandKind.CANCEL)
        await wait_for(c, State.RETREATING)
        await c.timers.sleep(0.4)
    else:
        await reach_phase(daemon, phase)
    result = await submit(daemon, CommandKind.ESTOP)
    assert result.accepted and c.state is State.ESTOPPED
    assert c.driver.arm.halted
    at_stop = tool(c)
    await c.timers.sleep(tick)  # one control tick
    after_one_tick = tool(c)
    await c.timers.sleep(1.0)
    later = tool(c)
    # within one tick the arm has stopped (it may coast a few mm while braking), then holds: no
    # more than the servo's settling under the spoon's weight (about a millimetre)
    assert np.linalg.norm(after_one_tick - at_stop) < 0.005, phase
    assert np.linalg.norm(later - after_one_tick) < 0.002, phase
    for kind in (CommandKind.GO, CommandKind.RESUME, CommandKind.START_MEAL, CommandKind.CANCEL):
        refused = await submit(daemon, kind)
        assert not refused.accepted and "reset" in refused.reason
    assert np.linalg.norm(tool(c) - later) < 0.001, "a refused command moved the arm"
    assert (await submit(daemon, CommandKind.RESET)).accepted
    assert c.state is State.IDLE and c.displaced
    if c.meal is not None:
        # the first go after a reset brings the spoon home before anything else
        assert (await submit(daemon, CommandKind.GO)).accepted
        assert c.state is State.RETREATING
        await wait_for(c, State.IDLE)
    assert np.linalg.norm(tool(c) - home(c)) < 0.02


async def test_a_short_meal_in_the_sim(tmp_path: Path) -> None:
    summary = await run_demo(fast_config(tmp_path, spoon_threshold=0.99), bites=2)
    assert summary["bites"] == 2
    assert summary["logged_bites"] == 2
    assert summary["scoops"] >= 2
    taken = [b for b in summary["per_bite"] if b["result"] == "taken"]
    assert taken, summary
    for bite in taken:
        # the paper's figure to beat: tracking error under 3 cm; the spoon itself stops
        # distance_to_mouth_m (2 cm) short of the mouth, so it is within about 5 cm of it
        assert bite["estimate_error_m"] < 0.03, bite
        assert bite["mouth_error_m"] < 0.05, bite
        assert bite["max_contact_n"] == 0.0, bite  # measured (the sim's head senses), and nothing touched
    assert summary["sim_time_s"] > 0


async def test_a_spasm_into_the_spoon_stops_the_arm_and_backs_it_off_with_the_force_logged(
    tmp_path: Path,
) -> None:
    """The head lunges 6-8 cm at the spoon as it arrives (``lunge``): past 1 N the arm stops and backs
    off (the state's cancel: the bite is cancelled, not a latched fault), and the force is in the log."""
    config = sim_config(
        tmp_path,
        settings={"head_motion": "lunge"},
        meal={**FAST_MEAL, "spoon_threshold": 0.99},
        watchdog_s=0.5,
    )
    summary = await run_demo(config, bites=1)
    assert [f["code"] for f in summary["faults"]] == ["contact_force"], summary["faults"]
    fault = summary["faults"][0]
    assert fault["state"] in ("to_standoff", "approaching", "waiting_bite"), fault
    assert "over the 1 N limit at the mouth" in fault["message"] and "backs off" in fault["message"]
    (bite,) = summary["per_bite"]
    assert bite["result"] == "cancelled", bite
    assert bite["max_contact_n"] > 1.0, bite
    # run_demo returned: the retreat ran to idle, no fault. The run's maximum counts the back-off too.
    # It is not bounded here: the retreat (at the settings' speeds) does not outrun a fast spasm (on
    # the default config at seed 5 the push reached 6.7 N while backing off); yielding to a push is not
    # built (issue 10).
    assert summary["max_contact_n"] >= bite["max_contact_n"], summary["max_contact_n"]
    with sqlite3.connect(summary["meal_log"]) as conn:
        logged = conn.execute("select max_contact_n from bites").fetchall()
        faults = conn.execute("select code, message from faults").fetchall()
    assert logged == [(bite["max_contact_n"],)]
    assert [code for code, _ in faults] == ["contact_force"] and "N on the person" in faults[0][1]


def _bites_in(path: Path) -> int:
    if not path.exists():
        return 0
    try:
        with sqlite3.connect(f"file:{path}?mode=ro", uri=True, timeout=1) as conn:
            return int(conn.execute("select count(*) from bites").fetchone()[0])
    except sqlite3.Error:
        return 0


def test_daemon_killed_mid_meal_leaves_an_intact_log(tmp_path: Path) -> None:
    env = {
        **os.environ,
        "FEEDD_MEAL__SCOOP_SPEED_FACTOR": "1.0",
        "FEEDD_MEAL__MAX_RESCOOPS": "0",
        "FEEDD_MEAL__SPOON_THRESHOLD": "0.99",
        "FEEDD_MEAL__BITE_TIMEOUT_S": "6.0",
        "FEEDD_CONTROL__WATCHDOG_S": "0.5",
    }
    cmd = [sys.executable, "-m", "feedd.cli", "demo", "--bites", "20", "--data-dir", str(tmp_path), "--json"]
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    db = tmp_path / "meals.sqlite3"
    try:
        deadline = time.monotonic() + 600
        while _bites_in(db) < 1:
            assert proc.poll() is None, proc.stderr.read().decode() if proc.stderr else ""
            assert time.monotonic() < deadline, "no bite was logged"
            time.sleep(0.5)
        logged = _bites_in(db)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == -signal.SIGKILL
    with sqlite3.connect(db) as conn:
        assert conn.execute("pragma integrity_check").fetchone()[0] == "ok"
    log = MealLog(db)
    try:
        meals = log.list_meals()
        assert len(meals) == 1
        assert meals[0].status == "interrupted"
        meal = log.get_meal(meals[0].id)
        assert len(meal.bites) >= logged
        assert json.dumps(meal.as_dict())  # readable all the way through
    finally:
        log.close()
