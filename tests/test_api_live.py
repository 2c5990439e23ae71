"""The API on a real daemon (the PyBullet sim in lockstep, the real meal log), served by uvicorn on a
loopback port: commands and their 409/422 answers on the real state machine, the settings lock while
the arm really moves, and one real simulated bite watched over the WebSocket while a second client
stops reading."""

from __future__ import annotations

import asyncio
import base64
import itertools
import json
import os
import re
import shutil
import socket
import subprocess
import time
from collections.abc import AsyncIterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import httpx
import numpy as np
import pytest
import pytest_asyncio
from websockets.asyncio.client import connect as ws_connect

from api.app import create_app
from api.context import ApiContext
from api.server import ApiServer
from feedd.config import Config, load_config, parse_config
from feedd.daemon import Daemon
from feedd.events import Event, EventKind

pytestmark = [pytest.mark.sim, pytest.mark.asyncio(loop_scope="module")]

JSON = {"Content-Type": "application/json"}  # every POST says it is JSON, even without a body
BITE_WAIT_S = 200.0  # a safety net for a stuck run (below pytest-timeout), not a timing assertion


def live_config(data_dir: Path, **api: Any) -> Config:
    data = load_config(environ={}).model_dump(mode="json")
    data["driver"]["realtime"] = False
    # The scoop replayed at full speed and a lenient spoon check: a bite in seconds, not minutes.
    data["meal"].update(spoon_threshold=0.99, scoop_speed_factor=1.0, speed_far_mps=0.25, speed_near_mps=0.15)
    data["store"]["data_dir"] = str(data_dir)
    data["api"] = {**data["api"], "host": "127.0.0.1", "port": 0, **api}
    return parse_config(data, origin="test")


@dataclass
class Live:
    daemon: Daemon
    server: ApiServer
    published: list[Event]

    @property
    def base(self) -> str:
        return f"http://127.0.0.1:{self.server.port}"

    @property
    def ctx(self) -> ApiContext:
        ctx = self.server.app.state.ctx
        assert isinstance(ctx, ApiContext)
        return ctx

    def http(self) -> httpx.AsyncClient:
        return httpx.AsyncClient(base_url=self.base, timeout=30.0)


@pytest_asyncio.fixture(scope="module", loop_scope="module")
async def live(tmp_path_factory: pytest.TempPathFactory) -> AsyncIterator[Live]:
    data_dir = tmp_path_factory.mktemp("live-data")
    daemon = Daemon(live_config(data_dir), data_dir=data_dir)
    await daemon.start()
    published: list[Event] = []
    detach = daemon.bus.listen(published.append)
    server = ApiServer(create_app(daemon), "127.0.0.1", 0)
    await server.start()
    try:
        yield Live(daemon, server, published)
    finally:
        detach()
        await server.stop()
        await daemon.stop()


async def wait_event(ws: Any, frames: list[dict[str, Any]], kind: str) -> dict[str, Any]:
    """Read frames into ``frames`` until an event of ``kind`` arrives."""
    deadline = time.monotonic() + BITE_WAIT_S
    while time.monotonic() < deadline:
        try:
            frame = json.loads(await asyncio.wait_for(ws.recv(), max(0.1, deadline - time.monotonic())))
        except TimeoutError:
            break
        frames.append(frame)
        if frame["type"] == "event" and frame["kind"] == kind:
            return dict(frame["data"])
    raise AssertionError(f"no {kind} event in time; states seen {_states_seen(frames)[-8:]}")


def _states_seen(frames: list[dict[str, Any]]) -> list[str]:
    return [f["data"]["state"] for f in frames if f["type"] == "event" and f["kind"] == "state"]


async def wait_state(
    ws: Any, frames: list[dict[str, Any]], wanted: set[str], *, meal_open: bool | None = None
) -> str:
    """Read frames into ``frames`` until a state event enters one of ``wanted``."""
    deadline = time.monotonic() + BITE_WAIT_S
    while time.monotonic() < deadline:
        try:
            frame = json.loads(await asyncio.wait_for(ws.recv(), deadline - time.monotonic()))
        except TimeoutError:
            break
        frames.append(frame)
        if frame["type"] == "event" and frame["kind"] == "state":
            state = frame["data"]["state"]
            if state == "fault":
                raise AssertionError(f"the daemon faulted: {frame['data']}")
            if state in wanted and (meal_open is None or (frame["data"]["meal_id"] is not None) == meal_open):
                return str(state)
    faults = [f["data"] for f in frames if f["type"] == "event" and f["kind"] == "fault"]
    raise AssertionError(
        f"no state in {wanted} in time; states seen {_states_seen(frames)[-8:]}, faults {faults[-3:]}"
    )


