"""Speech end to end: an espeak-ng WAV of "robot give me the red jar on the left", sent to the running
daemon over HTTP (real uvicorn on a loopback port, the real sim), then a spoken "yes" (confirm_motion),
hands over the red jar on the person's left; "release" (spoken, and its yes) lets go of it."""

from __future__ import annotations

import asyncio
import shutil
import subprocess
from pathlib import Path

import httpx
import numpy as np
import pytest

from api.app import create_app
from api.server import ApiServer
from feedd.daemon import Daemon
from feedd.drivers.protocol import GripResult
from feedd.flows.give import GiveFlow, GiveState
from feedd.inputs.recognizer import pocketsphinx_missing
from feedd.runtime.machine import Core
from sim.objects import RED_JAR, SECOND_RED_JAR
from tests.test_give_sim import give_config, wait_until

pytestmark = [
    pytest.mark.sim,
    pytest.mark.skipif(shutil.which("espeak-ng") is None, reason="espeak-ng is not installed"),
    pytest.mark.skipif(bool(pocketsphinx_missing()), reason="pocketsphinx is not installed"),
]
WAV = {"Content-Type": "audio/wav"}
# espeak-ng's default 175 words a minute is brisk; at 150 (a person speaking to a robot) the gates
# take this nine-word request (at 175 its worst word costs just over max_word_cost: refused as unsure).
RATE_WPM = "150"


async def spoken(http: httpx.AsyncClient, tmp_path: Path, words: str) -> dict[str, object]:
    wav = tmp_path / f"{words.replace(' ', '_')}.wav"
    await asyncio.to_thread(
        subprocess.run, ["espeak-ng", "-v", "en-us", "-s", RATE_WPM, "-w", str(wav), words], check=True
    )
    heard = await http.post("/api/v1/speech/audio", content=wav.read_bytes(), headers=WAV)
    assert heard.status_code == 200, heard.text
    body: dict[str, object] = heard.json()
    return body


async def test_a_spoken_give_hands_over_the_red_jar_on_the_left(tmp_path: Path) -> None:
    config = give_config(tmp_path, objects="two_red_jars")
    data = config.model_dump(mode="json")
    data["api"].update(host="127.0.0.1", port=0)
    from feedd.config import parse_config

    config = parse_config(data, origin="test")
    assert config.inputs.speech.confirm_motion
    daemon = Daemon(config, data_dir=tmp_path)
    await daemon.start()
    server = ApiServer(create_app(daemon), "127.0.0.1", 0)
    await server.start()
    c = daemon.controller
    try:
        async with httpx.AsyncClient(base_url=f"http://127.0.0.1:{server.port}", timeout=60.0) as http:
            # pocketsphinx's live cepstral mean starts from its prior, so the first utterance after
            # start decodes worse (the same WAV: "blue bread" first, "the red jar" after): refused as
            # unsure, "say it again", and the person says it again. Nothing moves on a refusal.
            asked = await spoken(http, tmp_path, "robot give me the red jar on the left")
            if asked["decision"] == "refused":
                assert asked["refusal"] == "unsure" and c.state is Core.IDLE, asked
                asked = await spoken(http, tmp_path, "robot give me the red jar on the left")
            assert asked["decision"] == "pending", asked
            pending = asked["pending"]
            assert isinstance(pending, dict) and pending["command"] == "give"
            assert c.state is Core.IDLE  # nothing moves before the yes
            yes = await spoken(http, tmp_path, "yes")
            assert yes["decision"] == "confirmed", yes
            await wait_until(c, lambda: c.state is GiveState.WAITING_OPEN, "at the person")
            run = next(f for f in c.flows if isinstance(f, GiveFlow)).run
            assert run is not None and run.target is not None
            # The left one of the two red jars (the person faces -x: their left is -y): it was chosen
            # where it stood, and it is the one in the fingers now, the other still on the table.
            left, right = RED_JAR.xy, SECOND_RED_JAR.xy
            assert np.linalg.norm(run.target.position[:2] - left) < 0.02
            assert run.truth["true_object"] == "red jar" and run.truth["position_error_m"] < 0.02
            jars = [o for o in daemon.driver.truth.objects() if o.name == "red jar"]  # type: ignore[attr-defined]
            held = next(o for o in jars if o.body == run.truth["true_body"])
            other = next(o for o in jars if o.body != run.truth["true_body"])
            assert held.centre[2] > 0.05 and np.linalg.norm(other.centre[:2] - right) < 0.01
            status = (await http.get("/api/v1/status")).json()
            assert status["give"]["object"] == "red jar" and status["give"]["stage"] == "waiting_open"
            # "release" (an open phrase): a bare "robot open" sounds close enough to "robot no" that the
            # gates refuse it as unsure with this voice (no_margin), and nothing opens on an unsure word.
            asked_open = await spoken(http, tmp_path, "robot release")
            assert asked_open["decision"] == "pending", asked_open
            assert (await spoken(http, tmp_path, "yes"))["decision"] == "confirmed"
            await wait_until(c, lambda: c.state is Core.IDLE, "home")
            assert daemon.driver.arm.gripper().result is not GripResult.HOLDING
            done = next(f for f in c.flows if isinstance(f, GiveFlow)).last
            assert done is not None and done.handed_over and done.command.source.value == "speech"
    finally:
        await server.stop()
        await daemon.stop()
