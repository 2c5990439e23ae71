"""Assistive switch semantics, driven by timed press/release sequences."""

from __future__ import annotations

import asyncio
from collections.abc import Sequence

import pytest

from feedd.commands import Command, CommandKind, CommandResult, CommandSource
from feedd.events import Event, EventBus, EventKind
from feedd.inputs.settings import SwitchConfig
from feedd.inputs.switch import SwitchInput
from feedd.inputs.switch_modes import SwitchAction, SwitchEvent, SwitchIgnored, SwitchInterpreter

T0 = 500.0


def run(
    config: SwitchConfig,
    presses: Sequence[tuple[str, float, float]],
    *,
    moving_at: Sequence[float] = (),
    choices: Sequence[str] = (),
) -> list[SwitchAction | SwitchIgnored | None]:
    """Each press is (switch, down at, up at); the robot is moving at the instants in moving_at."""
    interpreter = SwitchInterpreter(config, scan_started=T0)
    events = sorted(
        [SwitchEvent(s, True, down) for s, down, _ in presses]
        + [SwitchEvent(s, False, up) for s, _, up in presses],
        key=lambda e: e.stamp,
    )
    return [interpreter.handle(e, moving=e.stamp in moving_at, choices=choices) for e in events]


def actions(results: Sequence[SwitchAction | SwitchIgnored | None]) -> list[CommandKind]:
    return [r.kind for r in results if isinstance(r, SwitchAction)]


def ignored(results: Sequence[SwitchAction | SwitchIgnored | None]) -> list[str]:
    return [r.reason for r in results if isinstance(r, SwitchIgnored)]


SINGLE = SwitchConfig(mode="single", debounce_s=0.05, short_press_max_s=1.0, long_press_s=2.0)


def test_single_switch_short_press_is_go_and_long_press_is_cancel() -> None:
    results = run(SINGLE, [("main", T0, T0 + 0.3), ("main", T0 + 5, T0 + 7.5)])
    assert actions(results) == [CommandKind.GO, CommandKind.CANCEL]
    go = next(r for r in results if isinstance(r, SwitchAction))
    assert go.args["held_s"] == pytest.approx(0.3)


def test_the_durations_are_configurable() -> None:
    slow = SwitchConfig(mode="single", debounce_s=0.2, short_press_max_s=2.5, long_press_s=4.0)
    presses = [("main", T0, T0 + 2.2), ("main", T0 + 10, T0 + 10.1), ("main", T0 + 20, T0 + 23)]
    assert actions(run(slow, presses)) == [CommandKind.GO]
    assert ignored(run(slow, presses)) == ["bounce", "ambiguous"]
    # The same presses with the defaults mean something else.
    assert actions(run(SINGLE, presses)) == [CommandKind.CANCEL, CommandKind.GO, CommandKind.CANCEL]
    assert ignored(run(SINGLE, presses)) == []


def test_bounce_and_ambiguous_presses_are_ignored_not_guessed() -> None:
    results = run(SINGLE, [("main", T0, T0 + 0.02), ("main", T0 + 3, T0 + 4.5)])
    assert actions(results) == []
    assert ignored(results) == ["bounce", "ambiguous"]


def test_a_press_while_moving_pauses_at_once_and_its_release_does_nothing_more() -> None:
    interpreter = SwitchInterpreter(SINGLE, scan_started=T0)
    down = interpreter.handle(SwitchEvent("main", True, T0), moving=True, choices=[])
    assert isinstance(down, SwitchAction) and down.kind is CommandKind.PAUSE
    # Even a long hold after a pause is not a cancel.
    up = interpreter.handle(SwitchEvent("main", False, T0 + 3.0), moving=False, choices=[])
    assert isinstance(up, SwitchIgnored) and up.reason == "after_pause"
    # The next press, robot still, is a go again.
    assert interpreter.handle(SwitchEvent("main", True, T0 + 4), moving=False, choices=[]) is None
    again = interpreter.handle(SwitchEvent("main", False, T0 + 4.2), moving=False, choices=[])
    assert isinstance(again, SwitchAction) and again.kind is CommandKind.GO


