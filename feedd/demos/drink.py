"""``feedd demo --flow drink --runs N --seed S [--autonomy step|bite|auto] --json``: drinks in the sim.

The demo is the person: it says drink, then go whenever the robot waits for one; at the lips it says go
(one tilt step each) until it feels the drink come (the sim's millilitres at the lips grow: the
person's own sensation, not the robot's), holds a moment, and says less to tilt the cup back; at the
maximum tilt with nothing coming it says less too.

Each run starts from a reset: a fresh sim world (the cup full on its stand, the arm at home) seeded
S + i for run i, so ``--runs 13 --seed 20`` is the drinks of seeds 20..32, and any one of them is
reproduced alone by ``--runs 1 --seed 20+i``. A run that faults or gets stuck does not stop the others.
Each run's ``duration_s`` is sim time, from the drink command to the arm back home.

Summary (the JSON keys are a contract): ``runs``, ``succeeded``, ``per_run`` (each ``sips``, ``ml``,
``spilled_ml``, ``duration_s``), and more. A run is ``ok`` when some ml reached the mouth, at most
MAX_SPILL_ML were spilled, nothing on the table moved more than KNOCKED_MM, and the cup stands back
on its stand.
"""

from __future__ import annotations

import argparse
import asyncio
import statistics
import time
from typing import Any

import numpy as np

from feedd.commands import Command, CommandKind, CommandSource
from feedd.config import Config
from feedd.events import EventKind

SIM_TIMEOUT_PER_RUN_S = 400.0
HOLD_AT_LIPS_S = 2.5  # the person drinks this long once the drink comes, then says less
WALL_TIMEOUT_S = 1800.0
MAX_SPILL_ML = 5.0  # a drink that spills more than a teaspoon did not succeed
KNOCKED_MM = 10.0  # an object that moved more than this during a drink was hit by the arm or the cup
FEEL_S = 1.5  # s after a tilt step before the person decides on the next


def config_tilt_speed(daemon: Any) -> float:
    return float(daemon.config.drink.tilt_speed_dps)


def _cup_truth(daemon: Any) -> Any | None:
    truth = daemon.driver.truth
    snapshot = getattr(truth, "snapshot", None)
    return getattr(snapshot(), "cup", None) if callable(snapshot) else None


def _object_centres(daemon: Any) -> dict[str, Any]:
    """The table's objects where they really are (sim truth; none on a robot without it)."""
    snapshot = getattr(daemon.driver.truth, "snapshot", None)
    objects = getattr(snapshot(), "objects", ()) if callable(snapshot) else ()
    return {f"{o.name}#{i}": o.centre.copy() for i, o in enumerate(objects)}


def _knocked(before: dict[str, Any], after: dict[str, Any]) -> dict[str, float]:
    """mm each object moved that moved more than KNOCKED_MM (the hand hit it)."""
    moved = {
        k.split("#")[0]: 1000.0 * float(np.linalg.norm(after[k] - v)) for k, v in before.items() if k in after
    }
    return {k: round(mm, 1) for k, mm in moved.items() if mm > KNOCKED_MM}


