"""Offline speech recognition with pocketsphinx and a command grammar (optional dependency).

A grammar makes pocketsphinx force every sound into some command ("hello there" came out as "go").
So each recognition also reports how much of the speech in the audio its words do not cover, and the
speech adapter refuses recognitions that leave too much unexplained or lack the wake word (see
SpeechConfig); neither makes a grammar recogniser reject everything it should (docs/inputs.md).
The decoder is not thread-safe: one lock serialises it, and callers run it off the event loop.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from feedd.inputs.audio import FRAME_S, RATE_HZ, Pcm16, frame_energy_db, speech_mask, unexplained_speech
from feedd.inputs.grammar import GRAMMAR_NAME


def pocketsphinx_missing() -> str | None:
    """Why recognition is unavailable, or None when it is available."""
    try:
        import pocketsphinx  # noqa: F401
    except ImportError as exc:
        return f"pocketsphinx is not installed ({exc}); pip install pocketsphinx"
    return None


@dataclass(frozen=True)
class Recognition:
    text: str  # "" when nothing in the grammar was heard
    words: tuple[tuple[str, int, int], ...]  # word, start frame, end frame (10 ms frames)
    unexplained_speech: float  # share of speech frames outside the words
    audio_s: float
    decode_s: float  # wall time of the decode (for the benchmark and the log)


class PocketSphinxRecognizer:
    def __init__(self) -> None:
        from pocketsphinx import Decoder

        # bestpath off: the lattice rescoring lost the last word of many commands (measured on espeak-ng
        # voices, 33 commands: 25-27 right with it, 29-33 without).
        self._decoder: Any = Decoder(lm=None, samprate=RATE_HZ, bestpath=False, loglevel="FATAL")
        self._lock = threading.Lock()
        self._grammar: str | None = None

    def known_word(self, word: str) -> bool:
        return self._decoder.lookup_word(word) is not None

    def set_grammar(self, jsgf: str) -> None:
        with self._lock:
            if jsgf == self._grammar:
                return
            self._decoder.add_jsgf_string(GRAMMAR_NAME, jsgf)
            self._decoder.activate_search(GRAMMAR_NAME)
            self._grammar = jsgf

    def recognize(self, pcm: Pcm16) -> Recognition:
        if self._grammar is None:
            raise RuntimeError("set_grammar() before recognize()")
        mask = speech_mask(frame_energy_db(pcm))
        first, last = _speech_span(mask)
        speech = pcm[first * _FRAME : last * _FRAME]
        started = time.perf_counter()
        with self._lock:
            self._decoder.start_utt()
            # Streaming mode (full_utt False) on the speech span only: leading silence and whole-utterance
            # processing both made the silence model swallow short commands ("next", "drink").
            self._decoder.process_raw(speech.tobytes(), False, False)
            self._decoder.end_utt()
            hyp = self._decoder.hyp()
            segments = self._decoder.seg() or []
            words = tuple(
                (_base_word(s.word), int(s.start_frame), int(s.end_frame))
                for s in segments
                if not s.word.startswith(("<", "[", "("))
            )
        decode_s = time.perf_counter() - started
        text = hyp.hypstr.strip() if hyp is not None else ""
        words = tuple((w, a + first, b + first) for w, a, b in words)
        return Recognition(
            text=text,
            words=words,
            unexplained_speech=unexplained_speech(mask, [(a, b) for _, a, b in words]) if text else 0.0,
            audio_s=pcm.size / RATE_HZ,
            decode_s=decode_s,
        )


_FRAME = round(RATE_HZ * FRAME_S)
_LEAD_FRAMES = 5  # 50 ms before the first loud frame: the onset of a consonant
_TAIL_FRAMES = 20  # 200 ms after the last: the release of a final stop ("stop", "drink")


def _speech_span(mask: npt.NDArray[np.bool_]) -> tuple[int, int]:
    """Frames [first, last) worth decoding: the speech with a margin, or everything if none is loud."""
    loud = np.flatnonzero(mask)
    if loud.size == 0:
        return 0, mask.size + 1
    return max(0, int(loud[0]) - _LEAD_FRAMES), min(mask.size, int(loud[-1]) + 1 + _TAIL_FRAMES)


def _base_word(word: str) -> str:
    """'on(2)' is the second pronunciation of 'on'."""
    return word.split("(", 1)[0]
