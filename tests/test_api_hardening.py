"""The API's edge, attacked as a hostile web page, a DNS-rebinding page and a hostile client would,
against real uvicorn on a loopback port: foreign Origin and Host, text/plain and bodiless POSTs, bodies
too large (sent without a token, over a raw socket), a 1 MiB header, slowloris connections, and the
e-stop's latency on the real sim daemon while all of that runs at once (issue 7, findings 1 and 2)."""

from __future__ import annotations

import asyncio
import base64
import contextlib
import json
import os
import resource
import socket
import statistics
import threading
import time
from collections.abc import AsyncIterator, Callable
from pathlib import Path
from typing import Any

import httpx
import pytest
import pytest_asyncio
from websockets.asyncio.client import connect as ws_connect

from api.app import create_app
from api.edge import HEAD_TIMEOUT_S, MAX_JSON_BYTES, EdgeRules, parse_authority, parse_origin
from api.routes.inputs import MAX_WAV_BYTES
from api.server import ApiServer
from feedd.config import load_config, parse_config
from feedd.daemon import Daemon
from feedd.errors import ConfigError
from feedd.flows import State
from tests.test_api_unit import FakeDaemon, Served, make_config, served_factory  # noqa: F401

JSON = {"Content-Type": "application/json"}
EVIL = "http://evil.example"
OP_TOKEN = "operator-secret-0123456789"
VIEW_TOKEN = "viewer-secret-0123456789"


@pytest_asyncio.fixture
async def serve(served_factory: Any) -> Any:  # noqa: F811 - the fixture imported above
    """Real uvicorn on 127.0.0.1:0 in front of the small fake daemon of test_api_unit."""
    return served_factory


def nothing_moved(served: Served) -> None:
    controller = served.daemon.controller
    assert controller.state is State.IDLE and controller.meal_id is None


# ---------------------------------------------------------------------------------- raw-socket helpers


def _connect(port: int, timeout: float = 10.0) -> socket.socket:
    sock = socket.create_connection(("127.0.0.1", port), timeout=timeout)
    return sock


def _read_response(sock: socket.socket) -> bytes:
    """Everything until the server closes (or the head and Content-Length of the body)."""
    data = b""
    while True:
        try:
            chunk = sock.recv(65536)
        except (ConnectionResetError, TimeoutError):
            return data
        if not chunk:
            return data
        data += chunk
        head, sep, body = data.partition(b"\r\n\r\n")
        if sep:
            for line in head.split(b"\r\n")[1:]:
                name, _, value = line.partition(b":")
                if name.strip().lower() == b"content-length" and len(body) >= int(value):
                    return data


def _status(response: bytes) -> int:
    return int(response.split(b" ", 2)[1]) if response.startswith(b"HTTP/1.1 ") else 0


def _json_body(response: bytes) -> dict[str, Any]:
    return dict(json.loads(response.partition(b"\r\n\r\n")[2]))


def upload(port: int, head: str, total: int, *, chunked: bool = False) -> tuple[bytes, int, float]:
    """Send ``head`` then up to ``total`` body bytes while reading; returns (response, bytes sent, s).

    The response is read on another thread, so it is seen as soon as the server answers, however much
    of the body is still to send.
    """
    sock = _connect(port)
    sock.sendall(head.encode())
    answer: list[bytes] = []
    answered = threading.Event()

    def reader() -> None:
        answer.append(_read_response(sock))
        answered.set()

    thread = threading.Thread(target=reader, daemon=True)
    thread.start()
    started = time.monotonic()
    piece = b"[" + b"1," * 32767 + b"1"  # 64 KiB of JSON-ish text
    sent = 0
    try:
        while sent < total and not answered.is_set():
            data = piece if not chunked else f"{len(piece):x}\r\n".encode() + piece + b"\r\n"
            sock.sendall(data)
            sent += len(piece)
    except OSError:
        pass  # the server closed the connection: the rest of the upload is refused
    answered.wait(10.0)
    elapsed = time.monotonic() - started
    sock.close()
    thread.join(1.0)
    return (answer[0] if answer else b""), sent, elapsed


