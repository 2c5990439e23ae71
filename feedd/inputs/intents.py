"""Transcript → command, for the commands of every flow.

A transcript is normalised (lower case, contractions expanded, punctuation dropped), politeness around
it is removed ("please", "robot", "can you"...), then the longest known command phrase at its start
decides the command. A phrase that takes no object must be the whole transcript; feed may and give
must be followed by an object description (feedd.inputs.object_reference), resolved against the
scene. Anything else is refused with the words that were not understood: nothing is guessed into
motion. The same phrase table generates the recogniser's grammar (feedd.inputs.grammar).

Safety comes before the phrase table: a stop-like word anywhere ("stop", "wait a second", "hold on
please") is that stop command whatever else was said, a negation ("I am not ready", "no more food",
"do not go") is refused with its reason, and each command takes only its kind of object (feed food,
drink a cup, give anything that is not food).
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass
from enum import StrEnum
from typing import Any

from feedd.commands import Command, CommandKind, CommandSource
from feedd.inputs.object_reference import ObjectDescription, Unclear, describe
from feedd.inputs.scene import SceneObject


class ObjectSlot(StrEnum):
    NONE = "none"  # the phrase is the whole command
    OPTIONAL = "optional"  # "feed me" or "feed me the rice"
    REQUIRED = "required"  # "give me" needs what


@dataclass(frozen=True)
class CommandPhrases:
    kind: CommandKind
    phrases: tuple[str, ...]
    slot: ObjectSlot = ObjectSlot.NONE


PHRASES: tuple[CommandPhrases, ...] = (
    CommandPhrases(CommandKind.GO, ("go", "next", "go ahead", "ready", "i am ready")),
    CommandPhrases(CommandKind.CANCEL, ("stop", "cancel", "stop it", "cancel that", "stop that", "no")),
    CommandPhrases(CommandKind.ESTOP, ("emergency stop",)),
    CommandPhrases(
        CommandKind.PAUSE,
        ("pause", "wait", "hold on", "wait a second", "wait a moment", "hold on a second", "one moment"),
    ),
    CommandPhrases(CommandKind.RESUME, ("resume", "continue", "carry on")),
    CommandPhrases(CommandKind.SKIP, ("skip", "skip it", "skip this", "skip this one")),
    CommandPhrases(CommandKind.RESCOOP, ("scoop again", "try again")),
    CommandPhrases(CommandKind.MORE, ("more", "more food", "bigger", "bigger bites", "a bigger bite")),
    CommandPhrases(CommandKind.LESS, ("less", "less food", "smaller", "smaller bites", "a smaller bite")),
    CommandPhrases(CommandKind.OPEN, ("open", "open the gripper", "open your hand", "let go", "release")),
    CommandPhrases(
        CommandKind.DRINK,
        ("drink", "a drink", "give me a drink", "i want a drink", "i would like a drink", "i am thirsty"),
    ),
    CommandPhrases(CommandKind.DRINK, ("drink from", "a drink from"), ObjectSlot.REQUIRED),
    CommandPhrases(
        CommandKind.FEED,
        ("feed me", "feed", "i want to eat", "i would like to eat", "give me a bite", "another bite"),
        ObjectSlot.OPTIONAL,
    ),
    CommandPhrases(
        CommandKind.GIVE,
        ("give me", "bring me", "hand me", "pass me", "get me", "i want", "i would like", "i need"),
        ObjectSlot.REQUIRED,
    ),
)

LEADING_POLITENESS: tuple[str, ...] = ("please", "robot", "can you", "could you", "would you", "okay", "now")
TRAILING_POLITENESS: tuple[str, ...] = ("please", "now", "thanks", "thank you")
# Words between a feed phrase and its food that carry nothing: "feed me with some rice".
_FEED_LINKERS = frozenset({"with", "some"})

# Commands that start a motion: with confirm_motion they wait for a spoken "yes" or a button.
MOTION_KINDS = frozenset(
    {
        CommandKind.GO,
        CommandKind.FEED,
        CommandKind.GIVE,
        CommandKind.DRINK,
        CommandKind.OPEN,
        CommandKind.RESUME,
    }
)
# Commands that stop or hold a motion; the stronger wins when several are said.
STOP_KINDS = (CommandKind.ESTOP, CommandKind.CANCEL, CommandKind.PAUSE)
# A stop-like word anywhere makes the whole utterance that stop ("wait a second", "stop it now or else").
_STOP_WORDS: tuple[tuple[tuple[str, ...], CommandKind], ...] = (
    (("emergency",), CommandKind.ESTOP),
    (("stop",), CommandKind.CANCEL),
    (("cancel",), CommandKind.CANCEL),
    (("halt",), CommandKind.CANCEL),
    (("wait",), CommandKind.PAUSE),
    (("pause",), CommandKind.PAUSE),
    (("hold", "on"), CommandKind.PAUSE),
    (("hang", "on"), CommandKind.PAUSE),
)
NEGATIONS = frozenset({"not", "no", "never", "nothing", "none", "nope", "neither", "nor"})
YES_PHRASES = ("yes", "yes please", "yes do it", "confirm", "yeah")
NO_PHRASES = ("no", "no thanks", "no thank you", "cancel", "cancel that", "stop")
# Which objects each command takes (SceneObject.kind).
_TAKES: dict[CommandKind, tuple[frozenset[str], str]] = {
    CommandKind.FEED: (frozenset({"food"}), "I can only feed you food"),
    CommandKind.DRINK: (frozenset({"cup"}), "I can only give you a drink from a cup"),
    # Food that can be held (an apple, bread) is handed over too, as the speech paper does ("give me a
    # slice of apple"); what is in a bowl is fed (the flow says so: it knows where the bowls are).
    CommandKind.GIVE: (frozenset({"object", "cup", "food"}), "I can hand over only what I can hold"),
}

_CONTRACTIONS = {
    "i'm": "i am",
    "i'd": "i would",
    "don't": "do not",
    "dont": "do not",
    "won't": "will not",
    "isn't": "is not",
    "can't": "can not",
    "let's": "let us",
    "re-scoop": "scoop again",
}


@dataclass(frozen=True)
class SpeechIntent:
    kind: CommandKind
    transcript: str  # normalised
    phrase: str  # the command phrase that matched
    description: ObjectDescription | None = None


@dataclass(frozen=True)
class NotUnderstood:
    transcript: str
    reason: str  # said back to the person
    unknown: tuple[str, ...] = ()  # the words that were not understood
    code: str = "not_understood"  # or "object_unclear", "negation", "wrong_object"


def normalise(text: str) -> list[str]:
    lowered = text.lower().strip()
    for contraction, expansion in _CONTRACTIONS.items():
        lowered = lowered.replace(contraction, expansion)
    return re.sub(r"[^a-z0-9 ]+", " ", lowered).split()


def _strip_politeness(tokens: list[str]) -> list[str]:
    changed = True
    while changed and tokens:
        changed = False
        for phrase in LEADING_POLITENESS:
            words = phrase.split()
            if tokens[: len(words)] == words:
                tokens, changed = tokens[len(words) :], True
        for phrase in TRAILING_POLITENESS:
            words = phrase.split()
            if len(tokens) > len(words) and tokens[-len(words) :] == words:
                tokens, changed = tokens[: -len(words)], True
    return tokens


def _longest_phrase(tokens: list[str]) -> tuple[CommandPhrases, str] | None:
    best: tuple[CommandPhrases, str] | None = None
    for entry in PHRASES:
        for phrase in entry.phrases:
            words = phrase.split()
            if tokens[: len(words)] == words and (best is None or len(words) > len(best[1].split())):
                best = (entry, phrase)
    return best


def stop_in(tokens: Sequence[str]) -> CommandKind | None:
    """The strongest stop-like command said anywhere in the words, if any."""
    found: set[CommandKind] = set()
    for words, kind in _STOP_WORDS:
        n = len(words)
        if any(tuple(tokens[i : i + n]) == words for i in range(len(tokens) - n + 1)):
            found.add(kind)
    return next((k for k in STOP_KINDS if k in found), None)


def confirmation(text: str) -> bool | None:
    """True for a spoken yes, False for a no, None for anything else."""
    transcript = " ".join(_strip_politeness(normalise(text)))
    if transcript in YES_PHRASES:
        return True
    if transcript in NO_PHRASES:
        return False
    return None


def parse_transcript(text: str) -> SpeechIntent | NotUnderstood:
    tokens = _strip_politeness(normalise(text))
    transcript = " ".join(tokens)
    if not tokens:
        return NotUnderstood(text.strip(), "I heard nothing I could use")
    stop = stop_in(tokens)
    if stop is not None:
        # Stop wins over whatever else was said: "do not stop" stops too (a stop is always safe).
        return SpeechIntent(stop, transcript, next(p for e in PHRASES if e.kind is stop for p in e.phrases))
    negation = sorted(set(tokens) & NEGATIONS)
    if negation and not (len(set(tokens)) == 1 and tokens[0] == "no"):
        return NotUnderstood(
            transcript,
            f"I heard '{' '.join(negation)}' in '{transcript}' and do nothing on a negation; "
            "say the command itself",
            tuple(negation),
            code="negation",
        )
    match = _longest_phrase(tokens)
    if match is None:
        return NotUnderstood(transcript, f"I did not understand '{transcript}'", tuple(tokens))
    entry, phrase = match
    rest = tokens[len(phrase.split()) :]
    if entry.slot is ObjectSlot.NONE:
        if rest:
            return NotUnderstood(
                transcript, f"I understood '{phrase}' but not '{' '.join(rest)}'", tuple(rest)
            )
        return SpeechIntent(entry.kind, transcript, phrase)
    if entry.kind is CommandKind.FEED:
        while rest and rest[0] in _FEED_LINKERS:
            rest = rest[1:]
    if not rest:
        if entry.slot is ObjectSlot.REQUIRED:
            return NotUnderstood(transcript, f"'{phrase}' what? Say which object")
        return SpeechIntent(entry.kind, transcript, phrase)
    description = describe(rest)
    if isinstance(description, Unclear):
        return NotUnderstood(transcript, description.reason, description.unknown)
    return SpeechIntent(entry.kind, transcript, phrase, description)


def interpret(
    text: str,
    scene: Sequence[SceneObject],
    *,
    person_facing: Sequence[float],
    min_lateral_separation_m: float,
    extra_args: dict[str, Any] | None = None,
) -> Command | NotUnderstood:
    """A transcript as a speech command, or what was not understood.

    The object a description names is decided by the flow when it takes the command, against the
    object table as it is then (feedd.scene.resolve): the words travel as ``args["description"]``.
    When the speech side is given a scene of its own (a phone app's list of what is on the table),
    the description is also resolved against it here, with the same resolver, so a request for
    something that is not there is refused before it is read back."""
    intent = parse_transcript(text)
    if isinstance(intent, NotUnderstood):
        return intent
    args: dict[str, Any] = {"transcript": intent.transcript} | (extra_args or {})
    if intent.description is None:
        return Command(intent.kind, CommandSource.SPEECH, args)
    args["description"] = intent.description.text
    if not scene:
        if intent.kind is CommandKind.FEED and intent.description.nouns:
            args["food"] = " ".join(intent.description.nouns)
        return Command(intent.kind, CommandSource.SPEECH, args)
    # Imported here: feedd.scene builds on feedd.inputs.scene, which this package exports.
    from feedd.scene.resolve import Refusal, resolve
    from feedd.scene.table import from_spoken

    chosen = resolve(
        intent.description,
        from_spoken(scene, person_facing),
        now=0.0,
        person_facing=person_facing,
        min_lateral_separation_m=min_lateral_separation_m,
    )
    if isinstance(chosen, Refusal):
        unknown = intent.description.nouns if chosen.code == "not_seen" else ()
        return NotUnderstood(intent.transcript, chosen.reason, unknown, code="object_unclear")
    target = scene[chosen.id]
    takes = _TAKES.get(intent.kind)
    if takes is not None and target.kind not in takes[0]:
        return NotUnderstood(
            intent.transcript,
            f"{takes[1]}; {target.spoken()} is {'food' if target.kind == 'food' else 'not food'}"
            if intent.kind is not CommandKind.DRINK
            else f"{takes[1]}; {target.spoken()} is not a cup",
            (target.name,),
            code="wrong_object",
        )
    key = "food" if intent.kind is CommandKind.FEED else "object"
    args |= {key: target.name, "colour": target.colour, "position": list(target.position)}
    return Command(intent.kind, CommandSource.SPEECH, args)
