"""The mouth held open as a go at the mouth (feedd/inputs/mouth_open.py): the adapter's rules on a real
event bus, and the whole path in the sim: a rendered open mouth, dlib's lips in perception, a go
taken only while the spoon waits at the mouth."""

from __future__ import annotations

import asyncio
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import pytest

from feedd.commands import Command, CommandKind, CommandResult, CommandSource
from feedd.config import load_config, parse_config
from feedd.errors import ConfigError
from feedd.events import EventBus, EventKind
from feedd.inputs import mouth_open as mouth_open_module
from feedd.inputs.mouth_open import MouthOpenInput
from feedd.inputs.settings import MouthOpenConfig


class Router:
    def __init__(self) -> None:
        self.commands: list[Command] = []

    async def submit(self, command: Command) -> CommandResult:
        self.commands.append(command)
        return CommandResult(command, True, "waiting_bite", "tilting_spoon")


class Rig:
    def __init__(self, monkeypatch: pytest.MonkeyPatch, **config: Any) -> None:
        monkeypatch.setattr(mouth_open_module, "load_lips", lambda: None)  # the rules need no dlib
        self.t = 0.0
        self.bus = EventBus(lambda: self.t)
        self.router = Router()
        self.at_mouth = True
        self.input = MouthOpenInput(
            MouthOpenConfig(enabled=True, **config),
            self.router,
            self.bus,
            lambda: self.t,
            lambda: self.at_mouth,
        )

    async def frames(self, openings: Sequence[float | None], period: float = 0.2) -> None:
        for opening in openings:
            self.t += period
            self.bus.publish(
                EventKind.PERCEPTION,
                sensor="scene",
                found=opening is not None,
                mouth_opening=opening,
                frame_stamp=self.t,
            )
            await asyncio.sleep(0)
        await asyncio.sleep(0)

    @property
    def gos(self) -> list[Command]:
        return [c for c in self.router.commands if c.kind is CommandKind.GO]