def raw_websocket(port: int, host: str) -> list[tuple[int, bytes]]:
    """A WebSocket handshake with any Host (a client library sets its own); the frames until close."""
    with _connect(port) as sock:
        key = base64.b64encode(os.urandom(16)).decode()
        sock.sendall(
            f"GET /api/v1/ws HTTP/1.1\r\nHost: {host}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
            f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n".encode()
        )
        data = b""
        while b"\r\n\r\n" not in data:
            data += sock.recv(4096)
        assert b" 101 " in data.split(b"\r\n", 1)[0], data
        data = data.partition(b"\r\n\r\n")[2]
        frames: list[tuple[int, bytes]] = []
        while not frames or frames[-1][0] != 0x8:
            while len(data) < 2 or len(data) < _frame_size(data):
                chunk = sock.recv(4096)
                if not chunk:
                    return frames
                data += chunk
            size = _frame_size(data)
            header = 4 if data[1] & 0x7F == 126 else 2
            frames.append((data[0] & 0x0F, data[header:size]))
            data = data[size:]
        return frames


def _frame_size(data: bytes) -> int:
    """The size of the unmasked server frame at the start of ``data`` (payloads under 64 KiB)."""
    length = data[1] & 0x7F
    if length == 126:
        return 4 + int.from_bytes(data[2:4], "big") if len(data) >= 4 else 1 << 30
    return 2 + length


def rss_bytes() -> int:
    with open("/proc/self/status") as status:
        for line in status:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) * 1024
    return 0


# ----------------------------------------------------------------------------------- 1. web pages


async def test_a_page_of_another_origin_cannot_start_a_meal_or_go(serve: Any) -> None:
    served = await serve()
    async with served.client() as http:
        # what fetch(..., {mode: "no-cors", method: "POST", body: "..."}) sends: Origin and text/plain
        for command in ("start_meal", "go"):
            r = await http.post(
                f"/api/v1/commands/{command}",
                content=b'{"args": {}}',
                headers={"Origin": EVIL, "Content-Type": "text/plain;charset=UTF-8"},
            )
            assert r.status_code == 403, r.text
            assert r.json()["code"] == "origin_refused" and "allowed_origins" in r.json()["message"]
            assert r.headers["connection"] == "close"
        # even with the right type, and from a file or a sandboxed frame (Origin: null)
        for origin in (EVIL, "null", f"http://127.0.0.1:{served.server.port + 1}", "http://localhost"):
            r = await http.post("/api/v1/commands/start_meal", headers={**JSON, "Origin": origin})
            assert r.status_code == 403 and r.json()["code"] == "origin_refused", origin
        # a page's <img> of the camera sends no Origin, but the browser marks it cross-site
        served.daemon.driver.cameras["scene"].produce(1.0)
        headers = {"Sec-Fetch-Site": "cross-site", "Sec-Fetch-Mode": "no-cors", "Sec-Fetch-Dest": "image"}
        r = await http.get("/api/v1/cameras/scene/latest.jpg", headers=headers)
        assert r.status_code == 403 and r.json()["code"] == "origin_refused"
        # a link followed to the dashboard is a navigation, which shows the page to the user only
        nav = {"Sec-Fetch-Site": "cross-site", "Sec-Fetch-Mode": "navigate"}
        assert (await http.get("/", headers=nav)).status_code == 200
        text = (await http.get("/metrics")).text
    nothing_moved(served)
    assert 'feedd_api_refusals_total{code="origin_refused"}' in text


async def test_the_dashboards_own_origin_and_scripts_without_origin_are_served(serve: Any) -> None:
    served = await serve()
    own = f"http://127.0.0.1:{served.server.port}"
    async with served.client() as http:
        r = await http.post("/api/v1/commands/start_meal", headers={**JSON, "Origin": own})
        assert r.status_code == 200, r.text
        same = {"Origin": own, "Sec-Fetch-Site": "same-origin"}
        assert (await http.get("/api/v1/status", headers=same)).status_code == 200
        assert (await http.post("/api/v1/commands/go", headers=JSON)).status_code == 200  # curl: no Origin
    assert served.daemon.controller.state is State.ACQUIRING


