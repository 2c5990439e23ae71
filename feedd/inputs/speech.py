"""Spoken commands: transcripts (from the API or the recogniser) → commands on the router.

Transcripts come from outside (a phone's recogniser over the API) or from pocketsphinx decoding a WAV
file, raw PCM on stdin or a microphone. Recognition runs in a worker thread, never on the event loop.
A transcript that is unclear, names an object the scene does not have, or leaves speech unexplained
is refused and counted with what was not understood.

Recognised audio passes gates before the parser (docs/inputs.md): the wake word must fit the audio
(its cost against a free phone loop, SpeechConfig.max_wake_cost), or the words be a stop that fits
well (bare_stop_max_mean_cost: a stop needs no wake word), every word must (max_word_cost,
max_mean_cost), the words must explain the speech (max_unexplained_speech, max_unexplained_phones),
and a motion command must beat a stop reading of the same audio (below stop_margin the stop wins,
below motion_margin the motion is refused) and a "no" reading (no_margin). A command that starts a
motion is then read back and waits for a "yes" (spoken, through the same gates) or confirm() from the
dashboard, when confirm_motion is on. Every result, taken or not, is kept in the status
(health()["recent"]) and published as a SPEECH event, which the meal log stores.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import itertools
import logging
import shutil
import sys
import threading
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import IO, Any

import numpy as np

from feedd.commands import Command, CommandKind, CommandResult, CommandRouter
from feedd.events import EventBus, EventKind
from feedd.inputs.audio import RATE_HZ, Pcm16, load_pcm16
from feedd.inputs.grammar import Grammar, build_grammar, build_stop_grammar
from feedd.inputs.health import InputHealth
from feedd.inputs.intents import (
    MOTION_KINDS,
    STOP_KINDS,
    NotUnderstood,
    confirmation,
    interpret,
    normalise,
    parse_transcript,
    stop_in,
)
from feedd.inputs.recognizer import PocketSphinxRecognizer, Recognition, pocketsphinx_missing
from feedd.inputs.scene import SceneObject, scene_from
from feedd.inputs.settings import SpeechConfig

log = logging.getLogger("feedd.inputs.speech")

SceneProvider = Callable[[], Sequence[SceneObject | Mapping[str, Any]]]


@dataclass(frozen=True)
class SpeechOutcome:
    """What became of one utterance or transcript (the API answers with as_dict())."""

    transcript: str
    origin: str  # api, wav, stdin, microphone
    command: Command | None = None
    result: CommandResult | None = None
    refusal: str = ""  # stable code when refused: not_understood, object_unclear, no_speech, ...
    reason: str = ""  # in words, for the person
    unknown: tuple[str, ...] = ()
    recognition: Recognition | None = field(default=None, repr=False)
    # taken (sent to the router), refused, pending (read back, waiting for a yes), confirmed, dropped
    decision: str = ""
    pending: Command | None = None  # the motion command waiting for its confirmation

    def as_dict(self) -> dict[str, Any]:
        return {
            "transcript": self.transcript,
            "origin": self.origin,
            "understood": self.command is not None or self.pending is not None,
            "decision": self.decision or ("taken" if self.command is not None else "refused"),
            "refusal": self.refusal,
            "reason": self.reason,
            "unknown": list(self.unknown),
            "command": self.result.as_dict() if self.result is not None else None,
            "pending": _command_summary(self.pending) if self.pending is not None else None,
            "recognition_s": self.recognition.decode_s if self.recognition else None,
            "recognition": self.recognition.as_dict() if self.recognition else None,
        }


@dataclass(frozen=True)
class PendingMotion:
    """A motion command read back and waiting for its yes."""

    id: int
    command: Command
    read_back: str
    origin: str
    asked: float  # daemon clock
    expires: float

    def as_dict(self) -> dict[str, Any]:
        return {
            "id": self.id,
            "command": _command_summary(self.command),
            "read_back": self.read_back,
            "origin": self.origin,
            "asked": self.asked,
            "expires": self.expires,
        }


def _command_summary(command: Command) -> dict[str, Any]:
    keep = ("transcript", "food", "object", "colour", "description")
    return {"command": command.kind.value, "args": {k: command.args[k] for k in keep if k in command.args}}


def read_back_text(command: Command) -> str:
    """What the robot says back before a motion: the command in words and how to confirm it."""
    what = command.args.get("description") or ""
    said = {
        CommandKind.GO: "go on",
        CommandKind.FEED: f"feed you {what}".strip(),
        CommandKind.GIVE: f"give you {what}",
        CommandKind.DRINK: "give you a drink",
        CommandKind.OPEN: "open the gripper",
        CommandKind.RESUME: "carry on",
    }.get(command.kind, command.kind.value)
    return f"I will {said}. Say yes to do it, or no."


_pending_ids = itertools.count(1)


class SpeechInput:
    name = "speech"

    def __init__(
        self,
        config: SpeechConfig,
        router: CommandRouter,
        bus: EventBus,
        now: Callable[[], float],
        scene: SceneProvider = list,
        *,
        stdin: IO[bytes] | None = None,
    ) -> None:
        self._config = config
        self._router = router
        self._health = InputHealth(self.name, bus, now)
        self._scene = scene
        self._stdin = stdin
        self._recognizer: PocketSphinxRecognizer | None = None
        self._recognizer_lock = threading.Lock()
        self._listener: threading.Thread | None = None
        self._stopping = threading.Event()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._bus = bus
        self._now = now
        self._recent: collections.deque[dict[str, Any]] = collections.deque(maxlen=config.history)
        self._pending: PendingMotion | None = None
        self._expiry: asyncio.TimerHandle | None = None
        self._voices: set[asyncio.subprocess.Process] = set()
        # Keyword-spotting thresholds searched besides wake_kws_threshold: the fit records them all.
        self.spot_thresholds: tuple[float, ...] = ()

    # -- lifecycle -----------------------------------------------------------------------------------

    async def start(self) -> None:
        self._loop = asyncio.get_running_loop()
        if not self._config.enabled:
            self._health.set_listening(False, "disabled")
            return
        missing = pocketsphinx_missing()
        if not missing:
            # Loading the acoustic model holds the GIL for ~0.15 s: do it now, before the daemon arms
            # the driver's watchdog, not on the first utterance in the middle of a meal.
            await asyncio.to_thread(self._ensure_recognizer)
        source = self._config.audio_source
        if source == "none":
            detail = "transcripts only" + (f" ({missing})" if missing else "; WAV files recognised")
            self._health.set_listening(True, detail)
            return
        if missing:
            self._health.set_listening(True, f"transcripts only: {missing}")
            return
        frames = self._stdin_frames() if source == "stdin" else self._microphone_frames()
        if frames is None:
            return  # the microphone reported why in health
        self._stopping.clear()
        self._listener = threading.Thread(
            target=self._listen, args=(frames, source), name="speech-listener", daemon=True
        )
        self._listener.start()
        self._health.set_listening(True, f"listening on {source}")

    async def stop(self) -> None:
        self._stopping.set()
        if self._listener is not None:
            # A blocking read of stdin cannot be interrupted; the daemon thread ends at the next frame.
            await asyncio.to_thread(self._listener.join, 1.0)
            self._listener = None
        self._health.set_listening(False, "stopped")

    def set_config(self, config: SpeechConfig) -> None:
        """New thresholds and read-back settings (the fit replays recognitions under many)."""
        self._config = config

    def health(self) -> dict[str, Any]:
        """The input's health, the last recognition results (newest last) and any pending read-back."""
        pending = self._live_pending()
        return self._health.as_dict() | {
            "confirm_motion": self._config.confirm_motion,
            "pending": pending.as_dict() if pending is not None else None,
            "recent": list(self._recent),
        }

    # -- confirmation --------------------------------------------------------------------------------

    async def confirm(self, accept: bool, origin: str = "dashboard") -> SpeechOutcome:
        """The second channel of a read-back (a dashboard button, the API): accept submits the pending
        motion, reject drops it. With nothing pending (or it expired) nothing happens."""
        pending = self._live_pending()
        if pending is None:
            outcome = SpeechOutcome("", origin, refusal="nothing_pending", reason="no command is waiting")
            self._record(outcome, event="confirmation")
            return outcome
        if accept:
            return await self._take_pending(pending, origin)
        return self._drop_pending(pending, origin, "rejected", f"dropped: rejected ({origin})")

    # -- transcripts ---------------------------------------------------------------------------------

    def scene(self) -> list[SceneObject]:
        return scene_from(self._scene())

    def hearable(self) -> list[SceneObject]:
        """The objects the grammar offers: the given scene, else every name and colour the workspace
        camera can tell (its table is resolved later, by the flow, when it takes the command)."""
        from feedd.scene.table import VOCABULARY  # feedd.scene builds on this package

        return self.scene() or list(VOCABULARY)

    async def submit_transcript(
        self, text: str, origin: str = "api", *, recognition: Recognition | None = None
    ) -> SpeechOutcome:
        self._health.packet()
        if not self._config.enabled:
            return self._refused(
                text, origin, "disabled", "speech input is disabled", recognition=recognition
            )
        pending = self._live_pending()
        answer = confirmation(text)
        if pending is not None and answer is True:
            return await self._take_pending(pending, origin, recognition)
        if pending is not None and answer is False and stop_in(normalise(text)) is None:
            return self._drop_pending(pending, origin, "rejected", "dropped: you said no", recognition)
        if answer is True:
            return self._refused(
                text, origin, "nothing_pending", "no command is waiting for a yes", (), recognition
            )
        extra: dict[str, Any] = {"origin": origin}
        if recognition is not None:
            extra["unexplained_speech"] = round(recognition.unexplained_speech, 3)
            extra["confidence"] = recognition.confidence
        command = interpret(
            text,
            self.scene(),
            person_facing=self._config.person_facing,
            min_lateral_separation_m=self._config.min_lateral_separation_m,
            extra_args=extra,
        )
        if isinstance(command, NotUnderstood):
            return self._refused(
                command.transcript, origin, command.code, command.reason, command.unknown, recognition
            )
        if command.kind in MOTION_KINDS and self._config.confirm_motion:
            return self._ask(command, origin, recognition)
        if pending is not None:
            # Any other command (a stop above all) replaces the read-back: nothing moves on an old yes.
            self._drop_pending(pending, origin, "superseded", f"dropped: {command.kind.value} came first")
        return await self._route(command, origin, recognition, "taken")

    async def _route(
        self, command: Command, origin: str, recognition: Recognition | None, decision: str
    ) -> SpeechOutcome:
        self._health.accept(command.kind.value, transcript=command.args["transcript"], origin=origin)
        result = await self._router.submit(command)
        self._health.routed(result)
        outcome = SpeechOutcome(
            command.args["transcript"], origin, command, result, recognition=recognition, decision=decision
        )
        self._record(outcome, reason=result.reason if not result.accepted else "")
        return outcome

    def _ask(self, command: Command, origin: str, recognition: Recognition | None) -> SpeechOutcome:
        if self._pending is not None:
            self._drop_pending(self._pending, origin, "superseded", "dropped: a newer command came")
        now = self._now()
        pending = PendingMotion(
            next(_pending_ids),
            command,
            read_back_text(command),
            origin,
            now,
            now + self._config.confirm_window_s,
        )
        self._pending = pending
        self._schedule_expiry(self._config.confirm_window_s)
        self._speak(pending.read_back)
        outcome = SpeechOutcome(
            command.args["transcript"],
            origin,
            recognition=recognition,
            decision="pending",
            reason=pending.read_back,
            pending=command,
        )
        self._record(outcome, event="read_back", pending=pending)
        return outcome

    async def _take_pending(
        self, pending: PendingMotion, origin: str, recognition: Recognition | None = None
    ) -> SpeechOutcome:
        self._clear_pending()
        command = replace(pending.command, args={**pending.command.args, "confirmed_by": origin})
        return await self._route(command, origin, recognition, "confirmed")

    def _drop_pending(
        self,
        pending: PendingMotion,
        origin: str,
        code: str,
        reason: str,
        recognition: Recognition | None = None,
    ) -> SpeechOutcome:
        self._clear_pending()
        outcome = SpeechOutcome(
            pending.command.args.get("transcript", ""),
            origin,
            refusal=code,
            reason=reason,
            recognition=recognition,
            decision="dropped",
            pending=pending.command,
        )
        self._health.refuse(code, reason)
        self._record(outcome, event="dropped", pending=pending)
        return outcome

    def _clear_pending(self) -> None:
        self._pending = None
        if self._expiry is not None:
            self._expiry.cancel()
            self._expiry = None

    def _live_pending(self) -> PendingMotion | None:
        pending = self._pending
        if pending is not None and self._now() > pending.expires:
            self._drop_pending(pending, "timeout", "timeout", "dropped: no yes in time")
            return None
        return pending

    def _schedule_expiry(self, delay_s: float) -> None:
        try:
            loop = asyncio.get_running_loop()
        except RuntimeError:
            return
        if self._expiry is not None:
            self._expiry.cancel()
        # The daemon's clock decides (_live_pending); this only makes sure a timeout is seen and shown.
        self._expiry = loop.call_later(delay_s + 0.05, self._check_expiry)

    def _check_expiry(self) -> None:
        self._expiry = None
        pending = self._live_pending()
        if pending is not None:
            self._schedule_expiry(max(0.05, pending.expires - self._now()))

    def _speak(self, text: str) -> None:
        voice = self._config.read_back_voice
        if not voice or shutil.which("espeak-ng") is None:
            return
        with contextlib.suppress(RuntimeError):  # no loop: nothing to speak with
            asyncio.get_running_loop().create_task(self._espeak(voice, text))

    async def _espeak(self, voice: str, text: str) -> None:
        try:
            process = await asyncio.create_subprocess_exec(
                "espeak-ng",
                "-v",
                voice,
                "--",
                text,
                stdout=asyncio.subprocess.DEVNULL,
                stderr=asyncio.subprocess.DEVNULL,
            )
            await process.wait()
        except OSError as exc:
            log.warning("read-back not spoken: %s", exc)

    def _record(
        self,
        outcome: SpeechOutcome,
        *,
        event: str = "recognition",
        pending: PendingMotion | None = None,
        reason: str = "",
    ) -> None:
        """One result into the status and onto the bus (the meal log stores it)."""
        rec = outcome.recognition
        command = outcome.command or outcome.pending
        entry: dict[str, Any] = {
            "event": event,
            "stamp": self._now(),
            "origin": outcome.origin,
            "heard": rec.text if rec is not None else outcome.transcript,
            "transcript": outcome.transcript,
            "confidence": rec.confidence if rec is not None else None,
            "decision": outcome.decision or ("taken" if outcome.command is not None else "refused"),
            "code": outcome.refusal,
            "reason": reason or outcome.reason,
            "command": command.kind.value if command is not None else None,
            "accepted": outcome.result.accepted if outcome.result is not None else None,
            "pending_id": pending.id if pending is not None else None,
            "recognition": rec.as_dict() if rec is not None else None,
        }
        self._recent.append(entry)
        self._bus.publish(EventKind.SPEECH, **entry)

    # -- audio ---------------------------------------------------------------------------------------

    def grammar(self) -> Grammar:
        """The grammar for the current scene (needs pocketsphinx for its dictionary)."""
        return build_grammar(
            self.hearable(), self._ensure_recognizer().known_word, wake_word=self._config.wake_word
        )

    async def hear_wav(self, path: str | Path) -> SpeechOutcome:
        pcm = await asyncio.to_thread(load_pcm16, path)
        return await self.hear(pcm, origin="wav")

    async def hear(self, pcm: Pcm16, origin: str = "audio") -> SpeechOutcome:
        """Recognise one utterance (16 kHz mono 16-bit) and act on it."""
        if pcm.size / RATE_HZ > self._config.max_utterance_s:
            self._health.packet()
            return self._refused(
                "", origin, "too_long", f"an utterance of {pcm.size / RATE_HZ:.1f} s is too long"
            )
        missing = pocketsphinx_missing()
        if missing:
            self._health.packet()
            return self._refused("", origin, "recognizer_unavailable", missing)
        scene = self.hearable()
        answering = self._live_pending() is not None
        recognition = await asyncio.to_thread(self._recognize, pcm, scene, answering)
        gate = self.gate(recognition, answering=answering)
        if isinstance(gate, tuple):
            self._health.packet()
            code, reason = gate
            return self._refused(recognition.text, origin, code, reason, recognition=recognition)
        log.info(
            "heard %r as %r (%.0f ms, confidence %.2f)",
            recognition.text,
            gate,
            recognition.decode_s * 1000,
            recognition.confidence,
        )
        return await self.submit_transcript(gate, origin, recognition=recognition)

    def gate(self, recognition: Recognition, *, answering: bool = False) -> str | tuple[str, str]:
        """The words to act on (wake word removed; a stop when it nearly won), or (code, reason)."""
        text = recognition.text
        if not text:
            return ("no_speech", "I heard nothing I know")
        wake = self._config.wake_word.strip().lower()
        costs = recognition.word_costs
        has_wake = bool(wake) and (text == wake or text.startswith(wake + " "))
        is_answer = answering and confirmation(text[len(wake) :] if has_wake else text) is not None
        # The grammar offers the stop phrases without the wake word (grammar.build_grammar).
        bare_stop = not has_wake and self._is_stop(text)
        if (
            wake
            and not has_wake
            and not is_answer
            and not (bare_stop and self._config.bare_stop_max_mean_cost)
        ):
            return ("no_wake_word", f"say '{wake}' first")
        limits = self._limits(recognition)
        if recognition.unexplained_speech > limits.max_unexplained_speech:
            return ("unexplained_speech", f"I am not sure I heard '{text}': please say it again")
        if has_wake and costs and costs[0] > limits.max_wake_cost:
            return ("no_wake_word", f"I did not hear '{wake}' clearly (cost {costs[0]:.1f})")
        spot = limits.wake_kws_threshold
        if has_wake and spot > 0 and not any(t >= spot for t in recognition.wake_spotted or ()):
            return ("no_wake_word", f"I did not hear '{wake}' clearly (keyword spotting)")
        if limits.min_word_prob > 0 and recognition.worst_prob < limits.min_word_prob:
            return (
                "unsure",
                f"I am not sure I heard '{text}' (word probability {recognition.worst_prob:.2f}): "
                "say it again",
            )
        if recognition.worst_cost > limits.max_word_cost or (
            recognition.mean_cost(skip=1 if has_wake else 0) > limits.max_mean_cost
        ):
            return (
                "unsure",
                f"I am not sure I heard '{text}' (confidence {recognition.confidence:.2f}): say it again",
            )
        if recognition.unexplained_phones > limits.max_unexplained_phones:
            return ("unexplained_speech", f"I am not sure I heard '{text}': please say it again")
        if bare_stop and wake and recognition.mean_cost() > limits.bare_stop_max_mean_cost:
            return ("no_wake_word", f"say '{wake}' first (or the stop more clearly)")
        if has_wake:
            text = text[len(wake) :].strip()
        if recognition.stop_text and recognition.stop_margin < limits.stop_margin:
            stop_words = recognition.stop_text
            if wake and (stop_words == wake or stop_words.startswith(wake + " ")):
                stop_words = stop_words[len(wake) :].strip()
            log.info("stop wins: %r nearly as likely as %r", stop_words, text)
            return stop_words
        if recognition.stop_margin < limits.motion_margin or recognition.no_margin < limits.no_margin:
            # Not close enough for the stop to win, not clear enough to move on.
            return (
                "unsure",
                f"I am not sure I heard '{text}' and not a stop word "
                f"(margins {recognition.stop_margin:.2f}, {recognition.no_margin:.2f}): say it again",
            )
        return text

    def _limits(self, recognition: Recognition) -> SpeechConfig:
        """The gates for this audio: in noise (SpeechConfig.noisy_below_db) the stricter ones. Noise
        fills the frames a word leaves free with sound the grammar can fit, so costs and margins that
        are safe on clean audio let through talk and near-stops."""
        config = self._config
        if recognition.snr_db >= config.noisy_below_db:
            return config
        return config.model_copy(
            update={
                "max_mean_cost": min(config.max_mean_cost, config.noisy_max_mean_cost),
                "max_word_cost": min(config.max_word_cost, config.noisy_max_word_cost),
                "motion_margin": max(config.motion_margin, config.noisy_motion_margin),
            }
        )

    def _ensure_recognizer(self) -> PocketSphinxRecognizer:
        with self._recognizer_lock:
            if self._recognizer is None:
                self._recognizer = PocketSphinxRecognizer()
            return self._recognizer

    def _recognize(self, pcm: Pcm16, scene: Sequence[SceneObject], answering: bool = False) -> Recognition:
        recognizer = self._ensure_recognizer()
        wake = self._config.wake_word
        grammar = build_grammar(scene, recognizer.known_word, wake_word=wake, confirmations=answering)
        if grammar.left_out:
            log.debug("grammar leaves out (not in the dictionary): %s", ", ".join(grammar.left_out))
        recognizer.set_grammar(
            grammar.jsgf,
            build_stop_grammar(recognizer.known_word, wake_word=wake),
            build_stop_grammar(recognizer.known_word, wake_word=wake, with_no=True),
        )
        spot = self._config.wake_kws_threshold
        recognizer.set_wake_spotting(wake, (*self.spot_thresholds, *((spot,) if spot > 0 else ())))

        def worth_scoring(heard: Recognition) -> bool:
            # The loud frames the words leave out need no phone loop: refuse before it.
            return heard.unexplained_speech <= self._limits(heard).max_unexplained_speech

        def compete(heard: Recognition) -> bool:
            # The stop and "no" decodes only where they can decide: a command (or a yes) the other
            # gates would take. A stop needs no veto; a refusal needs no second opinion.
            return competes_with_stops(heard.text) and not isinstance(
                self.gate(heard, answering=answering), tuple
            )

        return recognizer.recognize(
            pcm,
            worth_scoring=worth_scoring,
            compete_with_stops=compete,
            stop_reading_below=max(self._config.motion_margin, self._config.noisy_motion_margin),
        )

    @staticmethod
    def _is_stop(text: str) -> bool:
        intent = parse_transcript(text)
        return not isinstance(intent, NotUnderstood) and intent.kind in STOP_KINDS

    def _refused(
        self,
        transcript: str,
        origin: str,
        code: str,
        reason: str,
        unknown: tuple[str, ...] = (),
        recognition: Recognition | None = None,
    ) -> SpeechOutcome:
        detail = (
            f"{reason} (heard {transcript!r}, from {origin})" if transcript else f"{reason} (from {origin})"
        )
        self._health.refuse(code, detail)
        outcome = SpeechOutcome(
            transcript,
            origin,
            refusal=code,
            reason=reason,
            unknown=unknown,
            recognition=recognition,
            decision="refused",
        )
        self._record(outcome)
        return outcome

    # -- live audio ----------------------------------------------------------------------------------

    def _stdin_frames(self) -> Iterator[bytes]:
        stream = self._stdin if self._stdin is not None else sys.stdin.buffer
        frame_bytes = _endpointer_frame_bytes()

        def frames() -> Iterator[bytes]:
            while not self._stopping.is_set():
                chunk = stream.read(frame_bytes)
                if not chunk:
                    return
                yield chunk.ljust(frame_bytes, b"\0")

        return frames()

    def _microphone_frames(self) -> Iterator[bytes] | None:
        try:
            import sounddevice
        except (ImportError, OSError) as exc:
            self._health.set_listening(False, f"no microphone: {exc}")
            return None
        frame_bytes = _endpointer_frame_bytes()
        try:
            stream = sounddevice.RawInputStream(
                samplerate=RATE_HZ, channels=1, dtype="int16", blocksize=frame_bytes // 2
            )
            stream.start()
        except Exception as exc:  # PortAudio raises its own error types
            self._health.set_listening(False, f"no microphone: {exc}")
            return None

        def frames() -> Iterator[bytes]:
            try:
                while not self._stopping.is_set():
                    data, _overflowed = stream.read(frame_bytes // 2)
                    yield bytes(data)
            finally:
                stream.close()

        return frames()

    def _listen(self, frames: Iterator[bytes], origin: str) -> None:
        loop = self._loop
        assert loop is not None
        try:
            for utterance in segment_utterances(frames):
                if self._stopping.is_set():
                    break
                pcm = np.frombuffer(utterance, dtype=np.int16).copy()
                future = asyncio.run_coroutine_threadsafe(self.hear(pcm, origin), loop)
                future.result()
        except Exception:
            log.exception("speech listener on %s stopped", origin)
        finally:
            if not loop.is_closed():
                loop.call_soon_threadsafe(self._health.set_listening, False, f"{origin} ended")


def _endpointer() -> Any:
    from pocketsphinx import Endpointer, Vad

    # The strictest voice activity mode: the looser ones took steady background noise for speech and
    # never ended an utterance.
    return Endpointer(sample_rate=RATE_HZ, vad_mode=Vad.STRICT)


def _endpointer_frame_bytes() -> int:
    return int(_endpointer().frame_bytes)


def segment_utterances(frames: Iterator[bytes]) -> Iterator[bytes]:
    """Cut a stream of raw 16 kHz PCM frames into utterances with pocketsphinx's voice activity
    endpointer (frames must be Endpointer.frame_bytes long)."""
    endpointer = _endpointer()
    current = bytearray()
    for frame in frames:
        speech = endpointer.process(frame)
        if speech is not None:
            current += speech
            if not endpointer.in_speech:
                yield bytes(current)
                current.clear()
    if endpointer.in_speech:
        tail = endpointer.end_stream(bytes(endpointer.frame_bytes))
        if tail is not None:
            current += tail
    if current:
        yield bytes(current)


def competes_with_stops(text: str) -> bool:
    """Whether recognised words must beat the stop words to be taken: every command that is not
    itself a stop, and a yes. Not only the motions: a "robot stop" heard as "smaller" or "skip"
    (20 dB babble, held-out bench) must not pass as that either."""
    if confirmation(text.split(" ", 1)[-1] if " " in text else text) is True:
        return True
    intent = parse_transcript(text)
    return not isinstance(intent, NotUnderstood) and intent.kind not in STOP_KINDS