async def test_a_mouth_held_open_at_the_spoon_is_one_go_from_the_mouth(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    rig = Rig(monkeypatch, hold_s=1.0)
    await rig.input.start()
    await rig.frames([0.40] * 5)  # 0.8 s open: not yet
    assert rig.gos == []
    await rig.frames([0.40] * 10)  # held past 1 s, and kept open: one go, not one a second
    assert len(rig.gos) == 1
    assert rig.gos[0].source is CommandSource.MOUTH
    assert rig.input.health()["opening"] == 0.40
    await rig.input.stop()


async def test_only_the_hold_at_the_mouth_counts_and_a_lost_face_starts_it_over(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    rig = Rig(monkeypatch, hold_s=1.0)
    await rig.input.start()
    rig.at_mouth = False  # open while the spoon comes in (or goes away): never counted
    await rig.frames([0.40] * 10)
    rig.at_mouth = True
    await rig.frames([0.40] * 4 + [None] + [0.40] * 4)  # a lost face at 0.8 s: the hold starts over
    assert rig.gos == []
    await rig.frames([0.40] * 2)
    assert len(rig.gos) == 1
    # Speech-like flutter around the thresholds never holds long enough: closed frames reset it.
    await rig.frames([0.10] + [0.40, 0.40, 0.10] * 8)
    assert len(rig.gos) == 1
    await rig.input.stop()
    await rig.frames([0.40] * 10)  # stopped: it no longer listens
    assert len(rig.gos) == 1


async def test_off_it_does_not_listen_and_without_dlib_it_refuses_to_start(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    off = MouthOpenInput(MouthOpenConfig(), Router(), EventBus(lambda: 0.0), lambda: 0.0, lambda: True)
    await off.start()
    assert off.health()["listening"] is False

    def missing() -> None:
        raise ConfigError(
            "lip landmarks need dlib: install the optional extra with `pip install 'feedd[lips]'`"
        )

    monkeypatch.setattr(mouth_open_module, "load_lips", missing)
    on = MouthOpenInput(
        MouthOpenConfig(enabled=True), Router(), EventBus(lambda: 0.0), lambda: 0.0, lambda: True
    )
    with pytest.raises(ConfigError, match=r"feedd\[lips\]"):
        await on.start()


def test_the_config_refuses_a_close_ratio_at_or_above_the_open_ratio() -> None:
    data = load_config(environ={}).model_dump(mode="json")
    data["inputs"]["mouth_open"].update(open_ratio=0.25, close_ratio=0.25)
    with pytest.raises(ConfigError, match="close_ratio must be below open_ratio"):
        parse_config(data)


@pytest.mark.sim
@pytest.mark.slow
async def test_in_the_sim_an_open_mouth_at_the_waiting_spoon_tilts_it_in(tmp_path: Path) -> None:
    pytest.importorskip("dlib")
    from feedd.daemon import Daemon
    from feedd.flows import State

    data = load_config(environ={}).model_dump(mode="json")
    data["driver"].update(realtime=False, seed=4)
    # The person opens the mouth once the spoon has waited near it for 0.3 s and keeps it open while the
    # spoon stays; she does not take the bite by herself (a long dwell), so only the mouth can say go.
    data["driver"]["settings"].update(
        head_motion="still",
        bite_dwell=30.0,
        mouth={"pattern": "at_spoon", "open_after_s": 0.3, "close_within_m": 0.0},
    )
    data["meal"].update(scoop_speed_factor=1.0, spoon_threshold=0.99, spoon_tilt="on_go", bite_timeout_s=20.0)
    data["store"]["data_dir"] = str(tmp_path)
    data["inputs"]["udp"]["enabled"] = False
    data["inputs"]["mouth_open"]["enabled"] = True
    data["control"]["watchdog_s"] = 0.5
    daemon = Daemon(parse_config(data))
    await daemon.start()
    sub = daemon.bus.subscribe(maxsize=100_000)
    c = daemon.controller
    try:
        assert "mouth_open" in daemon.inputs, daemon.input_errors
        assert (await daemon.submit(Command(CommandKind.START_MEAL, CommandSource.HTTP))).accepted
        mouth_commands: list[dict[str, Any]] = []
        openings_at_mouth: list[float] = []
        openings_coming: list[float] = []  # while the spoon comes in: open, and never a go
        clock = daemon.driver.clock
        while clock.now() < 400.0:  # s of sim time: a safety net, not a timing assertion
            event = await asyncio.wait_for(sub.get(), timeout=600)
            assert event is not None
            if event.kind is EventKind.STATE and event.data["state"] == State.FAULT.value:
                raise AssertionError(f"fault: {c.fault_message}")
            opening = event.data.get("mouth_opening") if event.kind is EventKind.PERCEPTION else None
            if opening is not None and c.state is State.WAITING_BITE:
                openings_at_mouth.append(opening)
            elif opening is not None and c.state in (State.TO_STANDOFF, State.APPROACHING):
                openings_coming.append(opening)
            if event.kind is EventKind.BITE:
                break  # the bite ended without the mouth's go: the assertions below say so
            if event.kind is EventKind.COMMAND and event.data["source"] == "mouth":
                mouth_commands.append(event.data)
                break
            if (
                event.kind is EventKind.STATE
                and c.state in (State.IDLE, State.AWAITING_GO)
                and c.meal is not None
            ):
                await daemon.submit(
                    Command(CommandKind.GO, CommandSource.HTTP)
                )  # the caregiver's go to serve
        assert len(mouth_commands) == 1
        go = mouth_commands[0]
        assert go["command"] == "go" and go["accepted"], go
        assert go["state_before"] == "waiting_bite" and go["state_after"] == "tilting_spoon"
        assert max(openings_at_mouth) >= 0.27  # dlib read the rendered open mouth as open
        assert max(openings_coming) >= 0.27  # open while the spoon came in, and no go came then
    finally:
        sub.close()
        await daemon.stop()


async def test_a_mouth_kept_open_through_the_tilt_is_one_go_not_two(monkeypatch: pytest.MonkeyPatch) -> None:
    rig = Rig(monkeypatch, hold_s=1.0, refractory_s=2.0)
    await rig.input.start()
    await rig.frames([0.40] * 6)  # held 1 s at the mouth: the go (the spoon tilts in)
    assert len(rig.gos) == 1
    rig.at_mouth = False  # tilting for about 3 s, the mouth still open
    await rig.frames([0.40] * 16)
    rig.at_mouth = True  # back in waiting_bite, the mouth never closed: that go was given already
    await rig.frames([0.40] * 10)
    assert len(rig.gos) == 1
    await rig.frames([0.10] + [0.40] * 6)  # closed, then open again for 1 s: a second go (done)
    assert len(rig.gos) == 2
    await rig.input.stop()
