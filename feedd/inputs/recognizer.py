"""Offline speech recognition with pocketsphinx and a command grammar (optional dependency).

A grammar makes pocketsphinx force every sound into some command ("hello there" came out as "robot
bigger"). So the same audio is also decoded by a phone loop, which fits any speech, and each
recognised word is scored by how much worse the grammar's acoustic score is than the phone loop's on
the same frames, per frame ("cost": about 0-2.5 for a word really said, 3-10 for talk forced into a
word). The phone loop also says which frames hold speech the words leave unexplained. A recognition
of a motion command that passes the other gates is decoded again against its rivals, the stop words
and "no": the speech adapter lets the stop win or refuses the motion when either fits nearly as well
(SpeechConfig, fitted by bench/bench_speech.py --fit). Each slower decode runs only where it can
still change the answer: the phone loop not when the loud frames already refuse the words, the rivals
not for a stop or a refusal.
Keyword spotting for the wake word (SpeechConfig.wake_kws_threshold) can be asked for too; it is
off, as measured (docs/inputs.md).
The decoder is not thread-safe: one lock serialises it, and callers run it off the event loop.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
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


STOP_SEARCH = "feedd_stops"
RIVALS_SEARCH = "feedd_rivals"  # the stop words and "no"
PHONE_SEARCH = "feedd_phones"
WAKE_SEARCH = "feedd_wake"  # + the threshold: one keyword-spotting search per threshold
# Keyword spotting looks for the wake word in this much of the speech only: it must come first.
WAKE_SPOT_S = 1.2
_NO_COST = 0.0
# Words of the grammar that do not change which command or object is meant (Recognition.worst_cost).
FUNCTION_WORDS = frozenset({"the", "a", "me", "my", "i", "to", "with", "some", "please"})
# Extra pocketsphinx options, for the benchmark's decoder experiments (bench_speech.py --decoder).
# pocketsphinx's own beams and topn stay: wider ones (beam, pbeam 1e-60, wbeam 1e-40, topn 8) raised
# the commands right on the fit voices only with looser gates, and those let talk after the wake word
# through on the held-out voices (docs/inputs.md).
DECODER_OPTIONS: dict[str, Any] = {}


@dataclass(frozen=True)
class Recognition:
    text: str  # "" when nothing in the grammar was heard
    words: tuple[tuple[str, int, int], ...]  # word, start frame, end frame (10 ms frames)
    unexplained_speech: float  # share of speech frames outside the words
    audio_s: float
    decode_s: float  # wall time of all decodes (for the benchmark and the log)
    word_costs: tuple[float, ...] = ()  # per word: grammar minus phone-loop acoustic cost, per frame
    total_cost: float = _NO_COST  # -log acoustic score of the whole hypothesis (silences included)
    frames: int = 0
    stop_text: str = ""  # the stop grammar's reading, when it was asked for
    stop_margin: float = float("inf")  # its per-frame cost above the hypothesis (small: nearly as good)
    no_margin: float = float("inf")  # the same for a reading as "no"
    # Share of the frames the phone loop heard as speech (not silence) that no grammar word covers: the
    # energy mask behind unexplained_speech sees no speech at all under babble; the phone loop still does.
    unexplained_phones: float = 0.0
    # Loud frames above the quiet ones (95th minus 10th percentile of frame energy, dB): in noise the
    # gates are stricter (SpeechConfig.noisy_below_db).
    snr_db: float = 99.0
    decodes: int = 0  # searches run: 1 (nothing heard), 2 (grammar, phone loop), 4 (and stop, no)
    # Per word: pocketsphinx's own segment probability in the grammar search (0-1).
    word_probs: tuple[float, ...] = ()
    # The keyword-spotting thresholds (of those asked for) at which the wake word was found at the
    # start of the speech; None: not searched.
    wake_spotted: tuple[float, ...] | None = None

    @property
    def worst_cost(self) -> float:
        """The worst cost of a word that carries the command. Short function words ("the", "a", "me",
        "I") are coarticulated into their neighbours and often cost 3-4.5 in commands heard right, and
        which of them was heard changes no command; the mean cost still counts them."""
        content = [
            c for c, (w, _, _) in zip(self.word_costs, self.words, strict=False) if w not in FUNCTION_WORDS
        ]
        return max(content or self.word_costs, default=float("inf"))

    @property
    def worst_prob(self) -> float:
        """The lowest segment probability of a word that carries the command (as worst_cost)."""
        content = [
            p for p, (w, _, _) in zip(self.word_probs, self.words, strict=False) if w not in FUNCTION_WORDS
        ]
        return min(content or self.word_probs, default=1.0)

    def mean_cost(self, skip: int = 0) -> float:
        """Frame-weighted mean word cost, leaving out the first ``skip`` words (the wake word). Talk
        forced into a command has several poor words; a command heard right at most one."""
        spans = [(c, b - a + 1) for c, (_, a, b) in zip(self.word_costs, self.words, strict=False)][skip:]
        frames = sum(n for _, n in spans)
        return sum(c * n for c, n in spans) / frames if frames else 0.0

    @property
    def confidence(self) -> float:
        """0-1 for people: 1 when the worst word fits as well as free phones, 0.5 at a cost of 2."""
        worst = self.worst_cost
        return 0.0 if worst == float("inf") else round(1.0 / (1.0 + max(worst, 0.0) / 2.0), 3)

    def as_dict(self) -> dict[str, object]:
        return {
            "text": self.text,
            "words": [w for w, _, _ in self.words],
            "word_costs": [round(c, 2) for c in self.word_costs],
            "confidence": self.confidence,
            "mean_cost": round(self.mean_cost(), 2),
            "stop_text": self.stop_text,
            "stop_margin": None if self.stop_margin == float("inf") else round(self.stop_margin, 3),
            "no_margin": None if self.no_margin == float("inf") else round(self.no_margin, 3),
            "unexplained_speech": round(self.unexplained_speech, 3),
            "unexplained_phones": round(self.unexplained_phones, 3),
            "snr_db": round(self.snr_db, 1),
            "word_probs": [round(p, 3) for p in self.word_probs],
            "wake_spotted": None if self.wake_spotted is None else list(self.wake_spotted),
            "audio_s": round(self.audio_s, 3),
            "decode_ms": round(self.decode_s * 1000, 1),
        }


class PocketSphinxRecognizer:
    def __init__(self) -> None:
        from pocketsphinx import Decoder, get_model_path

        # bestpath off: the lattice rescoring lost the last word of many commands (measured on espeak-ng
        # voices, 33 commands: 25-27 right with it, 29-33 without).
        # compallsen: every senone is scored in every frame. The segment scores are relative to the best
        # senone scored in the frame; without it that best differs between searches (the grammar scores
        # few senones, the phone loop all), and a cost compared across searches meant little: a stop
        # reading "fitted better" than 23 of 132 commands heard right (fit voices, clean), 2 with it.
        self._decoder: Any = Decoder(
            lm=None,
            samprate=RATE_HZ,
            bestpath=False,
            compallsen=True,
            loglevel="FATAL",
            **DECODER_OPTIONS,
        )
        self._lock = threading.Lock()
        self._grammar: str | None = None
        self._stops: str | None = None
        self._rivals: str | None = None
        self._wake_spotting: tuple[str, tuple[float, ...]] = ("", ())
        model = Path(get_model_path())
        # The phone loop: any sequence of phones, with the phone bigram that ships with pocketsphinx.
        self._decoder.add_allphone_file(PHONE_SEARCH, str(model / "en-us-phone.lm.bin"))

    def known_word(self, word: str) -> bool:
        return self._decoder.lookup_word(word) is not None

    def set_grammar(self, jsgf: str, stops_jsgf: str | None = None, rivals_jsgf: str | None = None) -> None:
        with self._lock:
            if jsgf != self._grammar:
                self._decoder.add_jsgf_string(GRAMMAR_NAME, jsgf)
                self._grammar = jsgf
            if stops_jsgf is not None and stops_jsgf != self._stops:
                self._decoder.add_jsgf_string(STOP_SEARCH, stops_jsgf)
                self._stops = stops_jsgf
            if rivals_jsgf is not None and rivals_jsgf != self._rivals:
                self._decoder.add_jsgf_string(RIVALS_SEARCH, rivals_jsgf)
                self._rivals = rivals_jsgf

    def set_wake_spotting(self, wake_word: str, thresholds: tuple[float, ...]) -> None:
        """Keyword spotting for ``wake_word`` at each threshold (one search each: pocketsphinx reads
        the threshold when it builds the search); () turns it off."""
        word = wake_word.strip().lower()
        wanted = (word, tuple(sorted(set(thresholds))) if word else ())
        with self._lock:
            if wanted == self._wake_spotting:
                return
            for threshold in wanted[1]:
                self._decoder.config["kws_threshold"] = threshold
                self._decoder.add_keyphrase(f"{WAKE_SEARCH}_{threshold:g}", word)
            self._wake_spotting = wanted

    def recognize(
        self,
        pcm: Pcm16,
        *,
        worth_scoring: Callable[[Recognition], bool] | None = None,
        compete_with_stops: Callable[[Recognition], bool] | None = None,
        stop_reading_below: float = float("inf"),
    ) -> Recognition:
        """Decode with the grammar and score each word against the phone loop, unless
        ``worth_scoring(recognition)`` says the words already fail (the loud frames they leave out).
        When ``compete_with_stops(recognition)`` is true (a motion command the other gates pass), also
        decode against the rivals of a motion: the stop words and "no". The slow checks run only where
        they decide.

        One decode of the rivals gives the better of the two readings and its margin m; the other's is
        at least m. A stop best: stop_margin = m and no_margin = m (a lower bound: it can only refuse
        more, and decides as the true margin would while SpeechConfig.motion_margin >= no_margin).
        "no" best: no_margin = m, and the stop reading is decoded on its own only when
        m < ``stop_reading_below`` (else it cannot decide)."""
        if self._grammar is None:
            raise RuntimeError("set_grammar() before recognize()")
        energy = frame_energy_db(pcm)
        mask = speech_mask(energy)
        snr_db = float(np.percentile(energy, 95) - np.percentile(energy, 10)) if energy.size else 0.0
        first, last = _speech_span(mask)
        # Streaming mode (full_utt False) on the speech span only: leading silence and whole-utterance
        # processing both made the silence model swallow short commands ("next", "drink").
        speech = pcm[first * _FRAME : last * _FRAME].tobytes()
        started = time.perf_counter()
        with self._lock:
            text, segments, probs = self._decode(GRAMMAR_NAME, speech)
            decodes = 1
            words = tuple((_base_word(w), a + first, b + first) for w, a, b, _ in segments if _is_word(w))
            heard = Recognition(
                word_probs=tuple(p for (w, _, _, _), p in zip(segments, probs, strict=True) if _is_word(w)),
                text=text,
                words=words,
                unexplained_speech=unexplained_speech(mask, [(a, b) for _, a, b in words]) if text else 0.0,
                audio_s=pcm.size / RATE_HZ,
                decode_s=0.0,
                total_cost=sum(s[3] for s in segments),
                frames=len(speech) // (2 * _FRAME),
                snr_db=snr_db,
            )
            wake, levels = self._wake_spotting
            if levels and words and words[0][0] == wake:
                # Only the start of the speech: the wake word comes first, and a short search is cheap.
                start = speech[: round(WAKE_SPOT_S * RATE_HZ) * 2]
                spotted = []
                for threshold in levels:
                    found, _, _ = self._decode(f"{WAKE_SEARCH}_{threshold:g}", start)
                    decodes += 1
                    if wake in found.split():
                        spotted.append(threshold)
                heard = replace(heard, wake_spotted=tuple(spotted))
            if text and (worth_scoring is None or worth_scoring(heard)):
                _, phones, _ = self._decode(PHONE_SEARCH, speech)
                decodes += 1
                heard = replace(
                    heard,
                    word_costs=tuple(
                        (cost - _overlap_cost(phones, a, b)) / (b - a + 1)
                        for word, a, b, cost in segments
                        if _is_word(word)
                    ),
                    unexplained_phones=_uncovered_share(
                        [(a, b) for p, a, b, _ in phones if p not in _PHONE_SILENCES],
                        [(a, b) for w, a, b, _ in segments if _is_word(w)],
                    ),
                )
            if text and heard.word_costs and compete_with_stops is not None and compete_with_stops(heard):
                frames = max(1, heard.frames)
                stop_text, stop_margin, no_margin = "", float("inf"), float("inf")
                if self._rivals:
                    rival, margin = self._margin(RIVALS_SEARCH, speech, heard.total_cost, frames)
                    decodes += 1
                    if "no" in rival.split():  # no stop phrase has the word
                        no_margin = margin
                        if margin < stop_reading_below and self._stops:
                            stop_text, stop_margin = self._margin(
                                STOP_SEARCH, speech, heard.total_cost, frames
                            )
                            decodes += 1
                    elif rival:
                        stop_text, stop_margin, no_margin = rival, margin, margin
                heard = replace(heard, stop_text=stop_text, stop_margin=stop_margin, no_margin=no_margin)
        return replace(heard, decode_s=time.perf_counter() - started, decodes=decodes)

    def _margin(self, search: str, speech: bytes, total: float, frames: int) -> tuple[str, float]:
        """Another search's reading of the speech and its per-frame cost above ``total``."""
        text, segments, _ = self._decode(search, speech)
        return text, (sum(s[3] for s in segments) - total) / frames if text else float("inf")

    def _decode(
        self, search: str, speech: bytes
    ) -> tuple[str, list[tuple[str, int, int, float]], list[float]]:
        """Text, segments (word, first frame, last frame, -log acoustic score) and each segment's
        probability of one search."""
        self._decoder.activate_search(search)
        self._decoder.start_utt()
        # The binding holds the GIL for a whole call: one call per utterance (60-250 ms) froze the
        # control loop past its watchdog. Chunks of 0.1 s give the loop the GIL between them.
        for start in range(0, len(speech), _CHUNK_BYTES):
            self._decoder.process_raw(speech[start : start + _CHUNK_BYTES], False, False)
        self._decoder.end_utt()
        hyp = self._decoder.hyp()
        found = list(self._decoder.seg() or [])
        segments = [
            (str(s.word), int(s.start_frame), int(s.end_frame), _cost(float(s.ascore))) for s in found
        ]
        return (hyp.hypstr.strip() if hyp is not None else ""), segments, [float(s.prob) for s in found]


