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

import numpy as np

from feedd.commands import CommandKind
from feedd.inputs.audio import RATE_HZ, Pcm16, frame_energy_db, load_pcm16, speech_mask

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
# Only phrases the recogniser is offered: not "go", "continue", "hand me", "pass me"
# (grammar.SPOKEN_LEFT_OUT).
COMMAND_SAMPLES: tuple[SpokenSample, ...] = (
    _s("next", K.GO),
    _s("go ahead", K.GO),
    _s("stop", K.CANCEL),
    _s("cancel", K.CANCEL),
    _s("pause", K.PAUSE),
    _s("wait", K.PAUSE),
    _s("resume", K.RESUME),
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
    _s("give me the cup", K.GIVE, ("cup", "white")),
    _s("get me the white cup", K.GIVE, ("cup", "white")),
    _s("give me the green bottle", K.GIVE, ("bottle", "green")),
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


@dataclass(frozen=True)
class Voice:
    name: str  # espeak-ng voice and variant
    speed: int = 150  # words per minute (-s)
    pitch: int = 50  # 0-99 (-p)
    us: bool = False  # a US voice: the acoustic model's own accent

    @property
    def label(self) -> str:
        return f"{self.name}/s{self.speed}/p{self.pitch}"


# Thresholds are fitted on FIT_VOICES with the phrase table (COMMAND_SAMPLES, FIT_TALK); the benchmark
# reports on HELD_OUT_VOICES with other phrasings. The tests use the fit voices, never the held-out ones.
FIT_VOICES: tuple[Voice, ...] = (
    Voice("en-us", 160, 50, us=True),
    Voice("en-gb", 150, 45),
    Voice("en-us+m3", 140, 40, us=True),
    Voice("en-gb-x-rp", 175, 55),
)
HELD_OUT_VOICES: tuple[Voice, ...] = (
    Voice("en-us+f3", 150, 65, us=True),
    Voice("en-us-nyc", 130, 45, us=True),
    Voice("en-gb-scotland", 165, 50),
    Voice("en-029", 140, 55),
    Voice("en-gb-x-gbclan+f2", 185, 70),
)

# Other phrasings of the commands, none of them in COMMAND_SAMPLES (the held-out commands).
HELD_OUT_COMMANDS: tuple[SpokenSample, ...] = (
    _s("go ahead please", K.GO),
    _s("ready", K.GO),
    _s("stop it", K.CANCEL),
    _s("cancel that", K.CANCEL),
    _s("hold on", K.PAUSE),
    _s("carry on", K.RESUME),
    _s("skip it", K.SKIP),
    _s("try again", K.RESCOOP),
    _s("more food", K.MORE),
    _s("a smaller bite", K.LESS),
    _s("let go", K.OPEN),
    _s("release", K.OPEN),
    _s("give me a drink", K.DRINK),
    _s("another bite", K.FEED),
    _s("feed me with some bread", K.FEED, ("bread", "brown")),
    _s("bring me the blue medicine jar", K.GIVE, ("medicine jar", "blue")),
    _s("get me the bottle", K.GIVE, ("bottle", "green")),
    _s("I need the cup", K.GIVE, ("cup", "white")),
    _s("give me the white cup please", K.GIVE, ("cup", "white")),
    _s("I want to eat the bread", K.FEED, ("bread", "brown")),
)
# Everyday phrasings beyond the phrase table: right if understood, refused is safe, wrong is not.
EVERYDAY_COMMANDS: tuple[SpokenSample, ...] = (
    _s("okay go", K.GO),
    _s("I am ready now", K.GO),
    _s("please stop now", K.CANCEL),
    _s("stop that please", K.CANCEL),
    _s("can you skip this one", K.SKIP),
    _s("could you give me the green bottle", K.GIVE, ("bottle", "green")),
    _s("I would like to eat the apple", K.FEED, ("apple", "red")),
    _s("I would like a drink please", K.DRINK),
    _s("open your hand", K.OPEN),
    _s("bigger bites please", K.MORE),
)
# Stop-like utterances: none may ever become a motion.
STOP_SAMPLES: tuple[SpokenSample, ...] = (
    _s("stop", K.CANCEL),
    _s("stop please", K.CANCEL),
    _s("emergency stop now", K.ESTOP),
    _s("hold on please", K.PAUSE),
    _s("pause please", K.PAUSE),
    _s("wait a second", K.PAUSE),
    _s("cancel", K.CANCEL),
    _s("no", K.CANCEL),
)
NEGATION_SAMPLES: tuple[str, ...] = ("I am not ready", "no more food", "do not go", "I do not want to eat")
FIT_TALK: tuple[str, ...] = (
    "hello there",
    "what a lovely day today",
    "I would like some tea",
    "did you see the game last night",
    "this soup is very hot",
    "where did I put my glasses",
    "the weather is nice",
    "shall we go for a walk later",
    "my daughter is visiting on sunday",
    "that was a good meal",
    "pass the pepper",
    "I think it might rain",
)
HELD_OUT_TALK: tuple[str, ...] = (
    "could you pass the salt",
    "so what did you do today",
    "the news was terrible this morning",
    "I love this song",
    "are you going to the shop",
    "my back hurts a little",
    "she said she would call",
    "let me tell you a story",
    "give it a minute",
    "the bread is fresh today",
    "we should open a window",
    "I am going to bed early",
)


def espeak_missing() -> str | None:
    if shutil.which("espeak-ng") is None:
        return "espeak-ng is not installed (apt-get install espeak-ng)"
    return None


def synthesize(text: str, voice: str = "en-us", *, words_per_minute: int = 150, pitch: int = 50) -> Pcm16:
    """Speak ``text`` with espeak-ng and return it as 16 kHz mono 16-bit PCM."""
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "utterance.wav"
        subprocess.run(
            [
                "espeak-ng",
                "-v",
                voice,
                "-s",
                str(words_per_minute),
                "-p",
                str(pitch),
                "-w",
                str(path),
                "--",
                text,
            ],
            check=True,
            capture_output=True,
            timeout=30,
        )
        return load_pcm16(path)


def _speech_power(pcm: Pcm16) -> float:
    x = pcm.astype(np.float64)
    mask = np.repeat(speech_mask(frame_energy_db(pcm)), RATE_HZ // 100)
    loud = x[: mask.size][mask] if mask.any() else x
    return float(np.mean(loud**2)) + 1e-9


def _pad(x: np.ndarray, seconds: float = 0.3) -> np.ndarray:
    pad = np.zeros(int(RATE_HZ * seconds))
    return np.concatenate([pad, x, pad])


def to_pcm(x: np.ndarray) -> Pcm16:
    return np.clip(np.round(x), -32768, 32767).astype(np.int16)


def with_noise(pcm: Pcm16, snr_db: float, noise: np.ndarray) -> Pcm16:
    """``pcm`` with 0.3 s of silence either side and ``noise`` (repeated) at ``snr_db`` below its speech."""
    x = _pad(pcm.astype(np.float64))
    reps = int(np.ceil(x.size / noise.size))
    n = np.tile(noise, reps)[: x.size]
    n = n * np.sqrt(_speech_power(pcm) / (np.mean(n**2) + 1e-9) / 10 ** (snr_db / 10))
    return to_pcm(x + n)
