"""Spoken commands: transcripts (from the API or the recogniser) → commands on the router.

Transcripts come from outside (a phone's recogniser over the API) or from pocketsphinx decoding a WAV
file, raw PCM on stdin or a microphone. Recognition runs in a worker thread, never on the event loop.
A transcript that is unclear, names an object the scene does not have, or leaves speech unexplained
is refused and counted with what was not understood.
"""

from __future__ import annotations

import asyncio
import logging
import sys
import threading
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import numpy as np

from feedd.commands import Command, CommandResult, CommandRouter
from feedd.events import EventBus
from feedd.inputs.audio import RATE_HZ, Pcm16, load_pcm16
from feedd.inputs.grammar import Grammar, build_grammar
from feedd.inputs.health import InputHealth
from feedd.inputs.intents import NotUnderstood, interpret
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

    def as_dict(self) -> dict[str, Any]:
        return {
            "transcript": self.transcript,
            "origin": self.origin,
            "understood": self.command is not None,
            "refusal": self.refusal,
            "reason": self.reason,
            "unknown": list(self.unknown),
            "command": self.result.as_dict() if self.result is not None else None,
            "recognition_s": self.recognition.decode_s if self.recognition else None,
        }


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

    # -- lifecycle -----------------------------------------------------------------------------------

    async def start(self) -> None:
        self._loop = asyncio.get_running_loop()
        if not self._config.enabled:
            self._health.set_listening(False, "disabled")
            return
        missing = pocketsphinx_missing()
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

    def health(self) -> dict[str, Any]:
        return self._health.as_dict()

    # -- transcripts ---------------------------------------------------------------------------------

    def scene(self) -> list[SceneObject]:
        return scene_from(self._scene())

    async def submit_transcript(
        self, text: str, origin: str = "api", *, recognition: Recognition | None = None
    ) -> SpeechOutcome:
        self._health.packet()
        if not self._config.enabled:
            return self._refused(
                text, origin, "disabled", "speech input is disabled", recognition=recognition
            )
        extra: dict[str, Any] = {"origin": origin}
        if recognition is not None:
            extra["unexplained_speech"] = round(recognition.unexplained_speech, 3)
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
        self._health.accept(command.kind.value, transcript=command.args["transcript"], origin=origin)
        result = await self._router.submit(command)
        self._health.routed(result)
        return SpeechOutcome(command.args["transcript"], origin, command, result, recognition=recognition)

    # -- audio ---------------------------------------------------------------------------------------

    def grammar(self) -> Grammar:
        """The grammar for the current scene (needs pocketsphinx for its dictionary)."""
        return build_grammar(
            self.scene(), self._ensure_recognizer().known_word, wake_word=self._config.wake_word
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
        scene = self.scene()
        recognition = await asyncio.to_thread(self._recognize, pcm, scene)
        if not recognition.text:
            self._health.packet()
            return self._refused("", origin, "no_speech", "I heard nothing I know", recognition=recognition)
        if recognition.unexplained_speech > self._config.max_unexplained_speech:
            self._health.packet()
            return self._refused(
                recognition.text,
                origin,
                "unexplained_speech",
                f"I am not sure I heard '{recognition.text}': please say it again",
                recognition=recognition,
            )
        log.info(
            "heard %r (%.0f ms, unexplained %.2f)",
            recognition.text,
            recognition.decode_s * 1000,
            recognition.unexplained_speech,
        )
        text = recognition.text
        wake = self._config.wake_word.strip().lower()
        if wake:
            if not (text == wake or text.startswith(wake + " ")):
                self._health.packet()
                return self._refused(
                    text, origin, "no_wake_word", f"say '{wake}' first", recognition=recognition
                )
            text = text[len(wake) :].strip()
        return await self.submit_transcript(text, origin, recognition=recognition)

    def _ensure_recognizer(self) -> PocketSphinxRecognizer:
        with self._recognizer_lock:
            if self._recognizer is None:
                self._recognizer = PocketSphinxRecognizer()
            return self._recognizer

    def _recognize(self, pcm: Pcm16, scene: Sequence[SceneObject]) -> Recognition:
        recognizer = self._ensure_recognizer()
        grammar = build_grammar(scene, recognizer.known_word, wake_word=self._config.wake_word)
        if grammar.left_out:
            log.debug("grammar leaves out (not in the dictionary): %s", ", ".join(grammar.left_out))
        recognizer.set_grammar(grammar.jsgf)
        return recognizer.recognize(pcm)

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
        return SpeechOutcome(
            transcript, origin, refusal=code, reason=reason, unknown=unknown, recognition=recognition
        )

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