async def open_stalled_websocket(port: int) -> socket.socket:
    """A WebSocket client that completes the handshake and then never reads again."""
    loop = asyncio.get_running_loop()
    sock = socket.socket()
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 2048)  # fill up fast
    sock.setblocking(False)
    await loop.sock_connect(sock, ("127.0.0.1", port))
    key = base64.b64encode(os.urandom(16)).decode()
    request = (
        f"GET /api/v1/ws HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
        f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n"
    )
    await loop.sock_sendall(sock, request.encode())
    head = b""
    while b"\r\n\r\n" not in head:
        head += await loop.sock_recv(sock, 1)
    assert b" 101 " in head.split(b"\r\n", 1)[0], head
    return sock


async def test_commands_the_state_does_not_take_answer_409_with_reason(live: Live) -> None:
    async with live.http() as http:
        go = await http.post("/api/v1/commands/go", headers=JSON)
        assert go.status_code == 409
        assert go.json()["code"] == "command_refused" and "start a meal" in go.json()["message"]
        reset = await http.post("/api/v1/commands/reset", headers=JSON)
        assert reset.status_code == 409 and reset.json()["result"]["state_after"] == "idle"
        select = await http.post("/api/v1/commands/select", headers=JSON)
        assert select.status_code == 409 and select.json()["code"] == "not_available"
        # open with nothing in the hand: refused with its reason, nothing moves
        opened = await http.post("/api/v1/commands/open", headers=JSON)
        assert opened.status_code == 409 and opened.json()["message"]
        assert (await http.post("/api/v1/commands/go", json={"args": "now"})).status_code == 422
        bad = await http.patch("/api/v1/settings", json={"speed_near_mps": 0.2, "speed_far_mps": 0.1})
        assert bad.status_code == 422 and bad.json()["code"] == "config_invalid"
        status = (await http.get("/api/v1/status")).json()
    assert status["state"] == "idle" and status["moving"] is False and status["waiting_for"] == "start a meal"
    assert set(status["health"]["cameras"]) == {"scene", "spoon", "workspace"}


async def test_a_transcript_and_a_switch_press_over_http_reach_the_router(live: Live) -> None:
    async with live.http() as http:
        unclear = await http.post("/api/v1/speech/transcript", json={"text": "what a lovely day"})
        assert unclear.status_code == 200
        assert unclear.json()["understood"] is False and unclear.json()["reason"]
        assert (await http.post("/api/v1/speech/transcript", json={"text": ""})).status_code == 422
        # A motion read back: nothing reaches the router until it is confirmed (confirm_motion is on).
        spoken = await http.post("/api/v1/speech/transcript", json={"text": "next please"})
        assert spoken.json()["decision"] == "pending" and spoken.json()["command"] is None
        assert spoken.json()["pending"]["command"] == "go"
        status = (await http.get("/api/v1/status")).json()
        assert status["health"]["inputs"]["speech"]["pending"]["command"]["command"] == "go"
        confirmed = await http.post("/api/v1/speech/confirm", json={"accept": True})
        command = confirmed.json()["command"]
        assert command["command"] == "go" and command["source"] == "speech"
        assert command["accepted"] is False and "start a meal" in command["reason"]
        nothing = await http.post("/api/v1/speech/confirm", json={"accept": True})
        assert nothing.json()["decision"] == "refused" and nothing.json()["command"] is None
        recent = (await http.get("/api/v1/status")).json()["health"]["inputs"]["speech"]["recent"]
        assert [e["decision"] for e in recent][-3:] == ["pending", "confirmed", "refused"]
        assert (await http.post("/api/v1/switch/press", json={"switch": "main"})).status_code == 200
        await live.daemon.controller.timers.sleep(0.2)  # a short press, in clock time
        released = await http.post("/api/v1/switch/release", json={"switch": "main"})
        command = released.json()["command"]
        assert command["command"] == "go" and command["source"] == "switch"
        assert live.daemon.controller.state.value == "idle"
        garbage = await http.post("/api/v1/speech/audio", content=b"RIFF not a wav", headers=WAV)
        assert garbage.status_code == 422 and garbage.json()["code"] == "bad_input"


WAV = {"Content-Type": "audio/wav"}