def test_stray_events_are_ignored() -> None:
    interpreter = SwitchInterpreter(SINGLE, scan_started=T0)
    stray = interpreter.handle(SwitchEvent("main", False, T0), moving=False, choices=[])
    assert isinstance(stray, SwitchIgnored) and stray.reason == "release_without_press"
    interpreter.handle(SwitchEvent("main", True, T0 + 1), moving=False, choices=[])
    double = interpreter.handle(SwitchEvent("main", True, T0 + 1.1), moving=False, choices=[])
    assert isinstance(double, SwitchIgnored) and double.reason == "already_pressed"
    unknown = interpreter.handle(SwitchEvent("deliver", True, T0 + 2), moving=False, choices=[])
    assert isinstance(unknown, SwitchIgnored) and unknown.reason == "unknown_switch"


TWO = SwitchConfig(mode="two")


def test_two_switches_choose_cycles_the_choices_and_deliver_is_go() -> None:
    presses = [
        ("choose", T0, T0 + 0.2),
        ("choose", T0 + 1, T0 + 1.2),
        ("choose", T0 + 2, T0 + 2.2),
        ("choose", T0 + 3, T0 + 3.2),
        ("deliver", T0 + 4, T0 + 4.3),
    ]
    results = run(TWO, presses, choices=["rice", "beans", "soup"])
    chosen = [
        r.args["choice"] for r in results if isinstance(r, SwitchAction) and r.kind is CommandKind.SELECT
    ]
    assert chosen == ["rice", "beans", "soup", "rice"]
    assert actions(results)[-1] is CommandKind.GO
    # Long press on either switch cancels.
    assert actions(run(TWO, [("deliver", T0, T0 + 2.5)], choices=["rice"])) == [CommandKind.CANCEL]
    assert ignored(run(TWO, [("choose", T0, T0 + 0.2)], choices=[])) == ["no_choices"]
    assert ignored(run(TWO, [("main", T0, T0 + 0.2)], choices=["rice"])) == ["unknown_switch"] * 2


SCAN = SwitchConfig(mode="scan", scan_interval_s=1.5)


def test_scan_picks_the_choice_highlighted_when_the_press_went_down() -> None:
    choices = ["rice", "drink", "pause"]
    interpreter = SwitchInterpreter(SCAN, scan_started=T0)
    assert [interpreter.highlighted(T0 + t, choices) for t in (0.0, 1.4, 1.6, 3.1, 4.6)] == [0, 0, 1, 2, 0]
    # Down at 1.6 s (drink highlighted), released at 2.3 s when pause is already highlighted: drink.
    results = run(SCAN, [("main", T0 + 1.6, T0 + 2.3)], choices=choices)
    assert actions(results) == [CommandKind.DRINK]
    # A choice that is not a command is a select.
    results = run(SCAN, [("main", T0 + 0.5, T0 + 0.8)], choices=choices)
    picked = next(r for r in results if isinstance(r, SwitchAction))
    assert picked.kind is CommandKind.SELECT and picked.args == picked.args | {"choice": "rice", "index": 0}


def test_scan_starts_again_from_the_first_choice_after_a_pick() -> None:
    choices = ["rice", "beans", "soup"]
    presses = [("main", T0 + 3.2, T0 + 3.4), ("main", T0 + 3.2 + 1.6, T0 + 3.2 + 1.8)]
    results = run(SCAN, presses, choices=choices)
    assert [r.args["choice"] for r in results if isinstance(r, SwitchAction)] == ["soup", "beans"]


# -- the adapter, with a recording router and the daemon's clock --------------------------------------


class Clock:
    def __init__(self) -> None:
        self.t = T0

    def __call__(self) -> float:
        return self.t


class RecordingRouter:
    def __init__(self) -> None:
        self.commands: list[Command] = []

    async def submit(self, command: Command) -> CommandResult:
        self.commands.append(command)
        accepted = command.kind is not CommandKind.CANCEL  # so that a refusal is audited too
        return CommandResult(command, accepted, "waiting", "moving" if accepted else "waiting", "not now")


