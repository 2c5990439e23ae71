"""The JSGF grammar of the recogniser, generated from the command phrases and the scene objects.

A grammar keeps recognition to what feedd can act on (and makes pocketsphinx fast: 10-100 ms per
utterance), so it is rebuilt whenever the scene objects change. Words the pronunciation dictionary
does not know cannot be in a pocketsphinx grammar; phrases and names containing one are left out and
reported (the parser still understands them in typed or phone-recognised transcripts).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass

from feedd.commands import CommandKind
from feedd.inputs.intents import PHRASES, STOP_KINDS, ObjectSlot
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


# Negated commands are in the grammar so that "robot I am not ready" is heard as that, and refused, and
# not forced into "robot ready" (a go).
NEGATION_HEADS = ("i am not", "i do not want", "i do not", "do not", "not", "no more", "never")
NEGATION_TAILS = ("ready", "hungry", "thirsty", "food", "more", "go", "feed me", "a drink", "to eat", "that")
# Said after a read-back: the same rejection applies, and the wake word is optional.
CONFIRMATIONS = ("yes", "yes please", "yes do it", "confirm", "no", "no thanks")


def build_grammar(
    scene: Sequence[SceneObject],
    known_word: Callable[[str], bool],
    *,
    wake_word: str = "",
    confirmations: bool = False,
) -> Grammar:
    """The grammar of every command; with a wake word, every command must start with it. Feed names
    only food, give only what is not food, drink from only cups, so "give me the cup" cannot come out
    as "feed me the cup". With ``confirmations`` a yes or no (wake word optional) is in it too."""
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
    feed = usable(p for e in PHRASES if e.kind is CommandKind.FEED for p in e.phrases)
    give = usable(p for e in PHRASES if e.kind is CommandKind.GIVE for p in e.phrases)
    drink_from = usable(
        p for e in PHRASES if e.kind is CommandKind.DRINK and e.slot is not ObjectSlot.NONE for p in e.phrases
    )
    polite = usable(GRAMMAR_POLITENESS)
    wake = usable([wake_word.strip().lower()]) if wake_word.strip() else []
    if wake_word.strip() and not wake:
        raise ValueError(f"the wake word {wake_word!r} is not in the pronunciation dictionary")

    rules["simple"] = simple
    bodies = ["<simple>"]
    sides_added = False
    objects: dict[str, bool] = {}
    for rule, kinds in (("food", {"food"}), ("thing", {"object", "cup"}), ("cup", {"cup"})):
        chosen = [o for o in scene if o.kind in kinds]
        names = usable([o.name for o in chosen] + [o.words[-1] for o in chosen])
        if not names:
            continue
        if not sides_added:
            rules["side"] = ["(on | to) (the | my) (left | right)"]
            sides_added = True
        colours = usable(o.colour for o in chosen if o.colour)
        rules[f"{rule}_name"] = names
        # Not "the left jar": "the right jar" and "the red jar" sound alike; the side comes after the name.
        forms = [f"[the | a] (<{rule}_name> | one) [<side>]", "the one <side>"]
        if colours:
            rules[f"{rule}_colour"] = colours
            rules["attribute"] = usable(sorted(ATTRIBUTE_NOUNS))
            forms[0] = f"[the | a] [<{rule}_colour>] (<{rule}_name> | one) [<side>]"
            forms.append(f"[the | a] <{rule}_name> with [a | the] <{rule}_colour> <attribute> [<side>]")
        rules[f"{rule}_object"] = forms
        objects[rule] = True
    if feed:
        feed_phrases = _alternatives(feed)
        rules["feed"] = [
            f"({feed_phrases}) [[with | some] <food_object>]" if "food" in objects else feed_phrases
        ]
        bodies.append("<feed>")
    if give and "thing" in objects:
        rules["give"] = [f"({_alternatives(give)}) <thing_object>"]
        bodies.append("<give>")
    if drink_from and "cup" in objects:
        rules["drink_from"] = [f"({_alternatives(drink_from)}) <cup_object>"]
        bodies.append("<drink_from>")
    negation_heads, negation_tails = usable(NEGATION_HEADS), usable(NEGATION_TAILS)
    if negation_heads:
        rules["negated"] = [f"({_alternatives(negation_heads)}) [{_alternatives(negation_tails)} | <simple>]"]
        bodies.append("<negated>")
    top = f"({' | '.join(bodies)})"
    if polite:
        rules["polite"] = polite
        top = f"[<polite>] {top} [<polite>]"
    if wake:
        top = f"{wake[0]} {top}"
    if confirmations:
        answers = usable(CONFIRMATIONS)
        if answers:
            rules["answer"] = answers
            top = f"({top}) | {'[' + wake[0] + '] ' if wake else ''}<answer>"

    lines = ["#JSGF V1.0;", f"grammar {GRAMMAR_NAME};"]
    lines += [f"<{name}> = {_alternatives(body)};" for name, body in rules.items()]
    lines.append(f"public <command> = {top};")
    return Grammar("\n".join(lines) + "\n", tuple(left_out))


def _alternatives(phrases: Sequence[str]) -> str:
    return " | ".join(phrases)


def build_stop_grammar(known_word: Callable[[str], bool], *, wake_word: str = "") -> str:
    """Only the stop-like commands, wake word optional: a motion command heard from the same audio
    competes with it, and the stop wins when it fits nearly as well (feedd.inputs.speech)."""
    # Not "no": it sounds like "go", and as a competitor it turned too many "robot go" into a cancel. It
    # has its own grammar (build_no_grammar) and margin.
    stops = [
        p
        for e in PHRASES
        if e.kind in STOP_KINDS
        for p in e.phrases
        if p != "no" and all(known_word(w) for w in p.split())
    ]
    wake = wake_word.strip().lower()
    prefix = f"[{wake}] " if wake and known_word(wake) else ""
    return (
        f"#JSGF V1.0;\ngrammar {GRAMMAR_NAME}_stops;\n<stop> = {_alternatives(stops)};\n"
        f"public <command> = {prefix}[please] <stop> [please];\n"
    )


def build_no_grammar(known_word: Callable[[str], bool], *, wake_word: str = "") -> str:
    """Just "no", wake word optional: "robot no" was heard as "robot go". A motion whose "no" reading
    fits nearly as well is refused (SpeechConfig.no_margin); "no" never wins, it only vetoes."""
    wake = wake_word.strip().lower()
    prefix = f"[{wake}] " if wake and known_word(wake) else ""
    return f"#JSGF V1.0;\ngrammar {GRAMMAR_NAME}_no;\npublic <command> = {prefix}[please] no [please];\n"
