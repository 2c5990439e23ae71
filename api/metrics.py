"""Prometheus metrics at /metrics, fed by the event bus (the dashboard's source of truth, too).

Durations are in the daemon's clock seconds (the sim may run faster than real time); the event-loop
lag is wall time, because it is what a slow consumer would steal from the control loop.
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import Callable, Iterable

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram, generate_latest
from prometheus_client.core import CounterMetricFamily, GaugeMetricFamily, Metric
from prometheus_client.registry import Collector

from api.daemon_surface import ServedDaemon
from feedd.events import Event, EventKind

CONTENT_TYPE = "text/plain; version=0.0.4; charset=utf-8"
LAG_PROBE_INTERVAL_S = 0.25


class _ControllerCollector(Collector):
    """Values read from the controller at scrape time (no bus event carries them)."""

    def __init__(self, daemon: ServedDaemon) -> None:
        self._daemon = daemon

    def collect(self) -> Iterable[Metric]:
        status = self._daemon.controller.status()
        loop = status.get("health", {}).get("loop", {})  # the public tick health, not controller fields
        ticks = CounterMetricFamily("feedd_control_ticks", "Control ticks run since the daemon started.")
        ticks.add_metric([], float(loop.get("ticks", 0)))
        yield ticks
        overruns = CounterMetricFamily(
            "feedd_control_tick_overruns", "Control ticks whose own compute took longer than their period."
        )
        overruns.add_metric([], float(loop.get("tick_overruns", 0)))
        yield overruns
        late = CounterMetricFamily(
            "feedd_control_ticks_late", "Real-time ticks that woke more than one period after their schedule."
        )
        late.add_metric([], float(loop.get("tick_late", 0)))
        yield late
        lag = GaugeMetricFamily(
            "feedd_control_tick_lag_seconds",
            "How late real-time ticks woke against their schedule (recent window), s.",
            labels=["quantile"],
        )
        for label, key in (("0.5", "lag_p50_s"), ("0.99", "lag_p99_s"), ("1", "lag_max_s")):
            lag.add_metric([label], float(loop.get(key, 0.0)))
        yield lag
        clock = GaugeMetricFamily("feedd_clock_seconds", "The daemon's clock (sim time for the sim), s.")
        clock.add_metric([], float(status.get("clock", 0.0)))
        yield clock
        moving = GaugeMetricFamily("feedd_moving", "1 while the arm moves.")
        moving.add_metric([], 1.0 if status.get("moving") else 0.0)
        yield moving
        state = GaugeMetricFamily("feedd_state", "1 for the current state.", labels=["state"])
        state.add_metric([str(status.get("state", ""))], 1.0)
        yield state
        mouth = status.get("mouth")
        age = GaugeMetricFamily("feedd_mouth_estimate_age_seconds", "Age of the last mouth estimate, s.")
        if mouth is not None:
            age.add_metric([], float(mouth.get("age_s", 0.0)))
            yield age


class FeeddMetrics:
    def __init__(self, daemon: ServedDaemon) -> None:
        self.registry = CollectorRegistry(auto_describe=True)
        r = self.registry
        self.commands = Counter(
            "feedd_commands",
            "Commands by source and result.",
            ["command", "source", "result", "code"],
            registry=r,
        )
        self.events = Counter("feedd_events", "Events published on the bus, by kind.", ["kind"], registry=r)
        self.state_seconds = Histogram(
            "feedd_state_duration_seconds",
            "Time spent in each state (clock s), observed when the state is left.",
            ["state"],
            buckets=(0.1, 0.5, 1, 2, 5, 10, 20, 30, 60, 120, 300, 600),
            registry=r,
        )
        self.bites = Counter("feedd_bites", "Bites offered, by result.", ["result"], registry=r)
        self.bite_grams = Histogram(
            "feedd_bite_grams",
            "Estimated grams of each taken bite.",
            buckets=(1, 2, 3, 4, 5, 6, 8, 10, 15),
            registry=r,
        )
        self.rescoops = Counter("feedd_rescoops", "Re-scoops (scoops after the first of a bite).", registry=r)
        self.scoops = Counter("feedd_scoops", "Scoops checked, by verdict.", ["enough"], registry=r)
        self.perception = Counter(
            "feedd_perception_results",
            "Perception results by sensor and outcome.",
            ["sensor", "outcome"],
            registry=r,
        )
        self.perception_latency = Histogram(
            "feedd_perception_latency_seconds",
            "From a frame's capture to its result on the bus (clock s).",
            ["sensor"],
            buckets=(0.01, 0.025, 0.05, 0.1, 0.2, 0.4, 0.8, 1.6),
            registry=r,
        )
        self.faults = Counter("feedd_faults", "Faults by code.", ["code"], registry=r)
        self.loop_lag = Histogram(
            "feedd_event_loop_lag_seconds",
            "How late a timer on the event loop fires (wall s): time the control loop could not run.",
            buckets=(0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 1.0),
            registry=r,
        )
        self.ws_clients = Gauge("feedd_ws_clients", "WebSocket clients connected.", registry=r)
        self.ws_dropped = Counter(
            "feedd_ws_dropped_events", "Telemetry events dropped for slow WebSocket clients.", registry=r
        )
        self.ws_overflows = Counter(
            "feedd_ws_overflows",
            "WebSocket clients closed because they fell behind on state events.",
            registry=r,
        )
        self.api_refusals = Counter(
            "feedd_api_refusals",
            "Requests refused at the API's edge before any route ran (origin, host, auth, type, size).",
            ["code"],
            registry=r,
        )
        r.register(_ControllerCollector(daemon))
        self._state_since: tuple[str, float] | None = None
        self._detach: Callable[[], None] | None = None
        self._daemon = daemon
        self._lag_task: asyncio.Task[None] | None = None

    def start(self) -> None:
        self._detach = self._daemon.bus.listen(self.on_event)
        self._lag_task = asyncio.get_running_loop().create_task(self._probe_lag(), name="feedd-api-lag-probe")

    async def stop(self) -> None:
        if self._detach is not None:
            with contextlib.suppress(ValueError):
                self._detach()
            self._detach = None
        if self._lag_task is not None:
            self._lag_task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._lag_task

    def render(self) -> bytes:
        return bytes(generate_latest(self.registry))

    def on_event(self, event: Event) -> None:
        """A bus listener: counters only, so it is quick enough to run inside publish."""
        data = event.data
        self.events.labels(kind=event.kind.value).inc()
        if event.kind is EventKind.COMMAND:
            result = "accepted" if data.get("accepted") else "refused"
            self.commands.labels(
                command=str(data.get("command")),
                source=str(data.get("source")),
                result=result,
                code=str(data.get("code", "")),
            ).inc()
        elif event.kind is EventKind.STATE:
            state = str(data.get("state"))
            if self._state_since is not None and self._state_since[0] != state:
                previous, since = self._state_since
                self.state_seconds.labels(state=previous).observe(max(0.0, event.stamp - since))
            if self._state_since is None or self._state_since[0] != state:
                self._state_since = (state, event.stamp)
        elif event.kind is EventKind.BITE:
            result = str(data.get("result"))
            self.bites.labels(result=result).inc()
            grams = data.get("estimated_grams")
            if result == "taken" and isinstance(grams, int | float):
                self.bite_grams.observe(float(grams))
            rescoops = data.get("rescoops")
            if isinstance(rescoops, int) and rescoops > 0:
                self.rescoops.inc(rescoops)
        elif event.kind is EventKind.SCOOP:
            self.scoops.labels(enough=str(bool(data.get("enough"))).lower()).inc()
        elif event.kind is EventKind.PERCEPTION:
            self._on_perception(event)
        elif event.kind is EventKind.FAULT:
            self.faults.labels(code=str(data.get("code"))).inc()

    def _on_perception(self, event: Event) -> None:
        data = event.data
        sensor = str(data.get("sensor"))
        if sensor == "scene":
            outcome = "found" if data.get("found") else "not_found"
        elif data.get("empty"):
            outcome = "empty"
        else:
            outcome = "enough" if data.get("enough") else "short"
        self.perception.labels(sensor=sensor, outcome=outcome).inc()
        frame_stamp = data.get("frame_stamp")
        if isinstance(frame_stamp, int | float):
            self.perception_latency.labels(sensor=sensor).observe(max(0.0, event.stamp - float(frame_stamp)))

    async def _probe_lag(self) -> None:
        while True:
            start = time.perf_counter()
            await asyncio.sleep(LAG_PROBE_INTERVAL_S)
            self.loop_lag.observe(max(0.0, time.perf_counter() - start - LAG_PROBE_INTERVAL_S))
