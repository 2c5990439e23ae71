"""The runtime on the sim, per phase of a real bite: ``python bench/bench_runtime.py [--bites N]``.

One meal of default settings (550 rice grains, the cameras at their configured rates) in fast
(lockstep) mode, then one in real-time mode, as ``feedd run`` serves it. For each phase (idle,
scoop, check, deliver, wait, retreat) it prints the real-time factor (sim seconds per wall second);
for the whole meal the event loop's lag (a 1 ms sleeper's overshoot: what the e-stop's path waits
for), the control tick's compute time and, in real time, its wake-up jitter, and the frames per
wall second each camera delivered. While delivering it counts the mouth detections (scene frames
with a face, not an outlier) per sim and per wall second and the longest sim-time gap between them:
the approach reads the track predicted to every control tick (``control.tick_hz`` estimates per sim
second) as long as the newest detection is younger than the stale limit. Medians and percentiles of
one run; the previous figures are in the README beside these.
"""

from __future__ import annotations

import argparse
import asyncio
import collections
import tempfile
import time
from typing import Any

import numpy as np

from feedd.commands import Command, CommandKind, CommandSource
from feedd.config import Config, load_config, parse_config
from feedd.daemon import Daemon
from feedd.drivers.protocol import Camera
from feedd.events import EventKind

PHASES = {
    "idle": "idle",
    "awaiting_go": "wait",
    "calibrating": "check",
    "acquiring": "scoop",
    "verifying": "check",
    "to_standoff": "deliver",
    "approaching": "deliver",
    "waiting_bite": "wait",
    "tilting_spoon": "deliver",
    "retreating": "retreat",
}


def _config(realtime: bool, data_dir: str, seed: int) -> Config:
    data = load_config(environ={}).model_dump(mode="json")
    data["driver"].update(realtime=realtime, seed=seed)
    data["inputs"]["udp"]["enabled"] = False
    data["store"]["data_dir"] = data_dir
    # A bench on a shared machine measures the sim, not the watchdog: its 0.25 s default can trip when
    # other processes hold both cores, which ends the meal (the watchdog has its own tests).
    data["control"]["watchdog_s"] = 1.0
    return parse_config(data)


async def _loop_lag(stop: asyncio.Event, lags: list[float]) -> None:
    while not stop.is_set():
        before = time.perf_counter()
        await asyncio.sleep(0.001)
        lags.append(max(0.0, time.perf_counter() - before - 0.001))


def _sequence(camera: Camera) -> int:
    frame = camera.latest()
    return frame.sequence if frame is not None else 0


def _pct(values: list[float], q: float) -> float:
    return float(np.percentile(values, q)) if values else float("nan")


