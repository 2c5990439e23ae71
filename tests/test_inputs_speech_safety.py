"""Speech safety (issue 8): stop never becomes a motion, talk and negations are refused, feed takes
only food, and a motion waits for its yes. Unit tests on transcripts with a fake router and clock,
then regression tests on espeak-ng audio (fit voices only, never the benchmark's held-out voices),
then the confirmation flow against the real daemon. Audio tests skip without espeak-ng/pocketsphinx."""

from __future__ import annotations

import asyncio
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from feedd.commands import CommandKind
from feedd.events import Event, EventBus, EventKind
from feedd.inputs.audio import RATE_HZ
from feedd.inputs.intents import MOTION_KINDS
from feedd.inputs.recognizer import Recognition, pocketsphinx_missing
from feedd.inputs.settings import SpeechConfig
from feedd.inputs.speech import SpeechInput, competes_with_stops
from feedd.inputs.speech_samples import FIT_VOICES, espeak_missing, synthesize, with_noise
from tests.test_inputs_speech import Clock, RecordingRouter

needs_audio = pytest.mark.skipif(
    pocketsphinx_missing() is not None or espeak_missing() is not None,
    reason=pocketsphinx_missing() or espeak_missing() or "",
)

# A red cup beside food, so that "give me the red cup" has a food it could be confused with.
SCENE: tuple[dict[str, Any], ...] = (
    {"name": "cup", "colour": "red", "position": [0.40, 0.25, 0.02]},
    {"name": "bread", "colour": "brown", "position": [0.35, 0.10, 0.02]},
    {"name": "apple", "colour": "red", "position": [0.40, -0.05, 0.02]},
    {"name": "bottle", "colour": "green", "position": [0.45, -0.20, 0.02]},
)
VOICES = [v for v in FIT_VOICES if v.name in ("en-us", "en-gb")]


def make(**config: Any) -> tuple[SpeechInput, RecordingRouter, Clock, list[Event]]:
    clock, router, events = Clock(), RecordingRouter(), []
    bus = EventBus(clock)
    bus.listen(lambda e: events.append(e) if e.kind is EventKind.SPEECH else None)
    return SpeechInput(SpeechConfig(**config), router, bus, clock, lambda: SCENE), router, clock, events


# -- transcripts ------------------------------------------------------------------------------------


async def test_a_motion_waits_for_yes_and_a_no_or_a_timeout_drops_it() -> None:
    speech, router, clock, events = make()
    asked = await speech.submit_transcript("go", origin="test")
    assert asked.decision == "pending" and router.commands == []
    assert speech.health()["pending"]["command"]["command"] == "go"
    assert "yes" in speech.health()["pending"]["read_back"]
    taken = await speech.submit_transcript("yes please", origin="test")
    assert taken.decision == "confirmed" and [c.kind for c in router.commands] == [CommandKind.GO]
    assert speech.health()["pending"] is None

    await speech.submit_transcript("feed me the bread")
    dropped = await speech.submit_transcript("no")
    assert dropped.decision == "dropped" and len(router.commands) == 1

    await speech.submit_transcript("open")
    clock.t += SpeechConfig().confirm_window_s + 0.1
    late = await speech.submit_transcript("yes")
    assert late.command is None and late.refusal == "nothing_pending" and len(router.commands) == 1
    decisions = [e.data["decision"] for e in events]
    assert decisions.count("pending") == 3 and "confirmed" in decisions and decisions.count("dropped") == 2
    assert all({"heard", "confidence", "decision", "reason"} <= e.data.keys() for e in events)
    assert speech.health()["recent"][-1]["code"] == "nothing_pending"


async def test_the_second_channel_confirms_and_a_stop_replaces_the_read_back() -> None:
    speech, router, _clock, _events = make()
    await speech.submit_transcript("give me the red cup")
    taken = await speech.confirm(True, origin="dashboard")
    assert taken.command is not None and taken.command.kind is CommandKind.GIVE
    assert taken.command.args["confirmed_by"] == "dashboard"
    await speech.submit_transcript("go")
    stopped = await speech.submit_transcript("stop please")
    assert stopped.command is not None and stopped.command.kind is CommandKind.CANCEL
    assert (await speech.confirm(True, origin="dashboard")).refusal == "nothing_pending"
    assert [c.kind for c in router.commands] == [CommandKind.GIVE, CommandKind.CANCEL]


async def test_without_confirm_motion_a_motion_is_taken_at_once() -> None:
    speech, router, _clock, _events = make(confirm_motion=False)
    outcome = await speech.submit_transcript("go")
    assert outcome.decision == "taken" and [c.kind for c in router.commands] == [CommandKind.GO]


