"""Which object of the table a description means, decided when the command is taken.

The description is parsed by the speech side (feedd.inputs.object_reference.describe: nouns, one
colour, a side); this resolves it against the table's snapshot at ``now``. It never guesses: one
match is the object; no match, several that the words cannot tell apart, or a match seen too long
ago is a ``Refusal`` with a stable code and a sentence to say back ("two red jars: left or right?").
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

from feedd.inputs.object_reference import ObjectDescription, Unclear, describe
from feedd.inputs.scene import person_right
from feedd.scene.table import SceneObject, SceneTable

RefusalCode = Literal[
    "unclear", "no_objects", "not_seen", "ambiguous", "wrong_side", "stale", "not_graspable"
]

# Words a person puts in front of the noun that the camera cannot check: "medicine jar", "slice of apple".
QUALIFIERS = frozenset(
    {"medicine", "pill", "pills", "vitamin", "water", "juice", "glass", "plastic", "piece", "slice", "of",
     "big", "small", "little", "large", "round", "whole", "fresh"}
)  # fmt: skip
SYNONYMS: dict[str, frozenset[str]] = {
    "jar": frozenset({"jar", "pot", "container", "tub", "box"}),
    "bottle": frozenset({"bottle", "flask"}),
    "thermometer": frozenset({"thermometer"}),
    "apple": frozenset({"apple"}),
    "bread": frozenset({"bread", "toast", "roll", "bun"}),
    "bowl": frozenset({"bowl", "dish"}),
    "cup": frozenset({"cup", "mug", "glass", "beaker"}),
    "object": frozenset({"object"}),
}
_COUNT_WORDS = ("no", "one", "two", "three", "four", "five", "six", "seven", "eight", "nine")


@dataclass(frozen=True)
class Refusal:
    code: RefusalCode
    reason: str  # said back to the person


def resolve(
    description: ObjectDescription | str,
    objects: SceneTable | Sequence[SceneObject],
    now: float,
    *,
    person_facing: Sequence[float] = (-1.0, 0.0, 0.0),
    max_age_s: float = 3.0,
    min_lateral_separation_m: float = 0.03,
) -> SceneObject | Refusal:
    """The one object ``description`` names, or why not. ``objects``: the table (snapshot at ``now``)
    or a snapshot already taken."""
    parsed = describe(description.split()) if isinstance(description, str) else description
    if isinstance(parsed, Unclear):
        return Refusal("unclear", parsed.reason)
    if parsed.is_empty:
        return Refusal("unclear", "which object? Say its name, colour or side")
    scene = objects.snapshot(now) if isinstance(objects, SceneTable) else tuple(objects)
    what = _phrase(parsed)
    if not scene:
        return Refusal("no_objects", f"I see nothing on the table, so no {what}")
    if all(o.age > max_age_s for o in scene):
        newest = min(o.age for o in scene)
        return Refusal("stale", f"I last looked at the table {newest:.0f} s ago; let me look again")
    matches = [o for o in scene if _matches(parsed, o)]
    if not matches:
        return Refusal("not_seen", f"no {what} in view; I see: {_listing(scene)}")
    if parsed.side is None:
        if len(matches) > 1:
            return Refusal("ambiguous", f"{_count(len(matches))} {_plural(what)}: {_which(matches)}?")
        return _fresh(matches[0], what, max_age_s)
    right = person_right(person_facing)
    sign = 1.0 if parsed.side == "right" else -1.0
    ordered = sorted(matches, key=lambda o: sign * float(np.asarray(o.position) @ right), reverse=True)
    chosen = ordered[0]
    if len(ordered) > 1:
        gap = sign * float((np.asarray(ordered[0].position) - np.asarray(ordered[1].position)) @ right)
        if gap < min_lateral_separation_m:
            return Refusal(
                "ambiguous",
                f"{_count(len(matches))} {_plural(what)} side by side: "
                f"I cannot tell which is on your {parsed.side}",
            )
        return _fresh(chosen, what, max_age_s)
    opposite = "left" if parsed.side == "right" else "right"
    if chosen.side == opposite:
        return Refusal("wrong_side", f"the {chosen.spoken()} is on your {opposite}, not your {parsed.side}")
    return _fresh(chosen, what, max_age_s)


# Food the workspace camera names that stands on the table by itself (not in a bowl): handed over.
SOLID_FOODS = frozenset({"bread", "apple", "toast", "roll", "bun"})
SECOND_BOWL_FOODS = frozenset({"pea", "peas"})  # the sim's second bowl (sim/objects.py)
_FUNCTION_WORDS = frozenset({"the", "a", "an", "of", "some", "with", "my", "more"})


def food_words(food: str) -> frozenset[str]:
    """The words of a food as said, singular, without articles: "the green peas" -> {green, pea}."""
    return frozenset(_singular(w) for w in food.lower().split() if w not in _FUNCTION_WORDS)


def food_refusal(food: str, bowl_food: str, other_bowls: Sequence[str] = ()) -> str:
    """Why "feed me the <food>" is refused when the feeding bowl holds ``bowl_food`` and the other taught
    bowls hold ``other_bowls``, honestly: a solid food is handed over, not scooped; a food that is in
    no taught bowl is not on this table, and the answer says what is."""
    words = food.split()
    head = _singular(words[-1]) if words else food
    if head in SOLID_FOODS:
        return f"the {head} is not in a bowl: say give me the {head}"
    if not other_bowls and (head in SECOND_BOWL_FOODS or food in SECOND_BOWL_FOODS):
        # The sim's table has a second bowl of peas; without its taught poses the spoon cannot reach it.
        return (
            f"the peas are in the second bowl, whose place is not taught (config [[poses.bowls]]); "
            f"the spoon scoops only from the feeding bowl ({bowl_food})"
        )
    if other_bowls:
        return f"there is no {food} on this table (the bowls hold {' and '.join([bowl_food, *other_bowls])})"
    return f"there is no {food} on this table (the bowl holds {bowl_food})"


def _fresh(chosen: SceneObject, what: str, max_age_s: float) -> SceneObject | Refusal:
    if chosen.age > max_age_s:
        return Refusal("stale", f"I last saw the {what} {chosen.age:.0f} s ago; let me look again")
    return chosen


def _matches(description: ObjectDescription, obj: SceneObject) -> bool:
    if description.colour is not None and description.colour not in _colours_of(obj):
        return False
    nouns = [_singular(n) for n in description.nouns]
    if not nouns:
        return True  # "the red one"
    head, qualifiers = nouns[-1], nouns[:-1]
    if head not in SYNONYMS.get(obj.name, frozenset({obj.name})):
        return False
    return all(q in QUALIFIERS or q == head for q in qualifiers)


def _colours_of(obj: SceneObject) -> set[str]:
    colours = set(obj.colours) | ({obj.top_colour} if obj.top_colour else set())
    if colours & {"grey"}:
        colours.add("gray")
    return colours


def _singular(word: str) -> str:
    if word.endswith("es") and word[:-2].endswith(("sh", "ch", "x", "s")):
        return word[:-2]
    return word[:-1] if word.endswith("s") and len(word) > 3 and not word.endswith("ss") else word


def _phrase(description: ObjectDescription) -> str:
    head = (
        " ".join([*description.nouns[:-1], _singular(description.nouns[-1])])
        if description.nouns
        else "object"
    )
    return f"{description.colour} {head}" if description.colour else head


def _plural(phrase: str) -> str:
    return phrase + ("es" if phrase.endswith(("s", "sh", "ch", "x")) else "s")


def _count(n: int) -> str:
    return _COUNT_WORDS[n] if n < len(_COUNT_WORDS) else str(n)


def _which(matches: Sequence[SceneObject]) -> str:
    sides = [o.side for o in matches]
    if len(set(sides)) == len(sides):
        order = [s for s in ("left", "middle", "right") if s in sides]
        return " or ".join(order)
    return "which one"


def _listing(scene: Sequence[SceneObject]) -> str:
    def article(phrase: str) -> str:
        return ("an " if phrase[:1] in "aeiou" else "a ") + phrase

    return ", ".join(article(o.spoken()) for o in sorted(scene, key=lambda o: o.id))
