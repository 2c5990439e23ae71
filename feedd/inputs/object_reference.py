"""Object descriptions in spoken requests, and which scene object they mean.

The speech paper extracts "the medicine jar on the left" from "please give me the medicine jar on
the left" with an extractive question-answering model. Here the command phrase in front is known
(feedd.inputs.intents strips it), so the rest of the sentence is the description; this module splits
it into nouns, a colour and a side and resolves it against the scene. It never guesses: no match, or
more than one that the description cannot tell apart, is a refusal that says why.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

from feedd.inputs.scene import SceneObject, lateral_offsets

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


def resolve(
    description: ObjectDescription,
    scene: Sequence[SceneObject],
    *,
    person_facing: Sequence[float],
    min_lateral_separation_m: float,
) -> SceneObject | Unclear:
    if description.is_empty:
        return Unclear("which object? Say its name, colour or side")
    if not scene:
        return Unclear(f"I do not see any objects, so not {description.text}")
    candidates = [o for o in scene if _matches(description, o)]
    if not candidates:
        return Unclear(f"I do not see {description.text}; I see {_listing(scene)}", description.nouns)
    if description.side is None:
        if len(candidates) == 1:
            return candidates[0]
        return Unclear(f"which one? I see {_listing(candidates)}")
    offsets = lateral_offsets(candidates, person_facing)
    sign = -1.0 if description.side == "left" else 1.0
    order = sorted(range(len(candidates)), key=lambda i: sign * offsets[i], reverse=True)
    chosen = candidates[order[0]]
    if len(candidates) > 1:
        gap = sign * (offsets[order[0]] - offsets[order[1]])
        if gap < min_lateral_separation_m:
            return Unclear(f"I cannot tell which is further {description.side}: {_listing(candidates)}")
        return chosen
    others = [o for o in scene if o is not chosen]
    if others:
        # A lone match must really be on the side that was said, relative to the rest of the scene.
        everything = lateral_offsets(scene, person_facing)
        centre = float(everything.mean())
        if sign * (offsets[0] - centre) < min_lateral_separation_m / 2:
            other_side = "right" if description.side == "left" else "left"
            return Unclear(f"{chosen.spoken()} is not on your {description.side}; it is on your {other_side}")
    return chosen


def _matches(description: ObjectDescription, obj: SceneObject) -> bool:
    if description.colour is not None and obj.colour != description.colour:
        return False
    words = set(obj.words)
    return all(noun in words or _singular(noun) in words for noun in description.nouns)


def _singular(word: str) -> str:
    return word[:-1] if word.endswith("s") and len(word) > 3 else word


def _listing(objects: Sequence[SceneObject]) -> str:
    return ", ".join(o.spoken() for o in objects)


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