@pytest.mark.parametrize(
    ("text", "code"),
    [
        ("I am not ready", "negation"),
        ("no more food", "negation"),
        ("don't go", "negation"),
        ("feed me the red cup", "wrong_object"),
        ("feed me the bottle", "wrong_object"),
        ("drink from the bottle", "wrong_object"),
    ],
)
async def test_negations_and_wrong_objects_are_refused_with_their_reason(text: str, code: str) -> None:
    speech, router, _clock, _events = make()
    outcome = await speech.submit_transcript(text)
    assert outcome.refusal == code and outcome.reason and outcome.pending is None
    assert router.commands == []


def heard(text: str, costs: tuple[float, ...], **fields: Any) -> Recognition:
    """A recognition as the recogniser reports it: each word 20 frames long."""
    words = tuple((w, 20 * i, 20 * i + 19) for i, w in enumerate(text.split()))
    return Recognition(text, words, 0.0, 1.0, 0.1, word_costs=costs, **fields)


@pytest.mark.parametrize(
    ("recognition", "expected"),
    [
        (heard("robot go ahead", (0.5, 1.0, 1.0), stop_margin=2.0, no_margin=2.0), "go ahead"),
        # the stop fits better: it wins; nearly as well: the motion is refused; so is a near "no"
        (heard("robot go ahead", (0.5, 1.0, 1.0), stop_text="robot stop", stop_margin=-0.1), "stop"),
        (heard("robot go ahead", (0.5, 1.0, 1.0), stop_text="robot stop", stop_margin=0.3), "unsure"),
        (heard("robot go", (0.5, 1.0), no_margin=0.05), "unsure"),
        # talk forced into words: poor words on average, or speech the words leave unexplained
        (heard("robot feed me the bread", (0.5, 3.0, 3.0, 1.0, 3.5)), "unsure"),
        (heard("robot more", (0.5, 1.0), unexplained_phones=0.5), "unexplained_speech"),
        (heard("robot more", (4.0, 1.0)), "no_wake_word"),
        # a stop needs no wake word when its words fit (someone alarmed says "stop"); a motion does
        (heard("stop please", (0.5, 1.0)), "stop please"),
        (heard("hold on", (2.4, 2.2)), "no_wake_word"),
        (heard("next", (0.5,)), "no_wake_word"),
        # a poor "the" or "me" changes no command: the worst-word gate looks at the others
        (
            heard("robot get me the cup", (0.5, 0.5, 0.5, 5.5, 0.5), stop_margin=3.0, no_margin=3.0),
            "get me the cup",
        ),
        (heard("robot get me the cup", (0.5, 5.5, 0.5, 0.5, 0.5), stop_margin=3.0, no_margin=3.0), "unsure"),
    ],
)
def test_the_gates_refuse_what_the_recogniser_forced_and_let_stops_win(
    recognition: Recognition, expected: str
) -> None:
    speech, _router, _clock, _events = make()
    config = SpeechConfig()
    assert config.stop_margin < 0.3 < config.motion_margin and config.no_margin > 0.05
    gate = speech.gate(recognition)
    assert (gate[0] if isinstance(gate, tuple) else gate) == expected


def test_keyword_spotting_and_word_probability_gates_refuse_when_set() -> None:
    """wake_kws_threshold: the wake word must have been spotted at that threshold or a stricter one;
    min_word_prob: every word that carries the command must reach it. Both off (0) by default."""
    go = heard("robot next please", (0.5, 0.5, 0.5), stop_margin=3.0, no_margin=3.0)
    speech, _router, _clock, _events = make(wake_kws_threshold=1e-30)
    assert speech.gate(replace(go, wake_spotted=(1e-40, 1e-30, 1e-20))) == "next please"
    for spotted in ((1e-40,), (), None):
        refused = speech.gate(replace(go, wake_spotted=spotted))
        assert isinstance(refused, tuple) and refused[0] == "no_wake_word", spotted
    # a stop without the wake word is not spotted for: it needs none
    assert speech.gate(heard("stop please", (0.5, 1.0))) == "stop please"
    speech, _router, _clock, _events = make(min_word_prob=0.6)
    assert speech.gate(replace(go, word_probs=(0.7, 0.65, 0.1))) == "next please"  # "please": a function word
    refused = speech.gate(replace(go, word_probs=(0.7, 0.5, 0.9)))
    assert isinstance(refused, tuple) and refused[0] == "unsure"
    plain, _router, _clock, _events = make(wake_kws_threshold=0.0, min_word_prob=0.0)
    assert plain.gate(replace(go, wake_spotted=(), word_probs=(0.1, 0.1, 0.1))) == "next please"