@pytest.mark.skipif(shutil.which("espeak-ng") is None, reason="espeak-ng (Debian package) is not installed")
async def test_a_spoken_wav_over_http_is_recognised_into_a_command(live: Live, tmp_path: Path) -> None:
    wav = tmp_path / "next.wav"
    speak = ["espeak-ng", "-v", "en-us", "-w", str(wav), "robot ready"]
    await asyncio.to_thread(subprocess.run, speak, check=True)
    async with live.http() as http:
        heard = await http.post("/api/v1/speech/audio", content=wav.read_bytes(), headers=WAV)
    assert heard.status_code == 200, heard.text
    assert heard.json()["understood"] is True, heard.json()
    assert heard.json()["decision"] == "pending", heard.json()  # read back, waiting for a yes
    assert heard.json()["pending"]["command"] == "go"
    # Decoding holds the GIL in pocketsphinx's binding; the control loop must still have fed the
    # driver's watchdog throughout (one whole-utterance call once tripped it and faulted the daemon).
    assert live.daemon.controller.state.value == "idle", live.daemon.controller.status().get("fault")


async def flood_telemetry(live: Live, count: int = 4000, size: int = 2000) -> None:
    """Telemetry beyond what the socket buffers of a stalled client can hold (8 MB).

    The flood yields after every event, as the daemon's own publishers do between ticks: in bursts
    of 50 this test's loop (server, both clients and the control loop in one) starved the control
    loop past the driver's 0.25 s watchdog on CI's loaded machine, a fault of the test, not the
    daemon."""
    for index in range(count):
        live.daemon.bus.publish(EventKind.MOTION, motion="load_test", index=index, padding="x" * size)
        await asyncio.sleep(0)


async def test_a_real_bite_over_the_websocket_while_a_client_stalls(live: Live) -> None:
    stalled = await open_stalled_websocket(live.server.port)
    frames: list[dict[str, Any]] = []
    try:
        async with (
            ws_connect(f"ws://127.0.0.1:{live.server.port}/api/v1/ws", max_size=None) as ws,
            live.http() as http,
        ):
            snapshot = json.loads(await ws.recv())
            assert snapshot["type"] == "snapshot" and snapshot["status"]["state"] == "idle"
            first_seq = snapshot["seq"]
            ticks_before = live.daemon.controller.tick_count
            await flood_telemetry(live)

            r = await http.post("/api/v1/commands/start_meal", json={"args": {"food": "rice"}})
            assert r.status_code == 200, [e.data for e in live.published if e.kind is EventKind.FAULT]
            # The arm really moves now: settings are locked. Asked at once: the WebSocket's frames
            # still carry the flood, and by the time it shows "calibrating" the calibration may be over.
            locked = await http.patch("/api/v1/settings", json={"max_rescoops": 2})
            assert locked.status_code == 409 and locked.json()["code"] == "robot_moving", (
                locked.json(),
                live.daemon.controller.state,
            )
            assert await wait_state(ws, frames, {"calibrating"}) == "calibrating"
            await wait_state(ws, frames, {"idle"}, meal_open=True)

            await ws.send(json.dumps({"type": "command", "command": "go", "ref": "go-1"}))
            await wait_event(ws, frames, "bite")
            await wait_state(ws, frames, {"idle"})
            status = (await http.get("/api/v1/status")).json()
        ticks = live.daemon.controller.tick_count - ticks_before
    finally:
        stalled.close()

    results = [f for f in frames if f["type"] == "result"]
    assert results and results[0]["ref"] == "go-1" and results[0]["result"]["accepted"] is True
    events = [f for f in frames if f["type"] == "event"]
    seqs = [e["seq"] for e in events]
    assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs) and seqs[0] > first_seq
    # every state change the bus published reached this client, in order, as a chain
    bus_states = [
        e.seq for e in live.published if e.kind is EventKind.STATE and first_seq < e.seq <= seqs[-1]
    ]
    ws_states = [e for e in events if e["kind"] == "state"]
    assert [e["seq"] for e in ws_states] == bus_states
    for before, after in itertools.pairwise(ws_states):
        assert after["data"]["previous"] == before["data"]["state"]
    visited = [e["data"]["state"] for e in ws_states]
    kinds = [e["kind"] for e in events]
    bite_at = kinds.index("bite")
    bite = events[bite_at]["data"]
    assert bite["meal_id"] == status["meal"]["meal_id"] and visited[-1] == "idle"
    # the sim's food decides whether the spoon reaches the mouth; either way the steps come in order
    delivered = bite["result"] != "no_food"
    order = ["calibrating", "acquiring", "verifying"]
    order += ["to_standoff", "approaching", "waiting_bite"] if delivered else []
    order += ["retreating"]
    assert [s for s in dict.fromkeys(visited) if s in order] == order
    assert kinds.index("scoop") < bite_at < len(kinds) - 1
    # the stalled client lost telemetry, not the daemon its pace: the bite finished meanwhile
    assert live.ctx.telemetry_dropped() > 0
    lag = _histogram(await _metrics(live), "feedd_event_loop_lag_seconds")
    print(
        f"\nbite ({bite['result']}, {bite['rescoops']} re-scoops): {ticks} control ticks, "
        f"{len(events)} events to the fast client, "
        f"{live.ctx.telemetry_dropped()} dropped for the stalled one; event-loop lag: mean "
        f"{1000 * lag['sum'] / max(lag['count'], 1):.1f} ms over {lag['count']:.0f} probes, "
        f"{100 * lag['le_0.025'] / max(lag['count'], 1):.0f} % under 25 ms"
    )