async def _one_drink(daemon: Any, sub: Any, run_index: int) -> dict[str, Any]:
    from feedd.flows import State

    controller = daemon.controller
    clock = daemon.driver.clock
    start = clock.now()
    objects_before = _object_centres(daemon)
    deadline = start + SIM_TIMEOUT_PER_RUN_S
    sips: list[dict[str, Any]] = []
    faults: list[dict[str, Any]] = []
    refusals: list[dict[str, Any]] = []
    drunk_at_tilt: float | None = None
    felt_since: float | None = None
    wait_until = 0.0  # after a tilt, the person waits to feel whether the drink comes
    result = await daemon.submit(Command(CommandKind.DRINK, CommandSource.CLI))
    if not result.accepted:
        return {
            "sips": 0,
            "ml": 0.0,
            "spilled_ml": 0.0,
            "duration_s": 0.0,
            "ok": False,
            "refused": result.reason,
        }
    started_drink = False
    stopped: str | None = None  # why the run ended without coming back to rest
    while True:
        if clock.now() > deadline:
            stopped = f"the drink did not finish in {SIM_TIMEOUT_PER_RUN_S:.0f} s of sim time"
            break
        try:
            event = await asyncio.wait_for(sub.get(), timeout=0.05)
        except TimeoutError:
            event = None
        if event is not None:
            if event.kind is EventKind.SIP:
                sips.append(event.data)
            elif event.kind is EventKind.FAULT:
                faults.append(event.data)
            elif event.kind is EventKind.COMMAND and not event.data.get("accepted"):
                refusals.append(event.data)
        state = controller.state
        if state is State.FAULT:  # the robot holds; a person would look, then reset
            stopped = f"fault: {controller.fault_message}"
            break
        if state is not State.IDLE:
            started_drink = True
        if state is State.IDLE and started_drink:
            break
        if state is State.IDLE and refusals:
            break  # refused after looking (no cup)
        if state is State.AWAITING_GO:
            await daemon.submit(Command(CommandKind.GO, CommandSource.CLI))
        elif state is State("cup_at_lips") and clock.now() >= wait_until:
            truth = _cup_truth(daemon)
            drunk = truth.ml_drunk if truth is not None else 0.0
            flow = next(f for f in controller.flows if f.name == "drink")
            settings = controller.settings
            at_max = flow.tilt_deg >= settings.drink_tilt_max_deg - 0.5
            if drunk_at_tilt is not None and drunk > drunk_at_tilt and felt_since is None:
                felt_since = clock.now()
            if felt_since is not None and clock.now() - felt_since >= HOLD_AT_LIPS_S:
                await daemon.submit(Command(CommandKind.LESS, CommandSource.CLI))
                drunk_at_tilt, felt_since = None, None
            elif felt_since is None:
                if at_max:
                    await daemon.submit(Command(CommandKind.LESS, CommandSource.CLI))
                    drunk_at_tilt = None
                else:
                    await daemon.submit(Command(CommandKind.GO, CommandSource.CLI))
                    drunk_at_tilt = drunk
                    wait_until = (
                        clock.now() + FEEL_S + settings.drink_tilt_step_deg / config_tilt_speed(daemon)
                    )
    truth = _cup_truth(daemon)
    drunk_ml = round(sum(float(s.get("ml", 0.0)) for s in sips), 1)
    # Spilled: everything out of the cup and not drunk in this run's world (a fresh one each run), so a
    # cup let go askew or shaken on the way counts too, not only what ran over the rim in a sip.
    in_sips = sum(float(s.get("spilled_ml", 0.0)) for s in sips)
    spilled_ml = round(max(in_sips, truth.ml_spilled) if truth is not None else in_sips, 1)
    knocked = _knocked(objects_before, _object_centres(daemon))
    return {
        "sips": len(sips),
        "ml": drunk_ml,
        "spilled_ml": spilled_ml,
        "duration_s": round(clock.now() - start, 1),
        # a drink succeeded when the person drank (some ml reached the mouth), no more than a teaspoon
        # went down the chin or on the table, the cup is back, and nothing else on the table was hit
        "ok": stopped is None
        and drunk_ml > 0.0
        and spilled_ml <= MAX_SPILL_ML
        and truth is not None
        and truth.on_table
        and not knocked,
        "knocked_mm": knocked,
        "cup_on_table": None if truth is None else bool(truth.on_table),
        "tilt_deg": [s.get("tilt_deg") for s in sips],
        "max_contact_n": max(
            (s["max_contact_n"] for s in sips if s.get("max_contact_n") is not None), default=None
        ),
        "faults": [f.get("code") for f in faults],
        "refused": refusals[0].get("reason") if refusals else None,
        "stopped": stopped,
    }


def seeded(config: Config, seed: int) -> Config:
    """``config`` with the sim world seeded ``seed``."""
    return config.model_copy(update={"driver": config.driver.model_copy(update={"seed": seed})})


async def _one_run(config: Config, run_index: int) -> dict[str, Any]:
    """One drink in a fresh daemon and sim world (the reset between runs)."""
    from feedd.daemon import Daemon

    daemon = Daemon(config)
    wall0 = time.perf_counter()
    await daemon.start()
    sub = daemon.bus.subscribe(maxsize=100_000)
    try:
        try:
            result = await asyncio.wait_for(_one_drink(daemon, sub, run_index), WALL_TIMEOUT_S)
        except TimeoutError:
            result = {
                "sips": 0,
                "ml": 0.0,
                "spilled_ml": 0.0,
                "duration_s": 0.0,
                "ok": False,
                "stopped": f"no end in {WALL_TIMEOUT_S:.0f} s of wall time",
            }
    finally:
        sub.close()
        await daemon.stop()
    result["seed"] = config.driver.seed
    result["wall_s"] = round(time.perf_counter() - wall0, 1)
    return result


async def run(config: Config, args: argparse.Namespace) -> dict[str, Any]:
    runs = max(1, int(getattr(args, "runs", 1) or 1))
    wall0 = time.perf_counter()
    per_run = [await _one_run(seeded(config, config.driver.seed + i), i + 1) for i in range(runs)]
    durations = [r["duration_s"] for r in per_run if r["ok"]]
    return {
        "flow": "drink",
        "runs": runs,
        "succeeded": sum(1 for r in per_run if r["ok"]),
        "per_run": per_run,
        "median_duration_s": round(statistics.median(durations), 1) if durations else None,
        "autonomy": config.meal.autonomy.value,
        "tilt_step_deg": config.meal.drink_tilt_step_deg,
        "tilt_max_deg": config.meal.drink_tilt_max_deg,
        "seed": config.driver.seed,
        "seeds": [r["seed"] for r in per_run],
        "wall_s": round(time.perf_counter() - wall0, 1),
    }


def print_summary(summary: dict[str, Any]) -> None:
    print(f"drinks: {summary['succeeded']} of {summary['runs']} succeeded ({summary['autonomy']} autonomy)")
    for i, r in enumerate(summary["per_run"], 1):
        print(
            f"  run {i} (seed {r['seed']}): {r['sips']} sip(s), {r['ml']} ml drunk, "
            f"{r['spilled_ml']} ml spilled, "
            f"{r['duration_s']} s of sim time, tilts {r.get('tilt_deg')}"
            + (f", refused: {r['refused']}" if r.get("refused") else "")
            + (f", stopped: {r['stopped']}" if r.get("stopped") else "")
        )
    print(f"median time per drink: {summary['median_duration_s']} s (wall {summary['wall_s']} s)")


def succeeded(summary: dict[str, Any]) -> bool:
    return bool(summary["succeeded"] == summary["runs"])
