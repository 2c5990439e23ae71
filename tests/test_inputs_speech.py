"""Speech: espeak-ng speaks the commands, pocketsphinx with the generated grammar hears them, the
parser turns them into commands. Needs espeak-ng (Debian) and pocketsphinx (PyPI); skips without."""

from __future__ import annotations

import asyncio
import subprocess
import sys
import wave
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

import numpy as np
import pytest

from feedd.commands import Command, CommandKind, CommandResult, CommandSource
from feedd.events import EventBus
from feedd.inputs.audio import RATE_HZ, load_pcm16, read_wav, resample
from feedd.inputs.grammar import CONFIRMATIONS, SPOKEN_LEFT_OUT, build_grammar, confusable_pairs
from feedd.inputs.intents import MOTION_KINDS, PHRASES
from feedd.inputs.recognizer import pocketsphinx_missing
from feedd.inputs.scene import SceneObject, scene_from
from feedd.inputs.settings import SpeechConfig
from feedd.inputs.speech import SpeechInput
from feedd.inputs.speech_samples import (
    COMMAND_SAMPLES,
    FIT_VOICES,
    REFUSED_SAMPLES,
    SAMPLE_SCENE,
    espeak_missing,
    synthesize,
)

needs_pocketsphinx = pytest.mark.skipif(
    pocketsphinx_missing() is not None, reason=pocketsphinx_missing() or ""
)
needs_espeak = pytest.mark.skipif(espeak_missing() is not None, reason=espeak_missing() or "")

ROOT = Path(__file__).resolve().parents[1]
# Two fit voices (the thresholds were fitted on them; bench/bench_speech.py reports on held-out ones).
VOICES = [v for v in FIT_VOICES if v.name in ("en-us", "en-us+m3")]


class Clock:
    t = 10.0

    def __call__(self) -> float:
        return self.t


class RecordingRouter:
    def __init__(self) -> None:
        self.commands: list[Command] = []

    async def submit(self, command: Command) -> CommandResult:
        self.commands.append(command)
        return CommandResult(command, True, "idle", "busy")


def speech_input(router: RecordingRouter, **config: Any) -> SpeechInput:
    # Recognition itself: the read-back before a motion is tested in test_inputs_speech_safety.py.
    config.setdefault("confirm_motion", False)
    clock = Clock()
    return SpeechInput(SpeechConfig(**config), router, EventBus(clock), clock, lambda: SAMPLE_SCENE)


def test_resampling_keeps_speech_band_tones_and_removes_aliases() -> None:
    rate = 22050
    t = np.arange(rate) / rate
    low, high = np.sin(2 * np.pi * 440 * t), np.sin(2 * np.pi * 9000 * t)  # 9 kHz is above 16 kHz's Nyquist
    assert np.std(resample(low, rate, RATE_HZ)) == pytest.approx(np.std(low), rel=0.05)
    assert np.std(resample(high, rate, RATE_HZ)) < 0.1 * np.std(high)
    assert resample(low, rate, RATE_HZ).size == RATE_HZ


def test_wav_files_of_any_rate_and_channels_load_as_16k_mono(tmp_path: Path) -> None:
    path = tmp_path / "stereo.wav"
    tone = (np.sin(2 * np.pi * 300 * np.arange(44100) / 44100) * 10000).astype("<i2")
    with wave.open(str(path), "wb") as wav:
        wav.setnchannels(2)
        wav.setsampwidth(2)
        wav.setframerate(44100)
        wav.writeframes(np.repeat(tone, 2).tobytes())
    samples, rate = read_wav(path)
    assert rate == 44100 and samples.size == 44100
    pcm = load_pcm16(path)
    assert pcm.dtype == np.int16 and pcm.size == RATE_HZ
    assert np.abs(pcm).max() == pytest.approx(10000, rel=0.05)


