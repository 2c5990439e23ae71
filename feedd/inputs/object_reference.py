"""Object descriptions in spoken requests, and which scene object they mean.

The speech paper extracts "the medicine jar on the left" from "please give me the medicine jar on
the left" with an extractive question-answering model. Here the command phrase in front is known
(feedd.inputs.intents strips it), so the rest of the sentence is the description; this module splits
it into nouns, a colour and a side. Which object it means is decided against the object table when
the command is taken (feedd.scene.resolve), never when the words were parsed.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

Side = Literal["left", "right"]

DETERMINERS = frozenset({"the", "a", "an", "some", "my", "that", "this"})
COLOURS = frozenset(
    {"red", "blue", "green", "yellow", "white", "black", "orange", "purple", "pink", "brown", "grey", "gray"}
)
ATTRIBUTE_NOUNS = frozenset({"cover", "lid", "cap", "top", "label", "handle"})
GENERIC_NOUNS = frozenset({"one", "thing"})
_SIDE_PREPOSITIONS = frozenset({"on", "to", "at"})
_SIDE_OWNERS = frozenset({"the", "my"})
_PLACES = (("on", "the", "table"), ("from", "the", "table"), ("on", "the", "tray"))


@dataclass(frozen=True)
class ObjectDescription:
    text: str  # as said: "the medicine jar on the left"
    nouns: tuple[str, ...]  # ("medicine", "jar")
    colour: str | None
    side: Side | None

    @property
    def is_empty(self) -> bool:
        return not self.nouns and self.colour is None and self.side is None


@dataclass(frozen=True)
class Unclear:
    """A description that cannot be used; ``reason`` is said back to the person."""

    reason: str
    unknown: tuple[str, ...] = ()


def describe(words: Sequence[str]) -> ObjectDescription | Unclear:
    """Split the words after the command phrase into nouns, colour and side."""
    text = " ".join(words)
    tokens = list(words)
    sides: list[Side] = []
    tokens = _take_side_phrases(tokens, sides)
    for place in _PLACES:
        tokens = _remove_sequence(tokens, place)
    colours: list[str] = []
    if "with" in tokens:
        at = tokens.index("with")
        attribute = [t for t in tokens[at + 1 :] if t not in DETERMINERS]
        unknown = tuple(t for t in attribute if t not in COLOURS and t not in ATTRIBUTE_NOUNS)
        if unknown or not any(t in COLOURS for t in attribute):
            return Unclear(f"I did not understand 'with {' '.join(tokens[at + 1 :])}'", unknown)
        colours += [t for t in attribute if t in COLOURS]
        tokens = tokens[:at]
    nouns: list[str] = []
    for token in tokens:
        if token in DETERMINERS or token in GENERIC_NOUNS:
            continue
        if token in COLOURS:
            colours.append(token)
        elif token in ("left", "right"):
            sides.append(token)  # type: ignore[arg-type]  # "the left jar"
        else:
            nouns.append(token)
    if len(set(colours)) > 1:
        return Unclear(f"'{text}' names more than one colour ({', '.join(sorted(set(colours)))})")
    if len(set(sides)) > 1:
        return Unclear(f"'{text}' says both left and right")
    return ObjectDescription(
        text=text,
        nouns=tuple(nouns),
        colour=colours[0] if colours else None,
        side=sides[0] if sides else None,
    )


def _take_side_phrases(tokens: list[str], sides: list[Side]) -> list[str]:
    out: list[str] = []
    i = 0
    while i < len(tokens):
        window = tokens[i : i + 3]
        if (
            len(window) == 3
            and window[0] in _SIDE_PREPOSITIONS
            and window[1] in _SIDE_OWNERS
            and window[2] in ("left", "right")
        ):
            sides.append(window[2])  # type: ignore[arg-type]
            i += 3
            if tokens[i : i + 1] == ["side"]:
                i += 1
            elif tokens[i : i + 2] == ["hand", "side"]:
                i += 2
            continue
        out.append(tokens[i])
        i += 1
    return out


def _remove_sequence(tokens: list[str], sequence: tuple[str, ...]) -> list[str]:
    n = len(sequence)
    for i in range(len(tokens) - n + 1):
        if tuple(tokens[i : i + n]) == sequence:
            return tokens[:i] + tokens[i + n :]
    return tokens
