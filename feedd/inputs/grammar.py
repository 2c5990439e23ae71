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
# Said after a read-back: the same rejection applies, and the wake word is optional. Not "confirm": it
# starts as "cancel" does (K AH N / K AE N), and a cancel heard as a yes would move the arm.
CONFIRMATIONS = ("yes", "yes please", "yes do it", "no", "no thanks")

# Motion phrases the parser takes from typed transcripts but the recogniser is never offered, because
# a stop said in noise could be heard as them (the phrase table in docs/inputs.md). Found by
# confusable_with_stop() with the pocketsphinx dictionary, except "go": its only close stop is "no"
# (one phone apart), and "robot no" was heard as "robot go" so often that "go" is left to "go ahead",
# "next" and "ready" (measured, bench/bench_speech.py).
SPOKEN_LEFT_OUT: dict[str, str] = {
    "continue": "cancel",
    "carry on": "cancel",
    "let go": "wait",
    "pass me": "pause",
    "hand me": "hold on",
    "go": "no",
}

# Broad phone classes of the CMU dictionary: a substitution within a class costs half.
_PHONE_CLASSES = {
    phone: name
    for name, phones in (
        ("vowel", "AA AE AH AO AW AY EH ER EY IH IY OW OY UH UW"),
        ("stop", "P B T D K G"),
        ("fricative", "F V TH DH S Z SH ZH HH CH JH"),
        ("nasal", "M N NG"),
        ("approximant", "L R W Y"),
    )
    for phone in phones.split()
}
# The first phones decide what the decoder's search keeps: a motion phrase within this class-weighted
# edit distance (per phone) of a stop phrase over their first CONFUSION_PHONES phones, or sharing its
# first two phones, is too close to be offered beside it.
CONFUSION_PHONES = 4
CONFUSION_DISTANCE = 0.45


def phone_distance(a: Sequence[str], b: Sequence[str]) -> float:
    """Edit distance between two phone strings, a substitution within a broad class costing 0.5."""
    row = [float(j) for j in range(len(b) + 1)]
    for i, pa in enumerate(a, 1):
        prev, row[0] = row[0], float(i)
        for j, pb in enumerate(b, 1):
            same = (
                0.0 if pa == pb else 0.5 if _PHONE_CLASSES.get(pa, pa) == _PHONE_CLASSES.get(pb, pb) else 1.0
            )
            prev, row[j] = row[j], min(row[j] + 1, row[j - 1] + 1, prev + same)
    return row[-1]


def confusable(a: Sequence[str], b: Sequence[str]) -> bool:
    """Whether two phrases' pronunciations start alike (CONFUSION_PHONES, CONFUSION_DISTANCE)."""
    n = min(len(a), len(b), CONFUSION_PHONES)
    if n == 0:
        return False
    return tuple(a[:2]) == tuple(b[:2]) or phone_distance(a[:n], b[:n]) / n < CONFUSION_DISTANCE


def stop_phrases() -> list[str]:
    """The stop-like phrases a motion must never be heard for. Not "no": it is one phone from "go" and
    has its own veto (build_stop_grammar with_no)."""
    return [p for e in PHRASES if e.kind in STOP_KINDS for p in e.phrases if p != "no"]


def confusable_pairs(
    phrases: Iterable[str], pronounce: Callable[[str], Sequence[str] | None]
) -> list[tuple[str, str]]:
    """(phrase, stop phrase) pairs that start alike; phrases with a word the dictionary lacks are skipped."""

    def phones(phrase: str) -> list[str] | None:
        out: list[str] = []
        for word in phrase.split():
            found = pronounce(word)
            if found is None:
                return None
            out += found
        return out

    stops = [(s, phones(s)) for s in stop_phrases()]
    pairs = []
    for phrase in phrases:
        mine = phones(phrase)
        if mine is None:
            continue
        pairs += [(phrase, stop) for stop, theirs in stops if theirs is not None and confusable(mine, theirs)]
    return pairs


def build_grammar(
    scene: Sequence[SceneObject],
    known_word: Callable[[str], bool],
    *,
    wake_word: str = "",
    confirmations: bool = False,
) -> Grammar:
    """The grammar of every command; with a wake word, every command but a stop must start with it. Feed names
    only food, give only what is not food, drink from only cups, so "give me the cup" cannot come out
    as "feed me the cup". With ``confirmations`` a yes or no (wake word optional) is in it too."""
    left_out: list[str] = []

    def usable(phrases: Iterable[str], *, commands: bool = False) -> list[str]:
        kept = []
        for phrase in dict.fromkeys(phrases):
            if commands and phrase in SPOKEN_LEFT_OUT:
                continue
            if all(known_word(w) for w in phrase.split()):
                kept.append(phrase)
            else:
                left_out.append(phrase)
        return kept

    rules: dict[str, list[str]] = {}
    simple = usable((p for e in PHRASES if e.slot is ObjectSlot.NONE for p in e.phrases), commands=True)
    feed = usable((p for e in PHRASES if e.kind is CommandKind.FEED for p in e.phrases), commands=True)
    give = usable((p for e in PHRASES if e.kind is CommandKind.GIVE for p in e.phrases), commands=True)
    drink_from = usable(
        (
            p
            for e in PHRASES
            if e.kind is CommandKind.DRINK and e.slot is not ObjectSlot.NONE
            for p in e.phrases
        ),
        commands=True,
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
        # A stop is heard without the wake word too: someone alarmed says "stop", not "robot stop", and
        # a stop heard from talk only stops the arm (the safe direction). Not "no": it is too common.
        bare = usable(stop_phrases())
        if bare:
            rules["bare_stop"] = bare
            top = f"({top}) | [please] <bare_stop> [please | now]"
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


def build_stop_grammar(
    known_word: Callable[[str], bool], *, wake_word: str = "", with_no: bool = False
) -> str:
    """Only the stop-like commands, wake word optional: a motion command heard from the same audio
    competes with it, and the stop wins when it fits nearly as well (feedd.inputs.speech). With
    ``with_no`` also "no" ("robot no" was heard as "robot go"), which never wins, only vetoes
    (SpeechConfig.no_margin): one decode answers both rivals of a motion (recognizer.py says how)."""
    # "no" is not a stop rival: it sounds like "go", and as one it turned too many "robot go" into a
    # cancel.
    stops = [p for p in stop_phrases() if all(known_word(w) for w in p.split())]
    wake = wake_word.strip().lower()
    prefix = f"[{wake}] " if wake and known_word(wake) else ""
    rival = "(<stop> | no)" if with_no else "<stop>"
    name = f"{GRAMMAR_NAME}_rivals" if with_no else f"{GRAMMAR_NAME}_stops"
    return (
        f"#JSGF V1.0;\ngrammar {name};\n<stop> = {_alternatives(stops)};\n"
        f"public <command> = {prefix}[please] {rival} [please];\n"
    )
