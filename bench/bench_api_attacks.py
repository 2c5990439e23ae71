"""E-stop latency under attack: ``python bench/bench_api_attacks.py``. Prints figures, asserts nothing.

Starts ``feedd run`` as its own process (the sim at real time, loopback, an operator token so that
"without a token" means something), then for each attack: starts it from this process's threads,
sends e-stops (each on a fresh connection) and prints their latency median / p90 / max, the refusals
the daemon counted and its resident memory. Attacks: none; a 142 MB body without a token (Content-Length
set); slowloris connections; 1 MiB headers; many idle connections; oversized WAVs streamed chunked.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import re
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path

import httpx

ROOT = Path(__file__).resolve().parent.parent
TOKEN = "bench-operator-token-0123456789"
MAX_WAV_BYTES = 2 * 1024 * 1024


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def _rss_mb(pid: int) -> float:
    with open(f"/proc/{pid}/status") as status:
        for line in status:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return 0.0


def _drain(sock: socket.socket) -> None:
    with contextlib.suppress(OSError):
        while sock.recv(65536):
            pass


def _upload(port: int, head: bytes, total: int, chunked: bool, stop: threading.Event) -> None:
    with socket.create_connection(("127.0.0.1", port), timeout=5.0) as sock:
        reader = threading.Thread(target=_drain, args=(sock,), daemon=True)
        sock.sendall(head)
        reader.start()
        piece = b"1" * 65536
        frame = f"{len(piece):x}\r\n".encode() + piece + b"\r\n" if chunked else piece
        sent = 0
        with contextlib.suppress(OSError):
            while sent < total and reader.is_alive() and not stop.is_set():
                sock.sendall(frame)
                sent += len(piece)


class Attack:
    def __init__(self, port: int) -> None:
        self.port = port
        self.stop = threading.Event()
        self.threads: list[threading.Thread] = []
        self.held: list[socket.socket] = []

    def run(self, target: Callable[[], None], copies: int) -> None:
        def loop() -> None:
            while not self.stop.is_set():
                with contextlib.suppress(OSError):
                    target()

        for _ in range(copies):
            thread = threading.Thread(target=loop, daemon=True)
            thread.start()
            self.threads.append(thread)

    def close(self) -> None:
        self.stop.set()
        for thread in self.threads:
            thread.join(5.0)
        for sock in self.held:
            sock.close()

    # the attacks ----------------------------------------------------------------------------------

    def big_body(self) -> None:
        total = 142 * 1024 * 1024
        head = (
            f"POST /api/v1/commands/start_meal HTTP/1.1\r\nHost: 127.0.0.1:{self.port}\r\n"
            f"Content-Type: application/json\r\nContent-Length: {total}\r\n\r\n"
        ).encode()
        self.run(lambda: _upload(self.port, head, total, False, self.stop), copies=2)

    def slowloris(self) -> None:
        def trickle() -> None:
            with socket.create_connection(("127.0.0.1", self.port), timeout=2.0) as sock:
                for byte in b"GET /api/v1/status HTTP/1.1\r\nHost: x\r\nX-A: " + b"a" * 1000:
                    if self.stop.is_set():
                        return
                    sock.sendall(bytes([byte]))
                    time.sleep(0.2)

        self.run(trickle, copies=100)

    def huge_header(self) -> None:
        head = f"GET /api/v1/status HTTP/1.1\r\nHost: 127.0.0.1:{self.port}\r\nX-Pad: ".encode()

        def send() -> None:
            with socket.create_connection(("127.0.0.1", self.port), timeout=5.0) as sock:
                with contextlib.suppress(OSError):
                    sock.sendall(head + b"a" * (1 << 20) + b"\r\n\r\n")
                _drain(sock)

        self.run(send, copies=2)

    def many_connections(self) -> None:
        for _ in range(800):
            with contextlib.suppress(OSError):
                self.held.append(socket.create_connection(("127.0.0.1", self.port), timeout=5.0))

        def reopen() -> None:  # the head deadline drops them: keep the count up
            with socket.create_connection(("127.0.0.1", self.port), timeout=10.0) as sock:
                _drain(sock)

        self.run(reopen, copies=100)

    def oversized_wavs(self) -> None:
        head = (
            f"POST /api/v1/speech/audio HTTP/1.1\r\nHost: 127.0.0.1:{self.port}\r\n"
            f"Authorization: Bearer {TOKEN}\r\nContent-Type: audio/wav\r\nTransfer-Encoding: chunked\r\n\r\n"
        ).encode()
        self.run(lambda: _upload(self.port, head, 20 * MAX_WAV_BYTES, True, self.stop), copies=2)


def estops(port: int, count: int, gap_s: float) -> list[float]:
    latencies = []
    headers = {
        "Authorization": f"Bearer {TOKEN}",
        "Content-Type": "application/json",
        "Connection": "close",
    }
    with httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=30.0) as http:
        for _ in range(count):
            started = time.perf_counter()
            r = http.post("/api/v1/commands/estop", headers=headers)
            latencies.append((time.perf_counter() - started) * 1000)
            if r.status_code != 200:
                print(f"  e-stop answered {r.status_code}: {r.text[:200]}")
            time.sleep(gap_s)
    return latencies


def refusals(port: int) -> str:
    text = httpx.get(
        f"http://127.0.0.1:{port}/metrics", headers={"Authorization": f"Bearer {TOKEN}"}, timeout=30.0
    ).text
    found = re.findall(r'feedd_api_refusals_total\{code="(\w+)"\} ([0-9.e+]+)', text)
    return ", ".join(f"{code} {float(n):.0f}" for code, n in found) or "none"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--estops", type=int, default=40, help="e-stops per attack")
    parser.add_argument("--gap", type=float, default=0.05, help="s between e-stops")
    args = parser.parse_args()
    port = _free_port()
    with tempfile.TemporaryDirectory() as data:
        env = {
            **os.environ,
            "FEEDD_API__OPERATOR_TOKENS": f'["{TOKEN}"]',
            "FEEDD_INPUTS__UDP__ENABLED": "false",
        }
        argv = [sys.executable, "-m", "feedd.cli", "run", "--port", str(port), "--data-dir", data]
        feedd = ROOT / ".venv" / "bin" / "feedd"
        if feedd.exists():
            argv = [str(feedd), "run", "--port", str(port), "--data-dir", data]
        daemon = subprocess.Popen(argv, cwd=ROOT, env=env, stderr=subprocess.DEVNULL)
        try:
            deadline = time.monotonic() + 60
            while time.monotonic() < deadline:
                with contextlib.suppress(httpx.HTTPError):
                    if httpx.get(f"http://127.0.0.1:{port}/", timeout=1.0).status_code == 200:
                        break
                time.sleep(0.2)
            else:
                raise SystemExit("feedd run did not start")
            print(f"feedd run (pid {daemon.pid}) on 127.0.0.1:{port}, sim at real time; e-stop latency (ms):")
            phases: list[tuple[str, Callable[[Attack], None] | None]] = [
                ("no attack", None),
                ("142 MB body, no token", Attack.big_body),
                ("100 slowloris connections", Attack.slowloris),
                ("1 MiB headers", Attack.huge_header),
                ("800 idle connections", Attack.many_connections),
                ("oversized WAVs, streamed", Attack.oversized_wavs),
            ]
            for name, start in phases:
                attack = Attack(port)
                rss_before = _rss_mb(daemon.pid)
                if start is not None:
                    start(attack)
                    time.sleep(0.5)
                try:
                    ms = sorted(estops(port, args.estops, args.gap))
                    rss_peak = _rss_mb(daemon.pid)
                finally:
                    attack.close()
                p90 = ms[int(0.9 * (len(ms) - 1))]
                print(
                    f"  {name:28s} median {statistics.median(ms):6.1f}  p90 {p90:6.1f}  max {ms[-1]:6.1f}"
                    f"   daemon RSS {rss_before:.0f} -> {rss_peak:.0f} MB"
                )
                time.sleep(1.0)
            print(f"refusals counted by the daemon: {refusals(port)}")
        finally:
            daemon.terminate()
            daemon.wait(20)


if __name__ == "__main__":
    main()
