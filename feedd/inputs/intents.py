"""Transcript → command, for the commands of every flow.

A transcript is normalised (lower case, contractions expanded, punctuation dropped), politeness around
it is removed ("please", "robot", "can you"...), then the longest known command phrase at its start
decides the command. A phrase that takes no object must be the whole transcript; feed may and give
must be followed by an object description (feedd.inputs.object_reference), resolved against the
scene. Anything else is refused with the words that were not understood: nothing is guessed into
motion. The same phrase table generates the recogniser's grammar (feedd.inputs.grammar).
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass
from enum import StrEnum
from typing import Any

from feedd.commands import Command, CommandKind, CommandSource
from feedd.inputs.object_reference import ObjectDescription, Unclear, describe, resolve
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
    CommandPhrases(CommandKind.CANCEL, ("stop", "cancel", "stop it", "cancel that")),
    CommandPhrases(CommandKind.ESTOP, ("emergency stop",)),
    CommandPhrases(CommandKind.PAUSE, ("pause", "wait", "hold on")),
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

_CONTRACTIONS = {
    "i'm": "i am",
    "i'd": "i would",
    "don't": "do not",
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
    code: str = "not_understood"  # or "object_unclear": understood, but which object is not clear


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


def parse_transcript(text: str) -> SpeechIntent | NotUnderstood:
    tokens = _strip_politeness(normalise(text))
    transcript = " ".join(tokens)
    if not tokens:
        return NotUnderstood(text.strip(), "I heard nothing I could use")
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
    """A transcript as a speech command with its object resolved, or what was not understood."""
    intent = parse_transcript(text)
    if isinstance(intent, NotUnderstood):
        return intent
    args: dict[str, Any] = {"transcript": intent.transcript} | (extra_args or {})
    if intent.description is not None:
        target = resolve(
            intent.description,
            scene,
            person_facing=person_facing,
            min_lateral_separation_m=min_lateral_separation_m,
        )
        if isinstance(target, Unclear):
            return NotUnderstood(intent.transcript, target.reason, target.unknown, code="object_unclear")
        key = "food" if intent.kind is CommandKind.FEED else "object"
        args |= {
            key: target.name,
            "colour": target.colour,
            "position": list(target.position),
            "description": intent.description.text,
        }
    return Command(intent.kind, CommandSource.SPEECH, args)
