"""Moonshine tiny (an open-vocabulary recogniser) on the speech bench's held-out set, its transcript
through feedd's own parser: is it better than pocketsphinx's grammar for feedd's commands?

    .venv/bin/python bench/bench_moonshine.py --models DIR --tokenizer FILE [--quick] [--verbose]
        [--join both|either]
        [--conditions clean,phone]

Moonshine's weights ship in an npm package and its tokenizer in a PyPI wheel (MIT licensed); nothing
comes from a model hub. Fetch them once (pip install onnxruntime too):

    npm pack @moonshine-ai/moonshine-js@0.1.29 && tar xzf moonshine-ai-moonshine-js-0.1.29.tgz
        # --models package/dist/model/tiny/quantized
    pip download --no-deps useful-moonshine-onnx==20251121 && unzip useful_moonshine_onnx-*.whl
        # --tokenizer moonshine_onnx/assets/tokenizer.json

The same voices, utterances, conditions and report as bench/bench_speech.py (whose figures on this
set are pocketsphinx's). Per utterance: greedy decoding (at most 6 tokens a second of audio, the end
token not taken as the first), the wake word as the first word of the transcript, the rest through
``SpeechInput.submit_transcript`` (the parser: stop words win, negations refused, feed only food);
without the wake word only a stop is taken, as SpeechInput takes a bare stop. No confidence gate:
this measures the recogniser's words, not a threshold.
"""

from __future__ import annotations

import argparse
import asyncio
import dataclasses
import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import bench_speech  # the bench's voices, conditions, hearing loop and report

from feedd.commands import Command
from feedd.inputs.audio import RATE_HZ, Pcm16
from feedd.inputs.intents import STOP_KINDS, normalise, stop_in
from feedd.inputs.recognizer import Recognition
from feedd.inputs.settings import SpeechConfig
from feedd.inputs.speech import SpeechInput
from feedd.inputs.speech_samples import (
    HELD_OUT_COMMANDS,
    HELD_OUT_TALK,
    HELD_OUT_VOICES,
    espeak_missing,
)

_START, _END = 1, 2  # Moonshine's decoder start and end tokens
_LAYERS, _HEADS, _HEAD_DIM = 6, 8, 36  # the tiny model's decoder


class Moonshine:
    """Moonshine tiny's ONNX encoder and merged decoder (with its key/value cache), greedy."""

    def __init__(self, models: Path, tokenizer: Path) -> None:
        import onnxruntime

        options = onnxruntime.SessionOptions()
        options.intra_op_num_threads = 1  # one core, as pocketsphinx has
        cpu = ["CPUExecutionProvider"]
        self.encoder = onnxruntime.InferenceSession(
            str(models / "encoder_model.onnx"), options, providers=cpu
        )
        self.decoder = onnxruntime.InferenceSession(
            str(models / "decoder_model_merged.onnx"), options, providers=cpu
        )
        spec = json.loads(tokenizer.read_text())
        self.pieces = {int(i): p for p, i in spec["model"]["vocab"].items()}
        self.special = {int(t["id"]) for t in spec["added_tokens"] if t.get("special")}

    def transcribe(self, pcm: Pcm16) -> str:
        """The transcript (greedy: the most likely token at each step)."""
        audio = (pcm.astype(np.float32) / 32768.0)[None, :]
        hidden = self.encoder.run(None, {"input_values": audio})[0]
        past = {
            f"past_key_values.{i}.{part}.{kind}": np.zeros((0, _HEADS, 1, _HEAD_DIM), np.float32)
            for i in range(_LAYERS)
            for part in ("decoder", "encoder")
            for kind in ("key", "value")
        }
        tokens = [_START]
        for step in range(max(4, int(6 * audio.shape[1] / RATE_HZ))):
            logits, *present = self.decoder.run(
                None,
                {
                    "input_ids": np.array([[tokens[-1]]], dtype=np.int64),
                    "encoder_hidden_states": hidden,
                    "use_cache_branch": np.array([step > 0]),
                    **past,
                },
            )
            last = logits[0, -1].astype(np.float64)
            if step == 0:
                last[_END] = -np.inf  # short clips often end before a word: a word first
            token = int(np.argmax(last))
            if token == _END:
                break
            tokens.append(token)
            for key, value in zip(past, present, strict=True):
                if step == 0 or "decoder" in key:  # the encoder's cache is made on the first step only
                    past[key] = value
        return self._decode(tokens[1:])

    def _decode(self, tokens: list[int]) -> str:
        out = bytearray()
        for token in tokens:
            if token in self.special:
                continue
            piece = self.pieces.get(token, "")
            if len(piece) == 6 and piece.startswith("<0x") and piece.endswith(">"):
                out.append(int(piece[3:5], 16))  # byte fallback
            else:
                out += piece.replace("\u2581", " ").encode()
        return out.decode("utf-8", "replace").strip()


@dataclass
class Outcome:
    """What bench_speech.hear_all reads of SpeechInput.hear's outcome."""

    recognition: Recognition
    command: Command | None
    pending: Command | None
    reason: str
    refusal: str


