"""Speech benchmark: espeak-ng speaks the sample commands in several voices, pocketsphinx with the
generated grammar recognises them, the parser turns them into commands.

Prints, per voice, the command accuracy (right command and right object), how many were refused
(safe), how many became a wrong command (unsafe), and the median and 90th percentile recognition
latency per utterance.

    .venv/bin/python bench/bench_speech.py [--voices en-us,en-gb] [--verbose]
"""

from __future__ import annotations

import argparse
import asyncio
import statistics
import sys
import time
from typing import Any

from feedd.commands import Command, CommandResult
from feedd.events import EventBus
from feedd.inputs.recognizer import pocketsphinx_missing
from feedd.inputs.settings import SpeechConfig
from feedd.inputs.speech import SpeechInput
from feedd.inputs.speech_samples import (
    COMMAND_SAMPLES,
    REFUSED_SAMPLES,
    SAMPLE_SCENE,
    VOICES,
    SpokenSample,
    espeak_missing,
    synthesize,
)


class TakeEverything:
    async def submit(self, command: Command) -> CommandResult:
        return CommandResult(command, True, "bench", "bench")


def verdict(sample: SpokenSample, command: Command | None) -> str:
    if command is None:
        return "refused"
    if sample.kind is None or command.kind is not sample.kind:
        return "wrong"
    if sample.target is not None:
        got = (command.args.get("object") or command.args.get("food"), command.args.get("colour"))
        if got != sample.target:
            return "wrong"
    return "right"


async def run(voices: list[str], verbose: bool, wake_word: str) -> int:
    config = SpeechConfig(wake_word=wake_word)
    speech = SpeechInput(
        config, TakeEverything(), EventBus(time.monotonic), time.monotonic, lambda: SAMPLE_SCENE
    )
    await speech.start()
    prefix = f"{wake_word} " if wake_word else ""
    n_commands, n_unrelated = len(COMMAND_SAMPLES), len(REFUSED_SAMPLES)
    print(f"wake word {wake_word!r}; per voice {n_commands} commands, {n_unrelated} unrelated")
    speech.grammar()  # load the decoder before timing
    all_latencies: list[float] = []
    columns = ("right", "refused", "wrong", "accuracy", "unrelated refused", "median ms", "p90 ms")
    print(f"{'voice':10} " + " ".join(f"{c:>8}" for c in columns))
    for voice in voices:
        counts: dict[str, Any] = {"right": 0, "refused": 0, "wrong": 0}
        latencies: list[float] = []
        for sample in COMMAND_SAMPLES:
            outcome = await speech.hear(synthesize(prefix + sample.text, voice), origin="bench")
            if outcome.recognition is not None:
                latencies.append(outcome.recognition.decode_s)
            result = verdict(sample, outcome.command)
            counts[result] += 1
            if verbose and result != "right":
                print(f"  {voice}: {sample.text!r} heard {outcome.transcript!r} -> {result} {outcome.reason}")
        negatives_refused = 0
        for sample in REFUSED_SAMPLES:
            outcome = await speech.hear(synthesize(sample.text, voice), origin="bench")
            negatives_refused += outcome.command is None
            if verbose and outcome.command is not None:
                became = outcome.command.kind.value
                print(f"  {voice}: {sample.text!r} heard {outcome.transcript!r} -> became {became}")
        all_latencies += latencies
        accuracy = counts["right"] / len(COMMAND_SAMPLES)
        p90 = statistics.quantiles(latencies, n=10)[-1] if len(latencies) >= 2 else float("nan")
        median_ms = statistics.median(latencies) * 1000
        unrelated = f"{negatives_refused}/{len(REFUSED_SAMPLES)}"
        print(
            f"{voice:10} {counts['right']:8d} {counts['refused']:8d} {counts['wrong']:8d} {accuracy:8.1%} "
            f"{unrelated:>17} {median_ms:8.1f} {p90 * 1000:8.1f}"
        )
    median_all = statistics.median(all_latencies) * 1000
    print(f"all voices: {len(all_latencies)} utterances, median recognition latency {median_all:.1f} ms")
    await speech.stop()
    return 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--voices", default=",".join(VOICES))
    parser.add_argument("--verbose", action="store_true")
    parser.add_argument("--wake-word", default=SpeechConfig().wake_word, help="'' for none")
    options = parser.parse_args()
    for missing in (espeak_missing(), pocketsphinx_missing()):
        if missing:
            print(f"cannot run: {missing}", file=sys.stderr)
            return 2
    return asyncio.run(run(options.voices.split(","), options.verbose, options.wake_word))


if __name__ == "__main__":
    sys.exit(main())