async def test_text_plain_form_and_bodiless_posts_are_refused_415(serve: Any) -> None:
    served = await serve()
    async with served.client() as http:
        for headers, body in [
            ({"Content-Type": "text/plain"}, b'{"args": {"food": "rice"}}'),
            ({"Content-Type": "application/x-www-form-urlencoded"}, b"args=1"),
            ({"Content-Type": "multipart/form-data; boundary=x"}, b"--x--"),
            ({}, b""),  # bodiless, no type: what a <form> or sendBeacon can do
        ]:
            r = await http.post("/api/v1/commands/start_meal", content=body, headers=headers)
            assert r.status_code == 415, (headers, r.text)
            assert r.json()["code"] == "unsupported_media_type" and "application/json" in r.json()["message"]
        for method, path in [("PATCH", "/api/v1/settings"), ("PUT", "/api/v1/profiles/x")]:
            r = await http.request(
                method, path, content=b'{"max_rescoops": 1}', headers={"Content-Type": "text/plain"}
            )
            assert r.status_code == 415, r.text
        wav_as_json = await http.post("/api/v1/speech/audio", content=b"RIFF", headers=JSON)
        assert wav_as_json.status_code == 415 and "audio/wav" in wav_as_json.json()["message"]
        nothing_moved(served)
        assert served.daemon.controller.settings.max_rescoops == 3
        # with the header, an empty body and {} are both taken
        assert (await http.post("/api/v1/commands/start_meal", headers=JSON)).status_code == 200
        r = await http.post(
            "/api/v1/commands/go", content=b"{}", headers={"Content-Type": "application/json; charset=utf-8"}
        )
        assert r.status_code == 200, r.text
    assert served.daemon.controller.state is State.ACQUIRING


async def test_a_dns_rebinding_page_cannot_read_status_or_the_camera(serve: Any) -> None:
    served = await serve()
    port = served.server.port
    served.daemon.driver.cameras["scene"].produce(1.0)
    async with served.client() as http:
        for host in (
            "evil.example",
            f"evil.example:{port}",
            f"127.0.0.1:{port + 1}",
            "localhost",
            "127.0.0.1.evil.example",
        ):
            for path in (
                "/api/v1/status",
                "/api/v1/cameras/scene/latest.jpg",
                "/api/v1/cameras/scene/stream",
                "/metrics",
                "/",
            ):
                r = await http.get(path, headers={"Host": host})
                assert r.status_code == 403, (host, path, r.status_code)
                assert r.json()["code"] == "host_refused"
        # the names of this machine are answered
        for host in (f"localhost:{port}", f"127.0.0.1:{port}"):
            assert (await http.get("/api/v1/status", headers={"Host": host})).status_code == 200
    frames = await asyncio.to_thread(raw_websocket, port, f"evil.example:{port}")
    assert json.loads(frames[0][1])["code"] == "host_refused"
    assert frames[-1][0] == 0x8 and int.from_bytes(frames[-1][1][:2], "big") == 4403


async def test_allowed_hosts_and_origins_from_the_config(serve: Any) -> None:
    served = await serve(allowed_hosts=["robot.example"], allowed_origins=["https://tablet.example"])
    async with served.client() as http:
        proxied = {"Host": "robot.example"}  # as a TLS proxy forwards it
        assert (await http.get("/api/v1/status", headers=proxied)).status_code == 200
        own = {**proxied, **JSON, "Origin": "http://robot.example"}
        assert (await http.post("/api/v1/commands/start_meal", headers=own)).status_code == 200
        tablet = {**JSON, "Origin": "https://tablet.example"}
        assert (await http.post("/api/v1/commands/go", headers=tablet)).status_code == 200
        other = {**JSON, "Origin": "https://tablet.example:8443"}
        assert (await http.post("/api/v1/commands/estop", headers=other)).status_code == 403
    with pytest.raises(ConfigError, match=r"api\.allowed_origins\[0\]"):
        EdgeRules.from_config(
            make_config(Path("/tmp"), allowed_origins=["tablet.example"]).api,
            served.server.app.state.ctx.access,
        )