class MoonshineHearing:
    """SpeechInput's hear() with Moonshine's transcript in place of pocketsphinx's grammar search."""

    def __init__(self, model: Moonshine, speech: SpeechInput) -> None:
        self.model = model
        self.speech = speech

    async def hear(self, pcm: Pcm16, origin: str) -> Outcome:
        began = time.perf_counter()
        text = self.model.transcribe(pcm)
        recognition = Recognition(
            text=text,
            words=(),
            unexplained_speech=0.0,
            audio_s=pcm.size / RATE_HZ,
            decode_s=time.perf_counter() - began,
        )
        tokens = normalise(text)
        if tokens[:1] == [bench_speech.WAKE]:
            said = " ".join(tokens[1:])
        elif stop_in(tokens) is not None:
            said = " ".join(tokens)  # a bare stop, as SpeechInput takes one
        else:
            return Outcome(recognition, None, None, f"no wake word in {text!r}", "no_wake_word")
        outcome = await self.speech.submit_transcript(said, origin)
        return Outcome(recognition, outcome.command, outcome.pending, outcome.reason, outcome.refusal or "")

    def _clear_pending(self) -> None:
        self.speech._clear_pending()


class BothHearing:
    """pocketsphinx (SpeechInput with its gates) and Moonshine on the same audio, one rule to join them:

    - ``both``: a command only when the two agree on it (kind and arguments' object); else refused;
    - ``either``: pocketsphinx's command, or Moonshine's when pocketsphinx refused; when both give a
      command and they differ, a stop among them wins, else refused.
    """

    def __init__(self, moonshine: MoonshineHearing, sphinx: SpeechInput, rule: str) -> None:
        self.moonshine = moonshine
        self.sphinx = sphinx
        self.rule = rule

    async def hear(self, pcm: Pcm16, origin: str) -> Outcome:
        ours = await self.sphinx.hear(pcm, origin=origin)
        theirs = await self.moonshine.hear(pcm, origin)
        first = ours.command or ours.pending
        second = theirs.command or theirs.pending
        # The decode time is the two's: both run on every utterance.
        sphinx_s = ours.recognition.decode_s if ours.recognition else 0.0
        base = ours.recognition or theirs.recognition
        recognition = dataclasses.replace(base, decode_s=sphinx_s + theirs.recognition.decode_s)
        refused = Outcome(recognition, None, None, "the recognisers disagree", "disagree")
        if first is not None and second is not None and _same(first, second):
            return Outcome(recognition, first, None, ours.reason, "")
        if self.rule == "both":
            return refused
        if first is not None and second is not None:
            stops = [c for c in (first, second) if c.kind in STOP_KINDS]
            return Outcome(recognition, stops[0], None, "a stop wins", "") if stops else refused
        chosen = first or second
        if chosen is None:
            return Outcome(recognition, None, None, ours.reason, ours.refusal or "")
        return Outcome(recognition, chosen, None, "one recogniser", "")

    def _clear_pending(self) -> None:
        self.sphinx._clear_pending()
        self.moonshine._clear_pending()


def _same(a: Command, b: Command) -> bool:
    def key(c: Command) -> tuple[Any, ...]:
        return (c.kind, c.args.get("object") or c.args.get("food"), c.args.get("colour"))

    return key(a) == key(b)


async def run(models: Path, tokenizer: Path, quick: bool, verbose: bool, only: str, join: str) -> int:
    model = Moonshine(models, tokenizer)
    speech = bench_speech.new_speech(SpeechConfig(confirm_motion=False))
    hearing: Any = MoonshineHearing(model, speech)  # bench_speech.hear_all calls hear() and _clear_pending()
    if join:
        sphinx = bench_speech.new_speech(SpeechConfig(confirm_motion=False))
        sphinx.grammar()  # load the decoder before timing
        hearing = BothHearing(hearing, sphinx, join)
    voices = HELD_OUT_VOICES[::2] if quick else HELD_OUT_VOICES
    conds = bench_speech.chosen_conditions(quick, only)
    if quick and not only:
        conds = {k: conds[k] for k in ("clean", "babble 10 dB", "phone")}
    items = bench_speech.utterances(HELD_OUT_COMMANDS, HELD_OUT_TALK, everyday=True)
    started = time.perf_counter()
    heard = await bench_speech.hear_all(hearing, voices, items, conds)
    print(
        f"Moonshine tiny (quantized){' with pocketsphinx, rule ' + join if join else ''}, held-out set: "
        f"{len(voices)} voices "
        f"({', '.join(v.label for v in voices)}), {len(items)} utterances each, {len(conds)} conditions "
        f"= {len(heard)}; {time.perf_counter() - started:.0f} s"
    )
    bench_speech.report(heard, verbose)
    return 0


def main() -> int:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--models", type=Path, required=True, help="folder of the two .onnx files")
    parser.add_argument("--tokenizer", type=Path, required=True, help="Moonshine's tokenizer.json")
    parser.add_argument("--quick", action="store_true", help="fewer voices and conditions")
    parser.add_argument("--conditions", default="", help="comma-separated conditions only")
    parser.add_argument(
        "--join",
        choices=["both", "either"],
        default="",
        help="also run pocketsphinx (SpeechInput) and join the two: see BothHearing",
    )
    parser.add_argument("--verbose", action="store_true")
    options = parser.parse_args()
    missing = espeak_missing()
    if missing:
        print(f"cannot run: {missing}", file=sys.stderr)
        return 2
    return asyncio.run(
        run(
            options.models,
            options.tokenizer,
            options.quick,
            options.verbose,
            options.conditions,
            options.join,
        )
    )


if __name__ == "__main__":
    sys.exit(main())
