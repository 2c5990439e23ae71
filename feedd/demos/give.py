"""``feedd demo --flow give --say "give me the red jar on the left" --seed S --json``: one hand-over.

The words go through the speech side's text parser (feedd.inputs.intents, as a spoken transcript
does) and the command to the daemon; the give flow resolves them against the object table when it
takes the command. The demo is the person: it says go whenever the robot waits for one (step
autonomy) and "open" when the object is held out to it. The JSON keys ``object`` (what was handed over)
and ``handed_over`` are a contract; the rest (the refusal's reason, timings, the sim's truth) is for
people.
"""

from __future__ import annotations

import argparse
import asyncio
import dataclasses
import sys
import time
from typing import Any

from feedd.commands import Command, CommandKind, CommandSource
from feedd.config import Config
from feedd.events import EventKind
from feedd.flows.give import GiveState
from feedd.inputs.intents import NotUnderstood, interpret
from feedd.runtime.machine import Core

DEFAULT_SAY = "give me the red jar on the left"
SIM_BUDGET_S = 240.0  # of sim time: a hand-over takes well under a minute


async def run(config: Config, args: argparse.Namespace) -> dict[str, Any]:
    from feedd.daemon import Daemon

    said = args.say or DEFAULT_SAY
    speech = config.inputs.speech
    parsed = interpret(
        said, [], person_facing=speech.person_facing, min_lateral_separation_m=speech.min_lateral_separation_m
    )
    if isinstance(parsed, NotUnderstood):
        return _summary(
            said, None, {"result": "not_understood", "reason": parsed.reason, "code": parsed.code}
        )
    if parsed.kind is not CommandKind.GIVE:
        reason = f"'{said}' is a {parsed.kind.value} command, not a give"
        return _summary(said, None, {"result": "not_a_give", "reason": reason, "code": "not_a_give"})
    command = dataclasses.replace(parsed, source=CommandSource.CLI)
    daemon = Daemon(config)
    wall0 = time.perf_counter()
    await daemon.start()
    controller = daemon.controller
    clock = daemon.driver.clock
    sub = daemon.bus.subscribe(maxsize=100_000)
    handover: dict[str, Any] | None = None
    faults: list[dict[str, Any]] = []
    sim0 = clock.now()
    try:
        result = await daemon.submit(command)
        if not result.accepted:
            handover = {"result": "refused", "reason": result.reason, "code": result.code}
        while handover is None or controller.state is not Core.IDLE:
            if controller.state is Core.FAULT:
                handover = {**(handover or {}), "result": "fault", "reason": controller.fault_message}
                break
            if clock.now() - sim0 > SIM_BUDGET_S:
                handover = {**(handover or {}), "result": "timeout", "reason": "the hand-over did not finish"}
                break
            try:
                event = await asyncio.wait_for(sub.get(), timeout=60)
            except TimeoutError:
                continue
            if event is None:
                break
            if event.kind is EventKind.HANDOVER and event.data.get("command_id") == command.id:
                handover = dict(event.data)
                _progress(handover)
            elif event.kind is EventKind.FAULT:
                faults.append(event.data)
            elif event.kind is EventKind.STATE:
                state = event.data["state"]
                if state == Core.AWAITING_GO.value:
                    await daemon.submit(Command(CommandKind.GO, CommandSource.CLI))
                elif state == GiveState.WAITING_OPEN.value:
                    # The person takes it: "open".
                    await daemon.submit(Command(CommandKind.OPEN, CommandSource.CLI, {"transcript": "open"}))
        sim_s = clock.now() - sim0
    finally:
        sub.close()
        await daemon.stop()
    summary = _summary(said, command, handover or {})
    summary["sim_s"] = round(sim_s, 2)
    summary["wall_s"] = round(time.perf_counter() - wall0, 2)
    summary["faults"] = [f"{f.get('code')}: {f.get('message')}" for f in faults]
    return summary


def _summary(said: str, command: Command | None, handover: dict[str, Any]) -> dict[str, Any]:
    handed = bool(handover.get("success")) and handover.get("result") == "handed_over"
    return {
        "say": said,
        "description": command.args.get("description") if command else None,
        "object": handover.get("object") if handed else None,
        "handed_over": handed,
        "asked_for": handover.get("object"),
        "result": handover.get("result"),
        "code": handover.get("code") or None,
        "reason": handover.get("reason") or None,
        "seen": handover.get("seen"),  # what the table held (a refusal says what is there)
        "duration_s": handover.get("duration_s"),
        "to_person_s": handover.get("to_person_s"),
        "true_object": handover.get("true_object"),
        "position_error_m": handover.get("position_error_m"),
    }


def _progress(handover: dict[str, Any]) -> None:
    print(f"hand-over: {handover.get('result')} {handover.get('object') or ''}".rstrip(), file=sys.stderr)


def print_summary(summary: dict[str, Any]) -> None:
    print(f'said: "{summary["say"]}"')
    if summary["handed_over"]:
        print(f"handed over: the {summary['object']} (the sim's {summary['true_object']})")
        print(f"  {summary['duration_s']} s in all, at the person after {summary['to_person_s']} s")
        if summary["position_error_m"] is not None:
            print(f"  the table placed it {100 * summary['position_error_m']:.1f} cm from where it was")
    else:
        print(f"not handed over ({summary['result']}): {summary['reason']}")
        if summary.get("seen"):
            print(f"  on the table: {', '.join(summary['seen'])}")


def succeeded(summary: dict[str, Any]) -> bool:
    return bool(summary["handed_over"])