def _histogram(text: str, name: str) -> dict[str, float]:
    values = {"sum": 0.0, "count": 0.0, "le_0.025": 0.0}
    for line in text.splitlines():
        if line.startswith(name + "_sum "):
            values["sum"] = float(line.split()[1])
        elif line.startswith(name + "_count "):
            values["count"] = float(line.split()[1])
        elif line.startswith(name + '_bucket{le="0.025"}'):
            values["le_0.025"] = float(line.split()[1])
    return values


async def _metrics(live: Live) -> str:
    async with live.http() as http:
        return (await http.get("/metrics")).text


async def test_the_bite_is_in_the_log_and_the_metrics(live: Live) -> None:
    async with live.http() as http:
        meal_id = (await http.get("/api/v1/status")).json()["meal"]["meal_id"]
        await asyncio.to_thread(live.daemon.store.flush)
        meal = (await http.get(f"/api/v1/meals/{meal_id}")).json()
        meals = (await http.get("/api/v1/meals")).json()["items"]
        text = (await http.get("/metrics")).text
    assert meal["status"] == "open" and len(meal["bites"]) == 1 and meals[0]["id"] == meal_id
    assert meal["bites"][0]["bite_index"] == 1
    assert 'feedd_commands_total{code="ok",command="go",result="accepted",source="ws"} 1.0' in text
    assert re.search(r'feedd_state_duration_seconds_count\{state="verifying"\} [1-9]', text)
    assert "feedd_bites_total" in text and "feedd_perception_latency_seconds_count" in text


async def test_real_camera_frames_as_jpeg(live: Live) -> None:
    async with live.http() as http:
        r = await http.get("/api/v1/cameras/scene/latest.jpg", params={"overlay": True})
    assert r.status_code == 200 and r.headers["content-type"] == "image/jpeg"
    image = cv2.imdecode(np.frombuffer(r.content, np.uint8), cv2.IMREAD_COLOR)
    frame = live.daemon.driver.cameras["scene"].latest()
    assert frame is not None and image.shape == frame.rgb.shape


async def test_estop_while_moving_latches_until_reset(live: Live) -> None:
    async with live.http() as http:
        assert (await http.post("/api/v1/commands/go", headers=JSON)).status_code == 200
        stop = await http.post("/api/v1/commands/estop", headers=JSON)
        assert stop.status_code == 200 and stop.json()["accepted"] is True
        for _ in range(100):
            status = (await http.get("/api/v1/status")).json()
            if status["state"] == "estopped":
                break
            await asyncio.sleep(0.05)
        assert status["estopped"] is True and status["moving"] is False
        refused = await http.post("/api/v1/commands/go", headers=JSON)
        assert refused.status_code == 409 and "reset" in refused.json()["message"]
        assert (
            await http.post("/api/v1/commands/estop", headers=JSON)
        ).status_code == 200  # taken again, still latched
        assert (await http.post("/api/v1/commands/reset", headers=JSON)).json()["state_after"] == "idle"
        # settings change again once nothing moves, and a profile switch applies them
        assert (
            await http.put("/api/v1/profiles/slow", json={"settings": {"speed_far_mps": 0.2}})
        ).status_code == 200
        switched = await http.post("/api/v1/profiles/slow/activate", headers=JSON)
        assert switched.status_code == 200 and switched.json()["profile"] == "slow"
    assert live.daemon.controller.settings.speed_far_mps == 0.2
