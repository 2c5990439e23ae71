"""Spoken command samples and their synthesis with espeak-ng: the speech self-test of feedd.

Used by the speech tests and bench/bench_speech.py, and usable on a caregiver's machine to check
that recognition works there. espeak-ng is a Debian package (apt-get install espeak-ng); synthesis
returns 16 kHz mono 16-bit PCM ready for the recogniser.
"""

from __future__ import annotations

import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from feedd.commands import CommandKind
from feedd.inputs.audio import Pcm16, load_pcm16

# A table as the person sees it, sitting across from the robot base looking along -x: their left is -y.
SAMPLE_SCENE: tuple[dict[str, Any], ...] = (
    {"name": "medicine jar", "colour": "red", "position": [0.55, -0.20, 0.02]},
    {"name": "medicine jar", "colour": "blue", "position": [0.55, 0.20, 0.02]},
    {"name": "bottle", "colour": "green", "position": [0.45, 0.05, 0.02]},
    {"name": "apple", "colour": "red", "position": [0.40, -0.05, 0.02]},
    {"name": "bread", "colour": "brown", "position": [0.35, 0.10, 0.02]},
    {"name": "cup", "colour": "white", "position": [0.40, 0.25, 0.02]},
)


@dataclass(frozen=True)
class SpokenSample:
    text: str
    kind: CommandKind | None  # None: must be refused
    target: tuple[str, str] | None = None  # (name, colour) of the object it must resolve to


def _s(text: str, kind: CommandKind | None, target: tuple[str, str] | None = None) -> SpokenSample:
    return SpokenSample(text, kind, target)


K = CommandKind
COMMAND_SAMPLES: tuple[SpokenSample, ...] = (
    _s("go", K.GO),
    _s("next", K.GO),
    _s("go ahead", K.GO),
    _s("stop", K.CANCEL),
    _s("cancel", K.CANCEL),
    _s("pause", K.PAUSE),
    _s("wait", K.PAUSE),
    _s("resume", K.RESUME),
    _s("continue", K.RESUME),
    _s("skip", K.SKIP),
    _s("skip this one", K.SKIP),
    _s("more", K.MORE),
    _s("bigger bites", K.MORE),
    _s("less", K.LESS),
    _s("smaller bites", K.LESS),
    _s("open", K.OPEN),
    _s("open the gripper", K.OPEN),
    _s("scoop again", K.RESCOOP),
    _s("emergency stop", K.ESTOP),
    _s("I want a drink", K.DRINK),
    _s("I am thirsty", K.DRINK),
    _s("drink", K.DRINK),
    _s("feed me", K.FEED),
    _s("feed me the bread", K.FEED, ("bread", "brown")),
    _s("I want to eat the apple", K.FEED, ("apple", "red")),
    _s("please give me the medicine jar on the left", K.GIVE, ("medicine jar", "red")),
    _s("give me the medicine jar on the right", K.GIVE, ("medicine jar", "blue")),
    _s("I want the medicine jar with blue cover", K.GIVE, ("medicine jar", "blue")),
    _s("please give me the red medicine jar", K.GIVE, ("medicine jar", "red")),
    _s("bring me the green bottle", K.GIVE, ("bottle", "green")),
    _s("hand me the cup", K.GIVE, ("cup", "white")),
    _s("get me the white cup", K.GIVE, ("cup", "white")),
    _s("pass me the apple", K.GIVE, ("apple", "red")),
)

# Speech that must not become a command.
REFUSED_SAMPLES: tuple[SpokenSample, ...] = (
    _s("hello there", None),
    _s("what a lovely day today", None),
    _s("I would like some tea", None),
    _s("do not go", None),
    _s("give me the red one", None),  # red jar or red apple: ambiguous
)

VOICES: tuple[str, ...] = ("en-us", "en-us+f3", "en-gb")


def espeak_missing() -> str | None:
    if shutil.which("espeak-ng") is None:
        return "espeak-ng is not installed (apt-get install espeak-ng)"
    return None


def synthesize(text: str, voice: str = "en-us", *, words_per_minute: int = 150) -> Pcm16:
    """Speak ``text`` with espeak-ng and return it as 16 kHz mono 16-bit PCM."""
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "utterance.wav"
        subprocess.run(
            ["espeak-ng", "-v", voice, "-s", str(words_per_minute), "-w", str(path), text],
            check=True,
            capture_output=True,
            timeout=30,
        )
        return load_pcm16(path)
