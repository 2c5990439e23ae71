"""What assistive switch presses mean, independent of where they come from.

Press and release events carry their own timestamps (daemon clock, s), so a press is classified by
its duration however late the events are delivered:

- a press while the robot moves is a pause, at once on press (a Pause that stops now); its release
  does nothing more;
- otherwise a press shorter than debounce_s is ignored (contact bounce), one released within
  short_press_max_s is short, one held at least long_press_s is long (cancel, in every mode), and
  one in between is ignored as ambiguous rather than guessed;
- single mode: short = go. two mode (Obi): short on 'choose' selects the next choice, short on
  'deliver' = go. scan mode: the choices are highlighted in turn, scan_interval_s each, from the time
  scanning (re)started; a short press picks the choice that was highlighted when it went down.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from feedd.commands import CommandKind
from feedd.inputs.settings import SwitchConfig

ROLES = ("main", "choose", "deliver")


@dataclass(frozen=True)
class SwitchEvent:
    switch: str  # role: main, choose, deliver
    pressed: bool  # True on press, False on release
    stamp: float  # s, daemon clock


@dataclass(frozen=True)
class SwitchAction:
    kind: CommandKind
    args: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class SwitchIgnored:
    reason: str  # stable code: bounce, ambiguous, already_pressed, release_without_press, ...
    detail: str = ""


class SwitchInterpreter:
    def __init__(self, config: SwitchConfig, *, scan_started: float = 0.0) -> None:
        self._config = config
        self._down: dict[str, float] = {}  # switch → press time, for presses still to classify
        self._consumed: set[str] = set()  # switches whose current press already acted (pause)
        self._choice_index = -1  # two mode: the choice last selected
        self.scan_started = scan_started

    def handle(
        self, event: SwitchEvent, *, moving: bool, choices: Sequence[str]
    ) -> SwitchAction | SwitchIgnored | None:
        """The action an event triggers, why it is ignored, or None (a press still being held)."""
        role = self._role(event.switch)
        if role is None:
            return SwitchIgnored(
                "unknown_switch", f"{event.switch!r} is not a {self._config.mode} mode switch"
            )
        if event.pressed:
            if role in self._down or role in self._consumed:
                return SwitchIgnored("already_pressed", role)
            if moving:
                self._consumed.add(role)
                return SwitchAction(CommandKind.PAUSE, {"switch": role})
            self._down[role] = event.stamp
            return None
        if role in self._consumed:
            self._consumed.discard(role)
            return SwitchIgnored("after_pause", "the press already paused the robot")
        pressed_at = self._down.pop(role, None)
        if pressed_at is None:
            return SwitchIgnored("release_without_press", role)
        held = event.stamp - pressed_at
        args: dict[str, Any] = {"switch": role, "held_s": round(held, 3)}
        if held < self._config.debounce_s:
            return SwitchIgnored("bounce", f"{held * 1000:.0f} ms")
        if held >= self._config.long_press_s:
            return SwitchAction(CommandKind.CANCEL, args)
        if held > self._config.short_press_max_s:
            return SwitchIgnored(
                "ambiguous",
                f"held {held:.2f} s: short is up to {self._config.short_press_max_s} s, "
                f"long from {self._config.long_press_s} s",
            )
        return self._short_press(role, pressed_at, args, choices)

    def highlighted(self, now: float, choices: Sequence[str]) -> int | None:
        """Scan mode: the index of the choice highlighted at ``now``."""
        if not choices:
            return None
        step = int(max(0.0, now - self.scan_started) // self._config.scan_interval_s)
        return step % len(choices)

    def _short_press(
        self, role: str, pressed_at: float, args: dict[str, Any], choices: Sequence[str]
    ) -> SwitchAction | SwitchIgnored:
        mode = self._config.mode
        if mode == "single" or (mode == "two" and role == "deliver"):
            return SwitchAction(CommandKind.GO, args)
        if mode == "two":
            if not choices:
                return SwitchIgnored("no_choices", "nothing to choose from")
            self._choice_index = (self._choice_index + 1) % len(choices)
            return _choice_action(choices, self._choice_index, args)
        index = self.highlighted(pressed_at, choices)
        if index is None:
            return SwitchIgnored("no_choices", "nothing to scan")
        self.scan_started = pressed_at  # the scan starts again from the first choice
        return _choice_action(choices, index, args)

    def _role(self, switch: str) -> str | None:
        if self._config.mode == "two":
            return switch if switch in ("choose", "deliver") else None
        return "main" if switch == "main" else None


def _choice_action(choices: Sequence[str], index: int, args: dict[str, Any]) -> SwitchAction:
    """A choice that names a command (go, drink, pause...) is that command; any other is a select."""
    choice = choices[index]
    args = args | {"choice": choice, "index": index}
    try:
        return SwitchAction(CommandKind(choice), args)
    except ValueError:
        return SwitchAction(CommandKind.SELECT, args)