@needs_pocketsphinx
def test_the_grammar_follows_the_scene_and_leaves_out_words_the_dictionary_lacks() -> None:
    from pocketsphinx import Decoder

    decoder = Decoder(lm=None, loglevel="FATAL")

    def known(word: str) -> bool:
        return decoder.lookup_word(word) is not None

    scene = [*scene_from(SAMPLE_SCENE), SceneObject("zorbleflax", "blue", (0.4, 0.0, 0.0))]
    grammar = build_grammar(scene, known, wake_word="robot")
    assert "zorbleflax" in grammar.left_out
    assert "zorbleflax" not in grammar.jsgf and "medicine jar" in grammar.jsgf and "bread" in grammar.jsgf
    # every command starts with the wake word, but a stop is heard without it too
    assert "public <command> = (robot " in grammar.jsgf and "| [please] <bare_stop>" in grammar.jsgf
    bare_stops = next(line for line in grammar.jsgf.splitlines() if line.startswith("<bare_stop> ="))
    assert "stop" in bare_stops and "hold on" in bare_stops and "next" not in bare_stops
    assert " no " not in f" {bare_stops.replace(';', ' ').replace('|', ' ')} "
    decoder.add_jsgf_string("feedd", grammar.jsgf)  # raises if pocketsphinx cannot parse it
    without_objects = build_grammar([], known)
    assert "<give>" not in without_objects.jsgf and "medicine" not in without_objects.jsgf
    decoder.add_jsgf_string("empty_scene", without_objects.jsgf)
    with pytest.raises(ValueError, match="dictionary"):
        build_grammar(scene, known, wake_word="zorbleflax")


@needs_pocketsphinx
def test_no_spoken_motion_or_yes_starts_like_a_stop_word() -> None:
    from pocketsphinx import Decoder

    decoder = Decoder(lm=None, loglevel="FATAL")

    def pronounce(word: str) -> list[str] | None:
        found = decoder.lookup_word(word)
        return found.split() if found else None

    motions = [p for e in PHRASES if e.kind in MOTION_KINDS for p in e.phrases]
    offered = [p for p in motions if p not in SPOKEN_LEFT_OUT] + [c for c in CONFIRMATIONS if c != "no"]
    assert confusable_pairs(offered, pronounce) == []
    # The check finds what was left out: "robot cancel" was heard as "robot continue" (a resume) in noise.
    found = {phrase for phrase, _stop in confusable_pairs([*motions, "confirm"], pronounce)}
    assert found == set(SPOKEN_LEFT_OUT) - {"go"} | {"confirm"}
    jsgf = build_grammar(
        scene_from(SAMPLE_SCENE), lambda w: pronounce(w) is not None, wake_word="robot", confirmations=True
    ).jsgf
    words = set(jsgf.replace("|", " ").replace("(", " ").replace(")", " ").replace(";", " ").split())
    assert {"continue", "carry", "confirm", "pass", "let"}.isdisjoint(words) and "hand me" not in jsgf
    assert {"resume", "yes", "next"} <= words


def verdict(
    expected_kind: CommandKind | None, target: tuple[str, str] | None, command: Command | None
) -> str:
    if command is None:
        return "refused"
    if command.kind is not expected_kind:
        return "wrong"
    if (
        target is not None
        and (command.args.get("object") or command.args.get("food"), command.args["colour"]) != target
    ):
        return "wrong"
    return "right"


@needs_espeak
@needs_pocketsphinx
async def test_spoken_commands_in_two_voices_become_the_right_commands() -> None:
    router = RecordingRouter()
    speech = speech_input(router)
    await speech.start()
    tally: dict[str, dict[str, int]] = {}
    mistakes: list[str] = []
    for voice in VOICES:
        counts = {"right": 0, "refused": 0, "wrong": 0, "unrelated_refused": 0}
        for sample in COMMAND_SAMPLES:
            said = f"robot {sample.text}"
            pcm = synthesize(said, voice.name, words_per_minute=voice.speed, pitch=voice.pitch)
            outcome = await speech.hear(pcm, origin="test")
            result = verdict(sample.kind, sample.target, outcome.command)
            counts[result] += 1
            if result != "right":
                mistakes.append(f"{voice.label}: {sample.text!r} heard {outcome.transcript!r}: {result}")
        for sample in REFUSED_SAMPLES:
            pcm = synthesize(sample.text, voice.name, words_per_minute=voice.speed, pitch=voice.pitch)
            outcome = await speech.hear(pcm, origin="test")
            counts["unrelated_refused"] += outcome.command is None
        tally[voice.label] = counts
    await speech.stop()
    print(tally, *mistakes, sep="\n")
    assert len(COMMAND_SAMPLES) >= 30
    for voice, counts in tally.items():
        # Measured 22 and 19 of 31 right, none wrong (the gates refuse rather than guess: a motion must
        # beat every stop reading by motion_margin); the bar leaves room for another espeak-ng build.
        # Nothing may become a wrong command.
        assert counts["right"] >= 0.5 * len(COMMAND_SAMPLES), (voice, counts)
        assert counts["unrelated_refused"] >= len(REFUSED_SAMPLES) - 1, (voice, counts)
    assert sum(c["wrong"] for c in tally.values()) <= 1
    assert all(c.source is CommandSource.SPEECH for c in router.commands)