async def meal(realtime: bool, bites: int, seed: int) -> dict[str, Any]:
    with tempfile.TemporaryDirectory() as tmp:
        daemon = Daemon(_config(realtime, tmp, seed))
        await daemon.start()
        sub = daemon.bus.subscribe(maxsize=100_000)
        clock, runtime = daemon.driver.clock, daemon.controller
        cameras = daemon.driver.cameras
        frames0 = {name: _sequence(cam) for name, cam in cameras.items()}
        sim_in: dict[str, float] = collections.defaultdict(float)
        wall_in: dict[str, float] = collections.defaultdict(float)
        phase, since_sim, since_wall = "idle", clock.now(), time.perf_counter()
        stop, lags = asyncio.Event(), list[float]()
        lagger = asyncio.create_task(_loop_lag(stop, lags))
        wall0, sim0, taken = time.perf_counter(), clock.now(), 0
        deliveries: list[list[float]] = []  # per deliver phase, the frame stamps of its mouth detections
        try:
            await daemon.submit(Command(CommandKind.START_MEAL, CommandSource.CLI))
            while taken < bites or runtime.state.value != "idle":
                event = await asyncio.wait_for(sub.get(), timeout=900)
                if event is None:
                    break
                if event.kind is EventKind.BITE:
                    taken += 1
                if (
                    event.kind is EventKind.PERCEPTION
                    and event.data.get("sensor") == "scene"
                    and phase == "deliver"
                    and event.data.get("found")
                    and not event.data.get("outlier")
                ):
                    deliveries[-1].append(float(event.data["frame_stamp"]))
                if event.kind is not EventKind.STATE:
                    continue
                state = str(event.data["state"])
                if state == "fault":
                    raise RuntimeError(f"fault: {runtime.fault_message}")
                now_sim, now_wall = clock.now(), time.perf_counter()
                sim_in[phase] += now_sim - since_sim
                wall_in[phase] += now_wall - since_wall
                entering = PHASES.get(state, state)
                if entering == "deliver" and phase != "deliver":
                    deliveries.append([])
                phase, since_sim, since_wall = entering, now_sim, now_wall
                if state == "awaiting_go" or (state == "idle" and taken < bites):
                    await daemon.submit(Command(CommandKind.GO, CommandSource.CLI))
            await daemon.submit(Command(CommandKind.END_MEAL, CommandSource.CLI))
            wall, sim = time.perf_counter() - wall0, clock.now() - sim0
            frames = {name: (_sequence(cam) - frames0[name]) / wall for name, cam in cameras.items()}
            health = runtime.loop_health()
            ticks = list(runtime.loop.tick_seconds)
            jitter = list(runtime.loop.tick_lag)
        finally:
            stop.set()
            await lagger
            sub.close()
            await daemon.stop()
    return {
        "phases": {p: (sim_in[p], wall_in[p]) for p in sim_in},
        "sim": sim,
        "wall": wall,
        "lags": lags,
        "ticks": ticks,
        "jitter": jitter,
        "frames": frames,
        "health": health,
        "deliveries": deliveries,
        "tick_hz": daemon.config.control.tick_hz,
    }


def _ms(values: list[float], q: float) -> str:
    return f"{_pct(values, q) * 1e3:.2f} ms"


def report(label: str, m: dict[str, Any]) -> None:
    rtf = m["sim"] / m["wall"]
    print(f"\n{label}: {m['sim']:.1f} s of sim in {m['wall']:.1f} s wall = {rtf:.2f}x real time")
    for phase in ("idle", "scoop", "check", "deliver", "wait", "retreat"):
        if phase in m["phases"]:
            sim, wall = m["phases"][phase]
            if wall > 0.05:  # a phase the meal barely passed through says nothing
                print(f"  real-time factor, {phase:8s} {sim / wall:5.2f}x  ({sim:.1f} s sim in {wall:.1f} s)")
    lags, ticks, jitter = m["lags"], m["ticks"], m["jitter"]
    print(f"  event-loop lag (1 ms sleeper): p50 {_ms(lags, 50)}  p99 {_ms(lags, 99)}")
    print(f"  control tick compute: median {_ms(ticks, 50)}  p99 {_ms(ticks, 99)}  (a 250 Hz tick has 4 ms)")
    if jitter:
        print(f"  tick wake-up jitter: p50 {_ms(jitter, 50)}  p99 {_ms(jitter, 99)}")
    print("  frames per wall second: " + ", ".join(f"{k} {v:.1f}" for k, v in m["frames"].items()))
    if "deliver" in m["phases"]:
        sim, wall = m["phases"]["deliver"]
        deliveries = m["deliveries"]
        count = sum(len(d) for d in deliveries)
        gap = max((float(np.max(np.diff(d))) for d in deliveries if len(d) > 1), default=float("nan"))
        print(
            f"  delivering ({len(deliveries)} times): mouth detections {count / sim:.1f} per sim s, "
            f"{count / wall:.1f} per wall s, longest gap within one {gap:.2f} s; estimates the approach "
            f"reads: {m['tick_hz']:g} per sim s"
        )


async def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--bites", type=int, default=1)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--skip-realtime", action="store_true")
    args = parser.parse_args()
    print("feedd runtime on the sim (physics in its own process), default settings: rice, 550 grains")
    report("fast (lockstep) mode", await meal(False, args.bites, args.seed))
    if not args.skip_realtime:
        report("real-time mode (feedd run)", await meal(True, args.bites, args.seed))


if __name__ == "__main__":
    asyncio.run(main())