_FRAME = round(RATE_HZ * FRAME_S)
_CHUNK_BYTES = 2 * RATE_HZ // 10  # 0.1 s of 16-bit mono audio per decoder call
_LEAD_FRAMES = 5  # 50 ms before the first loud frame: the onset of a consonant
_TAIL_FRAMES = 20  # 200 ms after the last: the release of a final stop ("stop", "drink")


def _speech_span(mask: npt.NDArray[np.bool_]) -> tuple[int, int]:
    """Frames [first, last) worth decoding: the speech with a margin, or everything if none is loud."""
    loud = np.flatnonzero(mask)
    if loud.size == 0:
        return 0, mask.size + 1
    return max(0, int(loud[0]) - _LEAD_FRAMES), min(mask.size, int(loud[-1]) + 1 + _TAIL_FRAMES)


def _cost(density: float) -> float:
    # The Python API gives the acoustic score as a density relative to the best senone of each frame;
    # its negative log is the cost. An underflow to 0 is a very bad fit.
    # In thousandths of a natural log: a word's per-frame cost is then of order 1.
    return -1000.0 * math.log(density) if density > 1e-300 else 700_000.0


_PHONE_SILENCES = frozenset({"SIL", "+NSN+", "+SPN+", "+BREATH+", "+COUGH+", "+UM+", "+UH+", "+SMACK+"})


def _uncovered_share(speech: list[tuple[int, int]], words: list[tuple[int, int]]) -> float:
    """Share of the frames in ``speech`` spans (inclusive) outside every ``words`` span."""
    end = max((b for _, b in speech + words), default=-1) + 1
    heard, covered = np.zeros(end, dtype=bool), np.zeros(end, dtype=bool)
    for a, b in speech:
        heard[a : b + 1] = True
    for a, b in words:
        covered[a : b + 1] = True
    total = int(heard.sum())
    return float((heard & ~covered).sum()) / total if total else 0.0


def _is_word(word: str) -> bool:
    return not word.startswith(("<", "[", "("))


def _overlap_cost(segments: list[tuple[str, int, int, float]], first: int, last: int) -> float:
    """The phone loop's cost over frames [first, last], sharing a phone's cost by overlapping frames."""
    total = 0.0
    for _, a, b, cost in segments:
        overlap = min(b, last) - max(a, first) + 1
        if overlap > 0 and b >= a:
            total += cost * overlap / (b - a + 1)
    return total


def _base_word(word: str) -> str:
    """'on(2)' is the second pronunciation of 'on'."""
    return word.split("(", 1)[0]