async def test_switch_input_submits_commands_with_their_source_and_counts_what_it_ignores() -> None:
    clock, router = Clock(), RecordingRouter()
    moving = False
    switch = SwitchInput(SINGLE, router, EventBus(clock), clock, is_moving=lambda: moving)
    await switch.start()
    await switch.press()
    clock.t += 0.4
    outcome = await switch.release()  # stamped by the daemon clock
    assert outcome.command is not None and outcome.command.kind is CommandKind.GO
    assert outcome.command.source is CommandSource.SWITCH
    assert outcome.as_dict()["command"]["accepted"] is True
    # Stamps from the dashboard are used as given, however late the events arrive.
    await switch.press("main", stamp=T0 + 10)
    await switch.release("main", stamp=T0 + 12.5)
    moving = True
    paused = await switch.press("main", stamp=T0 + 20)
    await switch.release("main", stamp=T0 + 20.1)
    moving = False
    await switch.press("main", stamp=T0 + 30)
    await switch.release("main", stamp=T0 + 30.01)
    await switch.stop()
    assert paused.command is not None and paused.command.kind is CommandKind.PAUSE
    assert [c.kind for c in router.commands] == [CommandKind.GO, CommandKind.CANCEL, CommandKind.PAUSE]
    health = switch.health()
    assert health["accepted"] == 3
    assert health["commands_taken"] == 2 and health["commands_refused"] == 1
    assert health["refused_by_reason"] == {"after_pause": 1, "bounce": 1}
    assert health["listening"] is False


async def test_scan_mode_publishes_the_highlight_for_the_dashboard() -> None:
    clock, router = Clock(), RecordingRouter()
    bus = EventBus(clock)
    highlights: list[Event] = []
    changed = asyncio.Event()

    def on_event(event: Event) -> None:
        if event.kind is EventKind.INPUT and event.data.get("event") == "scan":
            highlights.append(event)
            changed.set()

    bus.listen(on_event)
    config = SwitchConfig(mode="scan", scan_interval_s=0.2)
    switch = SwitchInput(
        config, router, bus, clock, is_moving=lambda: False, choices=lambda: ["rice", "drink"]
    )
    await switch.start()
    try:
        async with asyncio.timeout(5):
            await changed.wait()
            assert highlights[-1].data["highlight"] == {"index": 0, "choice": "rice"}
            changed.clear()
            clock.t += 0.25
            await changed.wait()
            assert highlights[-1].data["highlight"] == {"index": 1, "choice": "drink"}
        assert switch.health()["highlight"] == {"index": 1, "choice": "drink"}
        await switch.press()
        clock.t += 0.1
        await switch.release()
        assert [c.kind for c in router.commands] == [CommandKind.DRINK]
    finally:
        await switch.stop()


async def test_evdev_keys_become_switch_events() -> None:
    evdev = pytest.importorskip("evdev", reason="evdev (optional) is not installed")
    try:
        keyboard = evdev.UInput({evdev.ecodes.EV_KEY: [evdev.ecodes.KEY_SPACE]}, name="feedd-test-switch")
    except (OSError, evdev.UInputError) as exc:
        pytest.skip(f"cannot create a virtual input device here: {exc}")
    clock, router = Clock(), RecordingRouter()
    config = SwitchConfig(evdev_device=keyboard.device.path)
    switch = SwitchInput(config, router, EventBus(clock), clock, is_moving=lambda: False)
    await switch.start()
    try:
        await asyncio.sleep(0.2)
        keyboard.write(evdev.ecodes.EV_KEY, evdev.ecodes.KEY_SPACE, 1)
        keyboard.syn()
        await asyncio.sleep(0.3)
        keyboard.write(evdev.ecodes.EV_KEY, evdev.ecodes.KEY_SPACE, 0)
        keyboard.syn()
        async with asyncio.timeout(5):
            while not router.commands:  # noqa: ASYNC110 - nothing else to await
                await asyncio.sleep(0.02)
        assert [c.kind for c in router.commands] == [CommandKind.GO]
    finally:
        await switch.stop()
        keyboard.close()