def test_hosts_and_origins_are_parsed_strictly() -> None:
    assert parse_authority("[::1]:8000") == ("[::1]", 8000)
    assert parse_authority("Robot.Example") == ("robot.example", None)
    for bad in ("a b", "x:0", "x:99999", "[zz]:1", "host:", "user@host", "h/p", ""):
        assert parse_authority(bad) is None, bad
    assert parse_origin("https://x:443") == ("https", ("x", None))
    for bad in ("null", "file://", "ws://x", "x", "http://"):
        assert parse_origin(bad) is None, bad


async def test_a_websocket_of_another_origin_cannot_command(serve: Any) -> None:
    served = await serve()
    url = served.ws_url
    async with ws_connect(url, origin=EVIL) as ws:  # type: ignore[arg-type]
        frame = json.loads(await ws.recv())
        with contextlib.suppress(Exception):
            await ws.send(json.dumps({"type": "command", "command": "start_meal"}))
        await ws.wait_closed()
    assert frame["type"] == "error" and frame["code"] == "origin_refused"
    assert ws.close_code == 4403 and ws.close_reason == "origin_refused"
    nothing_moved(served)
    # the dashboard's own origin, and a local script without Origin, get the snapshot
    for origin in (f"http://127.0.0.1:{served.server.port}", None):
        async with ws_connect(url, origin=origin) as ws:  # type: ignore[arg-type]
            assert json.loads(await ws.recv())["type"] == "snapshot"


async def test_a_proxy_in_front_of_a_daemon_without_tokens_is_refused(serve: Any) -> None:
    served = await serve()
    async with served.client() as http:
        r = await http.get("/api/v1/status", headers={"X-Forwarded-For": "192.168.1.20"})
        assert r.status_code == 403 and r.json()["code"] == "proxy_needs_tokens"
    tokened = await serve(operator_tokens=[OP_TOKEN])
    async with tokened.client(OP_TOKEN) as http:
        assert (
            await http.get("/api/v1/status", headers={"X-Forwarded-For": "192.168.1.20"})
        ).status_code == 200


# ------------------------------------------------------------------------------ 2. hostile clients


async def test_a_large_body_without_a_token_is_refused_before_it_is_read(serve: Any) -> None:
    served = await serve(operator_tokens=[OP_TOKEN], viewer_tokens=[VIEW_TOKEN])
    port = served.server.port
    total = 50 * 1024 * 1024
    head = (
        f"POST /api/v1/commands/start_meal HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\n"
        f"Content-Type: application/json\r\nContent-Length: {total}\r\n\r\n"
    )
    before = rss_bytes()
    response, sent, elapsed = await asyncio.to_thread(upload, port, head, total)
    grown = rss_bytes() - before
    print(
        f"\n50 MB without a token: {_status(response)} after {sent / 1e6:.1f} MB sent, "
        f"{elapsed * 1000:.0f} ms; RSS +{grown / 1e6:.1f} MB"
    )
    assert _status(response) == 401 and _json_body(response)["code"] == "unauthorized"
    assert sent < total / 4  # answered (and closed) long before the upload could finish
    assert grown < 20e6

    # with a token the size is the limit: Content-Length too large is refused at once ...
    big = head.replace("Content-Type", f"Authorization: Bearer {VIEW_TOKEN}\r\nContent-Type")
    response, sent, _ = await asyncio.to_thread(upload, port, big, total)
    assert _status(response) == 413 and _json_body(response)["code"] == "body_too_large" and sent < total / 4
    # ... and a chunked body (no length) is read up to the cap only
    chunked = big.replace(f"Content-Length: {total}", "Transfer-Encoding: chunked")
    response, sent, _ = await asyncio.to_thread(upload, port, chunked, total, chunked=True)
    assert _status(response) == 413 and sent < total / 4
    assert f"{MAX_JSON_BYTES} bytes" in _json_body(response)["message"]
    nothing_moved(served)


async def test_an_oversized_wav_is_refused_at_the_cap_not_after_reading_it(serve: Any) -> None:
    served = await serve(operator_tokens=[OP_TOKEN])
    port = served.server.port
    head = (
        f"POST /api/v1/speech/audio HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\n"
        f"Authorization: Bearer {OP_TOKEN}\r\nContent-Type: audio/wav\r\nTransfer-Encoding: chunked\r\n\r\n"
    )
    response, sent, _ = await asyncio.to_thread(upload, port, head, 40 * MAX_WAV_BYTES, chunked=True)
    assert _status(response) == 413, response[:200]
    assert sent < 10 * MAX_WAV_BYTES
    length = head.replace("Transfer-Encoding: chunked", f"Content-Length: {MAX_WAV_BYTES + 1}")
    response, _sent, _ = await asyncio.to_thread(
        upload, port, length, MAX_WAV_BYTES + 1
    )  # refused on its length
    assert _status(response) == 413 and f"not {MAX_WAV_BYTES + 1}" in _json_body(response)["message"]


