"""The JSGF grammar of the recogniser, generated from the command phrases and the scene objects.

A grammar keeps recognition to what feedd can act on (and makes pocketsphinx fast: 10-100 ms per
utterance), so it is rebuilt whenever the scene objects change. Words the pronunciation dictionary
does not know cannot be in a pocketsphinx grammar; phrases and names containing one are left out and
reported (the parser still understands them in typed or phone-recognised transcripts).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass

from feedd.inputs.intents import PHRASES, ObjectSlot
from feedd.inputs.object_reference import ATTRIBUTE_NOUNS
from feedd.inputs.scene import SceneObject

GRAMMAR_NAME = "feedd"
# Every optional word is a place where unrelated speech can fit ("hello there" became "okay bigger" with
# the parser's whole politeness list in the grammar), so the grammar keeps only "please".
GRAMMAR_POLITENESS = ("please",)


@dataclass(frozen=True)
class Grammar:
    jsgf: str
    left_out: tuple[str, ...]  # phrases and names left out for a word the dictionary lacks


def build_grammar(
    scene: Sequence[SceneObject], known_word: Callable[[str], bool], *, wake_word: str = ""
) -> Grammar:
    """The grammar of every command; with a wake word, every command must start with it."""
    left_out: list[str] = []

    def usable(phrases: Iterable[str]) -> list[str]:
        kept = []
        for phrase in dict.fromkeys(phrases):
            if all(known_word(w) for w in phrase.split()):
                kept.append(phrase)
            else:
                left_out.append(phrase)
        return kept

    rules: dict[str, list[str]] = {}
    simple = usable(p for e in PHRASES if e.slot is ObjectSlot.NONE for p in e.phrases)
    feed = usable(p for e in PHRASES if e.slot is ObjectSlot.OPTIONAL for p in e.phrases)
    give = usable(p for e in PHRASES if e.slot is ObjectSlot.REQUIRED for p in e.phrases)
    names = usable([o.name for o in scene] + [o.words[-1] for o in scene])
    colours = usable(o.colour for o in scene if o.colour)
    polite = usable(GRAMMAR_POLITENESS)
    wake = usable([wake_word.strip().lower()]) if wake_word.strip() else []
    if wake_word.strip() and not wake:
        raise ValueError(f"the wake word {wake_word!r} is not in the pronunciation dictionary")

    rules["simple"] = simple
    bodies = ["<simple>"]
    if names:
        rules["name"] = names
        rules["side"] = ["(on | to) (the | my) (left | right)"]
        # Not "the left jar": "the right jar" and "the red jar" sound alike; the side comes after the name.
        forms = ["[the | a] [<colour>] (<name> | one) [<side>]", "the one <side>"]
        if colours:
            rules["colour"] = colours
            rules["attribute"] = usable(sorted(ATTRIBUTE_NOUNS))
            forms.append("[the | a] <name> with [a | the] <colour> <attribute> [<side>]")
        else:
            forms[0] = "[the | a] (<name> | one) [<side>]"
        rules["object"] = forms
    if feed:
        rules["feed"] = [
            f"({_alternatives(feed)}) [[with | some] <object>]" if names else _alternatives(feed)
        ]
        bodies.append("<feed>")
    if give and names:
        rules["give"] = [f"({_alternatives(give)}) <object>"]
        bodies.append("<give>")
    top = f"({' | '.join(bodies)})"
    if polite:
        rules["polite"] = polite
        top = f"[<polite>] {top} [<polite>]"
    if wake:
        top = f"{wake[0]} {top}"

    lines = ["#JSGF V1.0;", f"grammar {GRAMMAR_NAME};"]
    lines += [f"<{name}> = {_alternatives(body)};" for name, body in rules.items()]
    lines.append(f"public <command> = {top};")
    return Grammar("\n".join(lines) + "\n", tuple(left_out))


def _alternatives(phrases: Sequence[str]) -> str:
    return " | ".join(phrases)