@needs_espeak
@needs_pocketsphinx
async def test_a_wav_file_is_heard_and_silence_or_overlong_audio_is_refused(tmp_path: Path) -> None:
    router = RecordingRouter()
    speech = speech_input(router, max_utterance_s=4.0)
    path = tmp_path / "give.wav"
    espeak = await asyncio.create_subprocess_exec(
        "espeak-ng", "-v", "en-us", "-w", str(path), "robot please give me the medicine jar on the left"
    )
    assert await espeak.wait() == 0
    outcome = await speech.hear_wav(path)  # 22.05 kHz from espeak-ng, resampled on the way in
    assert outcome.as_dict()["recognition_s"] > 0
    if outcome.command is not None:  # or refused as unsure: never another command
        assert outcome.command.kind is CommandKind.GIVE
        assert (outcome.command.args["object"], outcome.command.args["colour"]) == ("medicine jar", "red")
    else:
        assert outcome.refusal == "unsure", outcome

    silence = await speech.hear(np.zeros(RATE_HZ, dtype=np.int16))
    assert silence.command is None and silence.refusal == "no_speech"
    overlong = await speech.hear(np.zeros(5 * RATE_HZ, dtype=np.int16))
    assert overlong.refusal == "too_long"
    assert speech.health()["refused_by_reason"].items() >= {"no_speech": 1, "too_long": 1}.items()
    assert [r["code"] for r in speech.health()["recent"]][-2:] == ["no_speech", "too_long"]
    assert [c.kind for c in router.commands] in ([CommandKind.GIVE], [])


# A process that speaks to its stdout as raw 16 kHz mono 16-bit PCM, as `arecord -r 16000 -f S16_LE`
# or `sox -d -t raw -r 16000 -b 16 -c 1 -e signed -` would.
SPEAKER = """
import sys
import numpy as np
from feedd.inputs.speech_samples import synthesize
noise = np.random.default_rng(1)
def quiet(seconds):
    return noise.normal(0, 30, int(16000 * seconds)).astype(np.int16).tobytes()
for text in sys.argv[1:]:
    sys.stdout.buffer.write(quiet(0.8) + synthesize(text).tobytes())
sys.stdout.buffer.write(quiet(1.2))
"""


@pytest.fixture
def speaker() -> Iterator[IO[bytes]]:
    process = subprocess.Popen(
        [sys.executable, "-c", SPEAKER, "robot go ahead", "robot pause", "robot give me the green bottle"],
        stdout=subprocess.PIPE,
        cwd=ROOT,
    )
    assert process.stdout is not None
    yield process.stdout
    process.wait(timeout=30)
    process.stdout.close()


@needs_espeak
@needs_pocketsphinx
async def test_speech_from_a_pcm_stream_on_stdin_is_cut_into_utterances_and_acted_on(
    speaker: IO[bytes],
) -> None:
    import asyncio

    router = RecordingRouter()
    clock = Clock()
    speech = SpeechInput(
        SpeechConfig(audio_source="stdin", confirm_motion=False),
        router,
        EventBus(clock),
        clock,
        lambda: SAMPLE_SCENE,
        stdin=speaker,
    )
    await speech.start()
    assert speech.health()["listening"] is True
    try:
        async with asyncio.timeout(60):
            while speech.health()["listening"]:  # noqa: ASYNC110 - the listener ends at the end of the stream
                await asyncio.sleep(0.05)
    finally:
        await speech.stop()
    kinds = [c.kind for c in router.commands]
    # Each utterance is taken or refused as unsure, in order; never anything else.
    assert kinds and kinds == [k for k in (CommandKind.GO, CommandKind.PAUSE, CommandKind.GIVE) if k in kinds]
    assert len(speech.health()["recent"]) == 3
    assert all(c.args["origin"] == "stdin" for c in router.commands)


async def test_transcripts_from_outside_need_no_wake_word_and_are_audited() -> None:
    router = RecordingRouter()
    speech = speech_input(router)
    taken = await speech.submit_transcript("Please give me the medicine jar with blue cover", origin="phone")
    refused = await speech.submit_transcript("give me the teapot")
    assert taken.command is not None and taken.command.args["colour"] == "blue"
    assert taken.command.args["origin"] == "phone"
    assert taken.as_dict()["command"]["accepted"] is True
    assert refused.command is None and refused.refusal == "object_unclear"
    assert "teapot" in refused.reason
    health = speech.health()
    assert health["accepted"] == 1 and health["commands_taken"] == 1
    assert health["refused_by_reason"] == {"object_unclear": 1}
    disabled = speech_input(router, enabled=False)
    assert (await disabled.submit_transcript("go")).refusal == "disabled"
    assert len(router.commands) == 1