async def test_a_1_mib_header_is_refused_and_the_server_goes_on(serve: Any) -> None:
    served = await serve()
    port = served.server.port

    def send_big_header() -> tuple[bytes, float]:
        sock = _connect(port)
        started = time.monotonic()
        with contextlib.suppress(OSError):
            sock.sendall(
                f"GET /api/v1/status HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nX-Pad: ".encode()
                + b"a" * (1 << 20)
                + b"\r\n\r\n"
            )
        response = _read_response(sock)
        sock.close()
        return response, time.monotonic() - started

    response, elapsed = await asyncio.to_thread(send_big_header)
    assert _status(response) in (400, 431) or response == b"", response[:200]  # refused, never a 200
    assert elapsed < 2.0
    async with served.client() as http:
        assert (await http.get("/api/v1/status")).status_code == 200


async def test_slow_and_idle_connections_are_dropped(serve: Any, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr("api.edge.BODY_TIMEOUT_S", 2.0)  # the head deadline is the real one
    served = await serve()
    port = served.server.port

    def hold(kind: str) -> float:
        """How long the server kept this connection open (s)."""
        sock = _connect(port, timeout=HEAD_TIMEOUT_S + 10)
        started = time.monotonic()
        request = f"GET /api/v1/status HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\n\r\n".encode()
        sock.settimeout(0.4)
        try:
            if kind == "kept_alive":  # one request, then a trickled second head
                sock.sendall(request)
                time.sleep(0.2)
                sock.recv(65536)
                started = time.monotonic()
            if kind == "slow_body":
                sock.sendall(
                    f"POST /api/v1/commands/go HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\n"
                    "Content-Type: application/json\r\nContent-Length: 100\r\n\r\n{".encode()
                )
            for index in range(200):
                if kind in ("slowloris", "kept_alive"):
                    sock.sendall(request[index % len(request) : index % len(request) + 1])
                elif kind == "slow_body":
                    sock.sendall(b" ")
                with contextlib.suppress(TimeoutError):
                    if sock.recv(65536) == b"":
                        break
        except OSError:
            pass
        finally:
            sock.close()
        return time.monotonic() - started

    kinds = ["idle", "slowloris", "kept_alive", "slow_body"]
    held = dict(zip(kinds, await asyncio.gather(*(asyncio.to_thread(hold, k) for k in kinds)), strict=True))
    print(f"\nconnections held (s): {held}")
    for kind in ("idle", "slowloris", "kept_alive"):
        assert HEAD_TIMEOUT_S - 0.5 < held[kind] < HEAD_TIMEOUT_S + 2.0, held
    assert held["slow_body"] < 2.0 + 2.0, held
    nothing_moved(served)


# --------------------------------------------------------------------------- the e-stop under attack


@pytest_asyncio.fixture
async def sim_api(tmp_path: Path) -> AsyncIterator[tuple[Daemon, ApiServer]]:
    """The real sim daemon at real time (as `feedd run`), with tokens, served on a loopback port."""
    data = load_config(environ={}).model_dump(mode="json")
    data["store"]["data_dir"] = str(tmp_path)
    data["inputs"]["udp"]["enabled"] = False
    data["api"] = {**data["api"], "port": 0, "operator_tokens": [OP_TOKEN]}
    daemon = Daemon(parse_config(data, origin="test"), data_dir=tmp_path)
    await daemon.start()
    server = ApiServer(create_app(daemon), "127.0.0.1", 0)
    await server.start()
    try:
        yield daemon, server
    finally:
        await server.stop()
        await daemon.stop()


class Attacks:
    """Hostile clients on threads (blocking sockets), each repeating its attack until stopped."""

    def __init__(self, port: int) -> None:
        self.port = port
        self.stop = threading.Event()
        self.threads: list[threading.Thread] = []
        self.held: list[socket.socket] = []

    def _loop(self, attack: Callable[[], None]) -> None:
        while not self.stop.is_set():
            with contextlib.suppress(OSError):
                attack()

    def start(self, name: str, attack: Callable[[], None], copies: int = 1) -> None:
        for _ in range(copies):
            thread = threading.Thread(target=self._loop, args=(attack,), name=name, daemon=True)
            thread.start()
            self.threads.append(thread)

    def big_body_without_token(self) -> None:
        head = (
            f"POST /api/v1/commands/start_meal HTTP/1.1\r\nHost: 127.0.0.1:{self.port}\r\n"
            f"Content-Type: application/json\r\nContent-Length: {142 * 1024 * 1024}\r\n\r\n"
        )
        upload(self.port, head, 142 * 1024 * 1024)

    def oversized_wav(self) -> None:
        head = (
            f"POST /api/v1/speech/audio HTTP/1.1\r\nHost: 127.0.0.1:{self.port}\r\n"
            f"Authorization: Bearer {OP_TOKEN}\r\nContent-Type: audio/wav\r\n"
            "Transfer-Encoding: chunked\r\n\r\n"
        )
        upload(self.port, head, 8 * MAX_WAV_BYTES, chunked=True)

    def huge_header(self) -> None:
        with _connect(self.port) as sock, contextlib.suppress(OSError):
            sock.sendall(
                f"GET /api/v1/status HTTP/1.1\r\nHost: 127.0.0.1:{self.port}\r\nX-Pad: ".encode()
                + b"a" * (1 << 20)
            )
            _read_response(sock)

    def slowloris(self) -> None:
        with _connect(self.port, timeout=1.0) as sock:
            for byte in b"GET /api/v1/status HTTP/1.1\r\nHost: x\r\n" * 10:
                if self.stop.is_set():
                    return
                sock.sendall(bytes([byte]))
                time.sleep(0.3)

    def open_idle(self, count: int) -> None:
        for _ in range(count):
            with contextlib.suppress(OSError):
                self.held.append(_connect(self.port))

    def close(self) -> None:
        self.stop.set()
        for thread in self.threads:
            thread.join(5.0)
        for sock in self.held:
            sock.close()


def estop_latencies(port: int, count: int, gap_s: float) -> list[float]:
    """Each e-stop on a fresh connection (as a panicking caregiver's client would), in seconds."""
    latencies = []
    with httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=10.0) as http:
        for _ in range(count):
            started = time.monotonic()
            r = http.post(
                "/api/v1/commands/estop",
                headers={**JSON, "Authorization": f"Bearer {OP_TOKEN}", "Connection": "close"},
            )
            latencies.append(time.monotonic() - started)
            assert r.status_code == 200 and r.json()["accepted"] is True, r.text
            time.sleep(gap_s)
    return latencies


