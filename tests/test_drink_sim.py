"""The drink end to end in the PyBullet sim, in step autonomy: the person says drink and a go for each
sub-task, three tilts at the lips (30, 60, 70 degrees: the maximum), less; the sim counts the
millilitres that reached the mouth.
Then, on the way back, an e-stop: the cup stays held and the arm still; after the reset, cancel puts
the cup back on its stand, upright, and lets go. (Cancel and e-stop in every sub-task: the fake-driven
tests/test_drink_flow.py, on the same flow.)"""

from __future__ import annotations

import asyncio
from typing import Any

import numpy as np
import pytest

from feedd.commands import Command, CommandKind, CommandResult, CommandSource
from feedd.config import load_config
from feedd.daemon import Daemon
from feedd.events import EventKind
from feedd.flows import State
from feedd.runtime.machine import Core

pytestmark = [pytest.mark.sim, pytest.mark.timeout(600)]

SIM_LIMIT_S = 400.0


def _cup(daemon: Daemon) -> Any:
    return daemon.driver.truth.snapshot().cup  # type: ignore[union-attr]


FAULTS: list[dict[str, Any]] = []


async def _until(daemon: Daemon, *states: Any) -> None:
    clock = daemon.driver.clock
    deadline = clock.now() + SIM_LIMIT_S
    while daemon.controller.state not in states:
        assert daemon.controller.state is not Core.FAULT, daemon.controller.fault_message
        assert daemon.controller.state is not Core.IDLE or Core.IDLE in states, f"back to idle: {FAULTS}"
        assert clock.now() < deadline, f"never reached {states}; in {daemon.controller.state}"
        await asyncio.sleep(0.02)


async def _say(daemon: Daemon, kind: CommandKind) -> CommandResult:
    return await daemon.submit(Command(kind, CommandSource.HTTP))


async def test_a_drink_in_step_autonomy_then_an_estop_and_a_cancel_end_safe(tmp_path: Any) -> None:
    config = load_config(
        overrides={
            "driver": {"realtime": False, "seed": 1, "settings": {}},
            "inputs": {"udp": {"enabled": False}, "lsl": {"enabled": False}},
            "meal": {"autonomy": "step", "drink_tilt_step_deg": 30.0, "drink_tilt_max_deg": 70.0},
            # a shared 2-core CI machine: the watchdog at its longest (1 s of wall time without a tick)
            "control": {"watchdog_s": 1.0},
            "store": {"data_dir": str(tmp_path)},
        }
    )
    daemon = Daemon(config)
    await daemon.start()
    sips: list[dict[str, Any]] = []
    daemon.bus.listen(lambda e: sips.append(e.data) if e.kind is EventKind.SIP else None)
    daemon.bus.listen(lambda e: FAULTS.append(e.data) if e.kind is EventKind.FAULT else None)
    try:
        assert _cup(daemon).on_table and _cup(daemon).ml_in_cup > 100
        assert (await _say(daemon, CommandKind.DRINK)).accepted
        gates = []
        while daemon.controller.state is not State("cup_at_lips"):
            await _until(daemon, Core.AWAITING_GO, State("cup_at_lips"))
            if daemon.controller.state is Core.AWAITING_GO:
                gates.append(daemon.controller.pending)
                assert (await _say(daemon, CommandKind.GO)).accepted
        assert [g.value for g in gates if g is not None] == [
            "putting_spoon_away",
            "grasping_cup",
            "carrying_cup",
            "cup_to_lips",
        ]
        for _ in range(3):  # 30, 60, then 70: the last step is cut at the maximum
            assert (await _say(daemon, CommandKind.GO)).accepted
            await _until(daemon, State("cup_at_lips"))
        refused = await _say(daemon, CommandKind.GO)
        assert not refused.accepted and refused.code == "tilt_max"
        await daemon.controller.timers.sleep(3.0)  # the person drinks (sim time)
        assert (await _say(daemon, CommandKind.LESS)).accepted
        await _until(daemon, Core.AWAITING_GO)  # upright; moving away waits for go
        assert len(sips) == 1 and sips[0]["tilt_deg"] == pytest.approx(70.0, abs=3.0)
        assert sips[0]["ml"] > 0, sips[0]
        assert "spilled_ml" in sips[0]
        assert daemon.controller.status()["drink"]["sips"][0]["sip_index"] == 1
        # the way back, interrupted by an e-stop: the cup stays held, upright, the arm still
        assert (await _say(daemon, CommandKind.GO)).accepted
        await _until(daemon, State("cup_away_from_face"))
        await asyncio.sleep(0.5)
        assert (await _say(daemon, CommandKind.ESTOP)).accepted
        q = daemon.driver.arm.joint_state().positions.copy()
        cup = _cup(daemon)
        await asyncio.sleep(1.0)
        later = _cup(daemon)
        assert np.max(np.abs(daemon.driver.arm.joint_state().positions - q)) < 0.01, "the arm still"
        assert later.position[2] > 0.2 and later.tilt_deg < 10.0, "held in the hand, upright, not dropped"
        assert np.linalg.norm(later.position - cup.position) < 0.01
        assert (await _say(daemon, CommandKind.RESET)).accepted
        assert (await _say(daemon, CommandKind.CANCEL)).state_after == "returning_cup"
        await _until(daemon, Core.IDLE)
        await asyncio.sleep(0.5)
        final = _cup(daemon)
        assert final.on_table and final.tilt_deg < 5.0, "back on its stand, upright, let go"
    finally:
        await daemon.stop()
