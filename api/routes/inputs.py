"""Inputs that arrive over HTTP: a transcript from a phone's recogniser, presses of a switch.

They go through the same adapters as the offline recogniser and the evdev switch (feedd.inputs), so
the parser, the guards and the provenance (source speech / switch) are the same whichever way they come.
"""

from __future__ import annotations

import asyncio
import tempfile
import wave
from pathlib import Path
from typing import Any, Literal

from fastapi import APIRouter, Request
from pydantic import BaseModel, ConfigDict, Field

from api.context import Context, Operator
from api.errors import error_responses
from feedd.errors import BadInput, CommandRefused

MAX_WAV_BYTES = 2 * 1024 * 1024  # 60 s of 16 kHz mono 16-bit; an utterance is a few seconds

router = APIRouter(tags=["inputs"], responses=error_responses(401, 403, 409, 422))


class TranscriptBody(BaseModel):
    model_config = ConfigDict(extra="forbid")
    text: str = Field(min_length=1, max_length=500, description="What the person said, as text.")


class ConfirmBody(BaseModel):
    model_config = ConfigDict(extra="forbid")
    accept: bool = Field(description="true: do the motion that was read back; false: drop it.")


class SwitchBody(BaseModel):
    model_config = ConfigDict(extra="forbid")
    switch: Literal["main", "choose", "deliver"] = Field("main", description="Which switch.")


@router.post(
    "/speech/transcript",
    summary="A spoken command as text (e.g. from a phone's recogniser)",
    description="Parsed like recognised speech. Not understood or unclear: 200 with understood=false "
    "and the reason (nothing moves); understood: the command's result (taken or refused).",
)
async def post_transcript(body: TranscriptBody, ctx: Context, _role: Operator) -> dict[str, Any]:
    speech = ctx.daemon.speech
    if speech is None:
        raise CommandRefused(
            "speech input is turned off ([inputs.speech] enabled = false)", code="not_available"
        )
    outcome = await speech.submit_transcript(body.text, origin="api")
    return outcome.as_dict()


@router.post(
    "/speech/audio",
    summary="A spoken command as a WAV file, recognised offline (pocketsphinx)",
    description="Body: the WAV file (any rate, mono or stereo), Content-Type audio/wav. Recognised with "
    "the grammar of the current commands; the wake word applies. Answers as /speech/transcript.",
    openapi_extra={
        "requestBody": {"content": {"audio/wav": {"schema": {"type": "string", "format": "binary"}}}}
    },
)
async def post_audio(request: Request, ctx: Context, _role: Operator) -> dict[str, Any]:
    speech = ctx.daemon.speech
    if speech is None:
        raise CommandRefused(
            "speech input is turned off ([inputs.speech] enabled = false)", code="not_available"
        )
    body = await request.body()
    if not body or len(body) > MAX_WAV_BYTES:
        raise BadInput(f"the body must be a WAV file of 1 to {MAX_WAV_BYTES} bytes, got {len(body)}")
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "utterance.wav"
        await asyncio.to_thread(path.write_bytes, body)
        try:
            outcome = await speech.hear_wav(path)
        except (wave.Error, ValueError, EOFError, OSError) as err:
            raise BadInput(f"not a readable WAV file: {err}") from None
    return outcome.as_dict()


@router.post(
    "/speech/confirm",
    summary="Answer the read-back of a spoken motion command (the dashboard's Yes / No)",
    description="With confirm_motion on, a spoken go, feed, give, drink, open or resume waits for a "
    "yes: spoken, or this. accept=true submits it (the command's result is in the answer), "
    "accept=false drops it. With nothing waiting, nothing happens (decision refused, nothing_pending).",
)
async def post_speech_confirm(body: ConfirmBody, ctx: Context, _role: Operator) -> dict[str, Any]:
    speech = ctx.daemon.speech
    if speech is None:
        raise CommandRefused(
            "speech input is turned off ([inputs.speech] enabled = false)", code="not_available"
        )
    outcome = await speech.confirm(body.accept, origin="dashboard")
    return outcome.as_dict()


@router.post(
    "/switch/{action}",
    summary="Press or release an assistive switch",
    description="Single switch: a short press is go, a long press cancel, a press while moving pauses "
    "(durations in [inputs.switch]). Send press then release with the real timing.",
)
async def post_switch(
    action: Literal["press", "release"], ctx: Context, _role: Operator, body: SwitchBody | None = None
) -> dict[str, Any]:
    switch = ctx.daemon.switch
    if switch is None:
        raise CommandRefused(
            "switch input is turned off ([inputs.switch] enabled = false)", code="not_available"
        )
    name = body.switch if body is not None else "main"
    outcome = await (switch.press(name) if action == "press" else switch.release(name))
    return outcome.as_dict()