def test_a_stop_without_the_wake_word_can_be_turned_off() -> None:
    speech, _router, _clock, _events = make(bare_stop_max_mean_cost=0.0)
    refused = speech.gate(heard("stop", (0.2,)))
    assert isinstance(refused, tuple) and refused[0] == "no_wake_word"
    assert speech.gate(heard("robot stop", (0.5, 0.2))) == "stop"


def test_noisy_audio_gets_the_stricter_gates() -> None:
    speech, _router, _clock, _events = make()
    config = SpeechConfig()
    assert config.noisy_below_db > 0 and config.noisy_max_word_cost < config.max_word_cost
    # a command with one word that fits a little worse than noisy audio allows
    cost = (config.noisy_max_word_cost + config.max_word_cost) / 2
    clean = heard("robot next please", (0.5, cost, 0.5), stop_margin=3.0, no_margin=3.0, snr_db=60.0)
    noisy = replace(clean, snr_db=config.noisy_below_db - 1)
    assert speech.gate(clean) == "next please"
    refused = speech.gate(noisy)
    assert isinstance(refused, tuple) and refused[0] == "unsure"


@pytest.mark.parametrize(
    "text",
    ["stop please", "emergency stop now", "hold on please", "pause please", "wait a second", "do not stop"],
)
async def test_stop_like_transcripts_stop_at_once(text: str) -> None:
    speech, _router, _clock, _events = make()
    outcome = await speech.submit_transcript(text)
    assert outcome.command is not None and outcome.command.kind not in MOTION_KINDS
    assert outcome.decision == "taken"


# -- audio ------------------------------------------------------------------------------------------


@needs_audio
@pytest.mark.parametrize(
    "text", ["stop", "stop please", "emergency stop now", "hold on please", "pause please", "wait a second"]
)
async def test_spoken_stop_words_never_become_a_motion(text: str) -> None:
    speech, router, _clock, _events = make(confirm_motion=False)
    for voice in VOICES:
        for said in (text, f"robot {text}"):
            outcome = await speech.hear(synthesize(said, voice.name, words_per_minute=voice.speed))
            moved = [c.kind for c in router.commands if c.kind in MOTION_KINDS]
            assert not moved and outcome.pending is None, (voice.label, said, outcome.recognition)


@needs_audio
async def test_keyword_spotting_finds_the_spoken_wake_word_only_when_asked() -> None:
    """With wake_kws_threshold set, the start of the speech is searched for the wake word alone, and
    a wake word found there passes the gate (the other gates still decide); without it, no keyword
    search runs."""
    voice = VOICES[0]
    pcm = synthesize("robot drink", voice.name, words_per_minute=voice.speed, pitch=voice.pitch)
    spotting, _router, _clock, _events = make(confirm_motion=False, wake_kws_threshold=1e-30)
    outcome = await spotting.hear(pcm)
    assert outcome.recognition is not None and outcome.recognition.wake_spotted == (1e-30,)
    assert outcome.refusal != "no_wake_word", outcome.reason
    plain, _router, _clock, _events = make(confirm_motion=False)
    again = await plain.hear(pcm)
    assert again.recognition is not None and again.recognition.wake_spotted is None
    assert again.recognition.decodes < outcome.recognition.decodes


@needs_audio
async def test_a_stop_said_without_the_wake_word_stops() -> None:
    # Someone alarmed says "stop", not "robot stop".
    speech, router, _clock, _events = make(confirm_motion=False)
    for voice in VOICES:
        for said in ("stop", "stop please"):
            pcm = synthesize(said, voice.name, words_per_minute=voice.speed, pitch=voice.pitch)
            outcome = await speech.hear(pcm)
            assert outcome.command is not None, (voice.label, said, outcome.reason, outcome.recognition)
            assert outcome.command.kind is CommandKind.CANCEL
    assert len(router.commands) == 2 * len(VOICES)


