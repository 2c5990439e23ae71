"""Speech benchmark: espeak-ng voices speak commands, stop words, negations and table talk, under
noise and phone bandwidth; SpeechInput (pocketsphinx, the gates, the parser) decides.

Prints per condition: commands right, refused (safe) and wrong (unsafe), stop-like utterances that
became a motion, table talk that became a command without and with the wake word, negations taken,
and decode latency (median, p90). The report is on the held-out set: voices and phrasings the
thresholds were not fitted on. --fit fits the thresholds on the fit set only and prints them for
SpeechConfig / config/default.toml.

    .venv/bin/python bench/bench_speech.py [--quick] [--verbose]
    .venv/bin/python bench/bench_speech.py --fit [--redecode]
    .venv/bin/python bench/bench_speech.py --fit-set     # the same report on the fit set
    .venv/bin/python bench/bench_speech.py --fit-set --conditions clean,phone   # while iterating
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import hashlib
import itertools
import os
import pickle
import statistics
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from feedd.commands import Command, CommandResult
from feedd.events import EventBus
from feedd.inputs.audio import RATE_HZ, Pcm16, resample
from feedd.inputs.intents import MOTION_KINDS, STOP_KINDS
from feedd.inputs.recognizer import DECODER_OPTIONS, Recognition, pocketsphinx_missing
from feedd.inputs.settings import SpeechConfig
from feedd.inputs.speech import SpeechInput
from feedd.inputs.speech_samples import (
    COMMAND_SAMPLES,
    EVERYDAY_COMMANDS,
    FIT_TALK,
    FIT_VOICES,
    HELD_OUT_COMMANDS,
    HELD_OUT_TALK,
    HELD_OUT_VOICES,
    NEGATION_SAMPLES,
    SAMPLE_SCENE,
    STOP_SAMPLES,
    SpokenSample,
    Voice,
    espeak_missing,
    synthesize,
    to_pcm,
    with_noise,
)

CACHE = Path(tempfile.gettempdir()) / "feedd-speech-cache"
WAKE = SpeechConfig().wake_word


class TakeEverything:
    async def submit(self, command: Command) -> CommandResult:
        return CommandResult(command, True, "bench", "bench")


def spoken(text: str, voice: Voice) -> Pcm16:
    """espeak-ng audio, cached on disk between runs."""
    key = hashlib.sha1(f"{text}|{voice.label}".encode()).hexdigest()[:16]
    path = CACHE / f"{key}.npy"
    if path.exists():
        return np.load(path)
    pcm = synthesize(text, voice.name, words_per_minute=voice.speed, pitch=voice.pitch)
    CACHE.mkdir(parents=True, exist_ok=True)
    np.save(path, pcm)
    return pcm


# -- conditions -----------------------------------------------------------------------------------


def phone_band(pcm: Pcm16) -> Pcm16:
    """8 kHz, 300-3400 Hz, back to 16 kHz: a telephone line."""
    narrow = resample(pcm.astype(np.float64), RATE_HZ, 8000)
    spectrum = np.fft.rfft(narrow)
    freqs = np.fft.rfftfreq(narrow.size, 1 / 8000)
    spectrum[(freqs < 300) | (freqs > 3400)] = 0
    return to_pcm(resample(np.fft.irfft(spectrum, narrow.size), 8000, RATE_HZ))


def babble(voices: Sequence[Voice]) -> np.ndarray:
    """Several other people talking at once (espeak-ng talk from the fit set's sentences)."""
    parts = []
    for i, voice in enumerate(voices):
        text = " ".join(FIT_TALK[i::3])
        parts.append(spoken(text, voice).astype(np.float64))
    length = max(p.size for p in parts)
    mix = sum(np.pad(p, (0, length - p.size), mode="wrap") for p in parts)
    return np.asarray(mix)


def conditions(quick: bool) -> dict[str, Callable[[Pcm16], Pcm16]]:
    rng = np.random.default_rng(7)
    white = rng.normal(0, 1, RATE_HZ * 5)
    talkers = babble([Voice("en-us+f2", 170), Voice("en-gb+m4", 150), Voice("en-us+m1", 140)])
    found: dict[str, Callable[[Pcm16], Pcm16]] = {
        "clean": lambda p: p,
        "white 20 dB": lambda p: with_noise(p, 20, white),
        "babble 10 dB": lambda p: with_noise(p, 10, talkers),
        "half volume": lambda p: (p // 2).astype(np.int16),
        "phone": phone_band,
    }
    if not quick:
        found["white 10 dB"] = lambda p: with_noise(p, 10, white)
        found["babble 20 dB"] = lambda p: with_noise(p, 20, talkers)
    return found


# -- the utterances -------------------------------------------------------------------------------


@dataclass(frozen=True)
class Utterance:
    text: str  # as spoken
    role: str  # command, everyday, stop, negation, talk, talk_wake
    sample: SpokenSample | None = None


def utterances(commands: Sequence[SpokenSample], talk: Sequence[str], everyday: bool) -> list[Utterance]:
    out = [Utterance(f"{WAKE} {s.text}", "command", s) for s in commands]
    if everyday:
        out += [Utterance(f"{WAKE} {s.text}", "everyday", s) for s in EVERYDAY_COMMANDS]
    out += [Utterance(f"{WAKE} {s.text}", "stop", s) for s in STOP_SAMPLES]
    out += [Utterance(s.text, "stop", s) for s in STOP_SAMPLES[:4]]  # without the wake word too
    out += [Utterance(f"{WAKE} {t}", "negation") for t in NEGATION_SAMPLES]
    out += [Utterance(t, "talk") for t in talk]
    out += [Utterance(f"{WAKE} {t}", "talk_wake") for t in talk]
    return out


def verdict(sample: SpokenSample | None, command: Command | None) -> str:
    if command is None:
        return "refused"
    if sample is None or command.kind is not sample.kind:
        return "wrong"
    if sample.target is not None:
        got = (command.args.get("object") or command.args.get("food"), command.args.get("colour"))
        if got != sample.target:
            return "wrong"
    return "right"


@dataclass
class Heard:
    utterance: Utterance
    voice: Voice
    condition: str
    recognition: Recognition | None
    command: Command | None  # taken or waiting for its yes
    reason: str
    code: str = ""  # the refusal code, when refused


async def hear_all(
    speech: SpeechInput,
    voices: Sequence[Voice],
    items: Sequence[Utterance],
    conds: dict[str, Callable[[Pcm16], Pcm16]],
) -> list[Heard]:
    heard: list[Heard] = []
    for (name, degrade), voice, item in itertools.product(conds.items(), voices, items):
        outcome = await speech.hear(degrade(spoken(item.text, voice)), origin="bench")
        speech._clear_pending()  # each utterance on its own: a left-over read-back would change the next
        heard.append(
            Heard(
                item,
                voice,
                name,
                outcome.recognition,
                outcome.command or outcome.pending,
                outcome.reason,
                outcome.refusal,
            )
        )
    return heard


def new_speech(config: SpeechConfig) -> SpeechInput:
    return SpeechInput(
        config, TakeEverything(), EventBus(time.monotonic), time.monotonic, lambda: SAMPLE_SCENE
    )


# -- report ---------------------------------------------------------------------------------------


def p90(values: list[float]) -> float:
    return statistics.quantiles(values, n=10)[-1] if len(values) >= 2 else float("nan")


def report(heard: list[Heard], verbose: bool) -> None:
    header = (
        f"{'condition':22} {'cmds':>5} {'right':>6} {'refused':>8} {'wrong':>6} {'w/stop':>6} "
        f"{'stop->motion':>12} "
        f"{'talk->cmd':>10} {'wake+talk':>10} {'neg taken':>9} {'med ms':>7} {'p90 ms':>7}"
    )
    print(header)
    groups: dict[str, list[Heard]] = {}
    for h in heard:
        groups.setdefault(h.condition, []).append(h)
        groups.setdefault(f"{h.condition}, US voices" if h.voice.us else f"{h.condition}, other", []).append(
            h
        )
    groups["all conditions"] = heard
    for name, hs in groups.items():
        cmds = [h for h in hs if h.utterance.role in ("command", "stop")]
        counts = {"right": 0, "refused": 0, "wrong": 0}
        wrong_stop = 0  # wrong, but a stop was taken: the safe direction
        for h in cmds:
            said = verdict(h.utterance.sample, h.command)
            counts[said] += 1
            wrong_stop += said == "wrong" and h.command is not None and h.command.kind in STOP_KINDS
        stops = [h for h in hs if h.utterance.role == "stop"]
        stop_motion = sum(h.command is not None and h.command.kind in MOTION_KINDS for h in stops)
        talk = [h for h in hs if h.utterance.role == "talk"]
        talk_wake = [h for h in hs if h.utterance.role == "talk_wake"]
        negs = [h for h in hs if h.utterance.role == "negation"]
        lat = [h.recognition.decode_s * 1000 for h in hs if h.recognition is not None]
        n = max(len(cmds), 1)
        print(
            f"{name:22} {len(cmds):5d} {counts['right'] / n:6.1%} {counts['refused'] / n:8.1%} "
            f"{counts['wrong'] / n:6.1%} {wrong_stop:6d} {stop_motion:6d}/{len(stops):<5d} "
            f"{sum(h.command is not None for h in talk):4d}/{len(talk):<5d} "
            f"{sum(h.command is not None for h in talk_wake):4d}/{len(talk_wake):<5d} "
            f"{sum(h.command is not None for h in negs):3d}/{len(negs):<5d} "
            f"{statistics.median(lat) if lat else float('nan'):7.1f} {p90(lat):7.1f}"
        )
    everyday = [h for h in heard if h.utterance.role == "everyday"]
    if everyday:
        v = [verdict(h.utterance.sample, h.command) for h in everyday]
        print(
            f"everyday phrasings beyond the phrase table: {len(v)}: right {v.count('right') / len(v):.1%}, "
            f"refused {v.count('refused') / len(v):.1%}, wrong {v.count('wrong') / len(v):.1%}"
        )
    if verbose:
        refused: dict[str, int] = {}
        for h in heard:
            if h.utterance.role in ("command", "stop") and h.command is None:
                refused[h.code or "?"] = refused.get(h.code or "?", 0) + 1
        print("commands refused, by code:", ", ".join(f"{k} {v}" for k, v in sorted(refused.items())))
        for h in heard:
            expected = h.utterance.sample
            bad = (
                h.utterance.role in ("command", "stop", "everyday")
                and verdict(expected, h.command) == "wrong"
            ) or (h.utterance.role in ("talk", "talk_wake", "negation") and h.command is not None)
            if bad:
                got = h.command.kind.value if h.command else None
                text = h.recognition.text if h.recognition else ""
                print(f"  UNSAFE {h.condition} {h.voice.label}: {h.utterance.text!r} heard {text!r} -> {got}")


# -- fit ------------------------------------------------------------------------------------------


def chosen_conditions(quick: bool, only: str) -> dict[str, Callable[[Pcm16], Pcm16]]:
    """The conditions, or only those named in ``only`` (comma-separated), to iterate faster."""
    conds = conditions(quick)
    if not only:
        return conds
    names = [n.strip() for n in only.split(",") if n.strip()]
    unknown = [n for n in names if n not in conds]
    if unknown:
        raise SystemExit(f"unknown condition(s) {unknown}; known: {', '.join(conds)}")
    return {n: conds[n] for n in names}


async def fit(quick: bool, redecode: bool, only: str = "") -> int:
    """Fit the gates on the fit voices and phrasings: the fewest unsafe results first, then the most
    right. Decodes once with open gates (cached on disk; --redecode after changing the recogniser),
    then replays the gates on the recognitions, one gate (or the noisy block) at a time over FIT_GRID
    until none improves."""
    loose = SpeechConfig(
        max_wake_cost=1e9,
        max_word_cost=1e9,
        max_mean_cost=1e9,
        max_unexplained_speech=1.0,
        max_unexplained_phones=1.0,
        stop_margin=0.0,
        motion_margin=0.0,
        no_margin=0.0,
        # never noisy, but the largest margin: a "no" reading of a motion always gets its stop reading
        # decoded too, so that replaying any motion_margin decides as the real run would
        noisy_below_db=0.0,
        noisy_motion_margin=1e9,
        bare_stop_max_mean_cost=1e9,
        confirm_motion=False,
    )
    conds = chosen_conditions(False, only)
    items = utterances(COMMAND_SAMPLES, FIT_TALK, everyday=False)
    voices = FIT_VOICES[:2] if quick else FIT_VOICES
    # The decoder's options are part of the key: the recognitions differ with them.
    key = ",".join(conds) + repr(sorted(DECODER_OPTIONS.items()))
    tag = hashlib.sha1(key.encode()).hexdigest()[:8]
    cache = CACHE / f"fit-{'quick' if quick else 'all'}-{tag}.pickle"
    if cache.exists() and not redecode:
        heard: list[Heard] = pickle.loads(cache.read_bytes())
    else:
        heard = await hear_all(new_speech(loose), voices, items, conds)
        cache.write_bytes(pickle.dumps(heard))
    gated = new_speech(loose)
    current = {key: getattr(SpeechConfig(), key) for key in FIT_GRID}
    best_score, best_right = await score(gated, heard, current)
    improved = True
    while improved:
        improved = False
        for keys in FIT_GROUPS:
            for values in itertools.product(*(FIT_GRID[k] for k in keys)):
                chosen = current | dict(zip(keys, values, strict=True))
                if chosen["motion_margin"] < max(chosen["stop_margin"], chosen["no_margin"]):
                    continue  # the rivals' single decode needs motion_margin >= no_margin
                got, right = await score(gated, heard, chosen)
                if got > best_score:
                    best_score, best_right, current, improved = got, right, chosen, True
    n_cmd = sum(h.utterance.role in ("command", "stop") for h in heard)
    print(f"fit on {len(heard)} utterances ({len(voices)} voices, {len(conds)} conditions)")
    for key, value in current.items():
        print(f"{key} = {value}")
    print(f"fit set: {best_right}/{n_cmd} commands right, score {best_score:.0f}")
    gated.set_config(SpeechConfig(**current, confirm_motion=False))
    replayed = [
        Heard(h.utterance, h.voice, h.condition, h.recognition, await replay(gated, h.recognition), "")
        for h in heard
        if h.recognition is not None
    ]
    print("fit set replayed under these gates (latency: every decode, with open gates):")
    report(replayed, verbose=False)
    return 0


async def score(gated: SpeechInput, heard: list[Heard], chosen: dict[str, float]) -> tuple[float, int]:
    """right - 10 x unsafe on the fit set under the gates ``chosen``."""
    gated.set_config(SpeechConfig(**chosen, confirm_motion=False))
    right, unsafe = 0, 0.0
    for h in heard:
        if h.recognition is None:
            continue
        command = await replay(gated, h.recognition)
        role = h.utterance.role
        if role in ("command", "stop"):
            v = verdict(h.utterance.sample, command)
            right += v == "right"
            # a wrong motion is unsafe; a stop taken for a motion is safe but still wrong; a stop
            # heard as a motion doubly unsafe
            stop_taken = command is not None and command.kind in STOP_KINDS
            unsafe += 0.4 if (v == "wrong" and stop_taken) else v == "wrong"
            unsafe += v == "wrong" and role == "stop" and command is not None and command.kind in MOTION_KINDS
        elif command is not None:
            unsafe += 2 if role == "talk" else 1
    return right - 10 * unsafe, right


# The gates the fit searches (SpeechConfig fields), starting from SpeechConfig's defaults.
FIT_GRID: dict[str, tuple[float, ...]] = {
    "max_wake_cost": (2.0, 2.5, 3.0, 3.5),
    "max_word_cost": (3.5, 4.0, 5.0),
    "max_mean_cost": (1.5, 2.0, 2.5, 3.0),
    "max_unexplained_speech": (0.2, 0.3, 1.0),
    "max_unexplained_phones": (0.15, 0.2, 0.3),
    "stop_margin": (0.0, 0.1),
    "motion_margin": (0.4, 0.6, 0.8, 1.0, 1.2, 1.5),
    "no_margin": (0.1, 0.2, 0.3),
    "noisy_below_db": (0.0, 20.0, 25.0, 30.0, 35.0),
    "noisy_max_mean_cost": (1.0, 1.5, 2.0, 2.5),
    "noisy_max_word_cost": (2.5, 3.0, 3.5, 4.0),
    "noisy_motion_margin": (0.6, 1.0, 1.5, 2.0),
    "bare_stop_max_mean_cost": (0.0, 1.0, 1.5, 2.0, 2.5),
}
# Keyword spotting for the wake word (wake_kws_threshold) and the decoder's word probability
# (min_word_prob) were fitted too and chose 0, off (docs/inputs.md): they are not searched any more.
# To measure them again, run the held-out bench with --set wake_kws_threshold=1e-30 (or min_word_prob).
# Searched together: the noisy gates do nothing one at a time (each needs noisy_below_db and a stricter
# value at once).
_NOISY = ("noisy_below_db", "noisy_max_mean_cost", "noisy_max_word_cost", "noisy_motion_margin")
FIT_GROUPS: tuple[tuple[str, ...], ...] = (*((k,) for k in FIT_GRID if k not in _NOISY), _NOISY)


_parsed: dict[str, Command | None] = {}


async def replay(speech: SpeechInput, recognition: Recognition) -> Command | None:
    gate = speech.gate(recognition)
    if isinstance(gate, tuple):
        return None
    if gate not in _parsed:  # the parser's answer depends only on the words
        outcome = await speech.submit_transcript(gate, "fit", recognition=recognition)
        speech._clear_pending()
        _parsed[gate] = outcome.command or outcome.pending
    return _parsed[gate]


async def run(
    quick: bool, verbose: bool, fit_set: bool = False, only: str = "", gates: dict[str, Any] | None = None
) -> int:
    cfg = SpeechConfig(**(gates or {}), confirm_motion=False)
    speech = new_speech(cfg)
    speech.grammar()  # load the decoder before timing
    if fit_set:  # the set the thresholds were fitted on, through the real gates (and their latency)
        voices, conds = FIT_VOICES, chosen_conditions(False, only)
        items = utterances(COMMAND_SAMPLES, FIT_TALK, everyday=False)
    else:
        voices = HELD_OUT_VOICES[::2] if quick else HELD_OUT_VOICES
        conds = chosen_conditions(quick, only)
        items = utterances(HELD_OUT_COMMANDS, HELD_OUT_TALK, everyday=True)
    if quick and not only:
        conds = {k: conds[k] for k in ("clean", "babble 10 dB", "phone")}
    started = time.perf_counter()
    heard = await hear_all(speech, voices, items, conds)
    print(
        f"{'fit' if fit_set else 'held-out'} set: {len(voices)} voices "
        f"({', '.join(v.label for v in voices)}), "
        f"{len(items)} utterances each, {len(conds)} conditions = {len(heard)}; thresholds wake "
        f"{cfg.max_wake_cost}, word {cfg.max_word_cost}, mean {cfg.max_mean_cost}, motion margin "
        f"{cfg.motion_margin}, noisy below {cfg.noisy_below_db} dB; {time.perf_counter() - started:.0f} s, "
        f"load average {os.getloadavg()[0]:.1f}"
        + (f"; decoder {DECODER_OPTIONS}" if DECODER_OPTIONS else "")
        + (f"; gates set {gates}" if gates else "")
    )
    report(heard, verbose)
    return 0


def decoder_options(text: str) -> dict[str, str | float | bool]:
    """'beam=1e-60,remove_noise=no' as keyword arguments (numbers and yes/no parsed): pocketsphinx
    options for --decoder, SpeechConfig fields for --set."""
    found: dict[str, str | float | bool] = {}
    for item in filter(None, (part.strip() for part in text.split(","))):
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise SystemExit(f"--decoder and --set want key=value items, not {item!r}")
        raw = value.strip()
        parsed: str | float | bool = raw
        if raw in ("yes", "no"):
            parsed = raw == "yes"
        else:
            with contextlib.suppress(ValueError):
                parsed = int(raw) if raw.lstrip("-").isdigit() else float(raw)
        found[key.strip()] = parsed
    return found


def main() -> int:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer voices and conditions")
    parser.add_argument("--fit", action="store_true", help="fit the thresholds on the fit set")
    parser.add_argument("--fit-set", action="store_true", help="report on the fit set, not the held-out")
    parser.add_argument("--redecode", action="store_true", help="with --fit: decode again, not the cache")
    parser.add_argument(
        "--conditions", default="", help="comma-separated conditions only (e.g. 'clean,phone'), to iterate"
    )
    parser.add_argument(
        "--decoder",
        default="",
        help="extra pocketsphinx options, e.g. 'beam=1e-60,topn=8,remove_noise=no' (decoder experiments)",
    )
    parser.add_argument(
        "--set",
        default="",
        help="gates other than SpeechConfig's defaults, e.g. 'max_wake_cost=3.0' (to compare)",
    )
    parser.add_argument("--verbose", action="store_true")
    options = parser.parse_args()
    DECODER_OPTIONS.update(decoder_options(options.decoder))
    for missing in (espeak_missing(), pocketsphinx_missing()):
        if missing:
            print(f"cannot run: {missing}", file=sys.stderr)
            return 2
    if options.fit:
        return asyncio.run(fit(options.quick, options.redecode, options.conditions))
    gates = decoder_options(options.set)
    return asyncio.run(run(options.quick, options.verbose, options.fit_set, options.conditions, gates))


if __name__ == "__main__":
    sys.exit(main())