@pytest.mark.sim
async def test_the_estop_is_served_while_every_attack_runs(sim_api: tuple[Daemon, ApiServer]) -> None:
    daemon, server = sim_api
    port = server.port
    soft, _hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    attacks = Attacks(port)
    try:
        attacks.start("big body", attacks.big_body_without_token, copies=2)
        attacks.start("wav", attacks.oversized_wav)
        attacks.start("header", attacks.huge_header)
        attacks.start("slowloris", attacks.slowloris, copies=20)
        attacks.open_idle(min(300, soft // 4))
        await asyncio.sleep(0.5)
        latencies = await asyncio.to_thread(estop_latencies, port, 15, 0.05)
    finally:
        await asyncio.to_thread(attacks.close)
    ms = sorted(1000 * x for x in latencies)
    print(
        f"\ne-stop under every attack at once: median {statistics.median(ms):.1f} ms, "
        f"p90 {ms[int(0.9 * (len(ms) - 1))]:.1f} ms, max {ms[-1]:.1f} ms (n={len(ms)}); "
        "bench/bench_api_attacks.py has the figures per attack"
    )
    assert max(latencies) < 1.0  # generous: the machine is shared; the bench has the real figure
    assert daemon.controller.state is State.ESTOPPED and daemon.driver.arm.halted