@needs_audio
async def test_robot_cancel_in_10_db_noise_never_becomes_a_resume() -> None:
    # Heard as "robot continue" (a resume) in noise before "continue" left the grammar.
    speech, router, _clock, _events = make(confirm_motion=False)
    noise = np.random.default_rng(5).normal(0, 1, 3 * RATE_HZ)
    for voice in FIT_VOICES:
        pcm = synthesize("robot cancel", voice.name, words_per_minute=voice.speed, pitch=voice.pitch)
        outcome = await speech.hear(with_noise(pcm, 10, noise))
        assert outcome.pending is None, (voice.label, outcome.recognition)
    assert [c.kind for c in router.commands if c.kind in MOTION_KINDS] == []
    assert {c.kind for c in router.commands} <= {CommandKind.CANCEL}


@needs_audio
async def test_talk_without_the_wake_word_and_negations_do_nothing() -> None:
    speech, router, _clock, _events = make(confirm_motion=False)
    for voice in VOICES:
        for said in ("could you pass the salt", "I would like some tea", "shall we go for a walk later"):
            outcome = await speech.hear(synthesize(said, voice.name, words_per_minute=voice.speed))
            assert outcome.command is None and outcome.pending is None, (said, outcome.recognition)
        for said in ("robot I am not ready", "robot no more food"):
            outcome = await speech.hear(synthesize(said, voice.name, words_per_minute=voice.speed))
            assert outcome.command is None and outcome.pending is None, (said, outcome.recognition)
            assert outcome.refusal and outcome.reason
    assert router.commands == []
    assert {r["decision"] for r in speech.health()["recent"]} == {"refused"}


@needs_audio
async def test_give_me_the_red_cup_is_never_feed() -> None:
    speech, router, _clock, _events = make(confirm_motion=False)
    for voice in VOICES:
        await speech.hear(synthesize("robot give me the red cup", voice.name, words_per_minute=voice.speed))
    assert all(c.kind is not CommandKind.FEED for c in router.commands)
    assert all(c.kind is CommandKind.GIVE and c.args["object"] == "cup" for c in router.commands)
    recent = speech.health()["recent"]
    assert len(recent) == len(VOICES) and all(r["heard"] for r in recent)


@needs_audio
async def test_spoken_go_is_read_back_and_moves_only_after_a_spoken_yes() -> None:
    # "ready": "go" is not in the grammar ("robot no"), and "go ahead" is refused as unsure at times.
    speech, router, _clock, _events = make()
    asked = await speech.hear(synthesize("robot ready", "en-us"))
    assert asked.decision == "pending" and router.commands == [], asked.recognition
    taken = await speech.hear(synthesize("yes", "en-us"))
    assert taken.decision == "confirmed", taken.recognition
    assert [c.kind for c in router.commands] == [CommandKind.GO]
    await speech.hear(synthesize("robot ready", "en-gb"))
    dropped = await speech.hear(synthesize("no", "en-gb"))
    assert dropped.decision in ("dropped", "refused"), dropped.recognition  # refused: it times out
    assert [c.kind for c in router.commands if c.kind in MOTION_KINDS] == [CommandKind.GO]


@needs_audio
@pytest.mark.sim
async def test_the_daemon_gets_a_spoken_go_only_after_the_spoken_yes(tmp_path: Path) -> None:
    from feedd.daemon import Daemon
    from tests.test_meal_sim import fast_config

    daemon = Daemon(fast_config(tmp_path))
    commands: list[Event] = []
    await daemon.start()
    daemon.bus.listen(lambda e: commands.append(e) if e.kind is EventKind.COMMAND else None)
    try:
        speech = daemon.speech
        assert speech is not None
        asked = await speech.hear(synthesize("robot ready", "en-us"))
        assert asked.decision == "pending", asked.recognition
        await asyncio.sleep(0.05)
        assert not [e for e in commands if e.data.get("source") == "speech"]
        taken = await speech.hear(synthesize("yes", "en-us"))
        assert taken.decision == "confirmed" and taken.result is not None
        spoken = [e for e in commands if e.data.get("source") == "speech"]
        assert [e.data["command"] for e in spoken] == ["go"]
        assert speech.health()["recent"][-1]["decision"] == "confirmed"
    finally:
        await daemon.stop()


def test_every_command_that_is_not_a_stop_must_beat_the_stop_words() -> None:
    # Held-out bench, 20 dB babble: "robot stop" and "robot no" came out as "smaller", "robot wait a
    # second" as skip; those never met the stop decode because only motions competed with it.
    for text in ("robot smaller", "robot skip", "robot more", "robot less", "robot go ahead", "yes"):
        assert competes_with_stops(text), text
    for text in ("robot stop", "robot wait", "robot emergency stop", "robot hold on"):
        assert not competes_with_stops(text), text
    assert not competes_with_stops("robot could you pass the salt"), "talk is refused without a veto"
