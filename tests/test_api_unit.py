"""The API against a small fake daemon (the real bus, a real SQLite meal log, a fake controller and
cameras), served by real uvicorn on a loopback port, with httpx and a real WebSocket client."""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import socket
from collections.abc import AsyncIterator, Mapping
from pathlib import Path
from typing import Any

import cv2
import httpx
import numpy as np
import pytest
import pytest_asyncio
from websockets.asyncio.client import connect as ws_connect

from api.access import check_bind
from api.app import create_app
from api.server import ApiServer, serve_api
from feedd.commands import Command, CommandKind, CommandResult
from feedd.config import Config, MealSettings, parse_config
from feedd.daemon import apply_active_profile
from feedd.drivers.protocol import Frame as CameraFrame
from feedd.drivers.protocol import Health, HealthReport, Intrinsics
from feedd.errors import ConfigError, FeeddError, MotionLocked
from feedd.events import EventBus, EventKind
from feedd.flows import DESCRIPTIONS, MOVING, CameraOverlays, State, refusal_reason
from feedd.store import MealLog

# Every POST says it is JSON, even without a body: the API refuses any other (415), so a web page
# of another origin cannot send one without a CORS preflight.
JSON = {"Content-Type": "application/json"}


class FakeClock:
    def __init__(self) -> None:
        self.t = 0.0

    def now(self) -> float:
        self.t += 0.01
        return self.t


class FakeCamera:
    def __init__(self, name: str, width: int = 160, height: int = 120) -> None:
        self.name = name
        self.intrinsics = Intrinsics(width, height, 100.0, 100.0, width / 2, height / 2)
        self.frame: CameraFrame | None = None
        self.sequence = 0

    def produce(self, stamp: float) -> None:
        self.sequence += 1
        rgb = np.zeros((self.intrinsics.height, self.intrinsics.width, 3), np.uint8)
        rgb[:, : self.intrinsics.width // 2] = (200, 30, 30)  # left half red, so colour order is checkable
        self.frame = CameraFrame(rgb, None, stamp, self.intrinsics, np.eye(4), self.sequence)

    def latest(self) -> CameraFrame | None:
        return self.frame

    def set_rate(self, hz: float) -> None:
        pass

    def health(self) -> HealthReport:
        return HealthReport(Health.OK)


class FakeDriver:
    def __init__(self) -> None:
        self.cameras: Mapping[str, FakeCamera] = {"scene": FakeCamera("scene"), "spoon": FakeCamera("spoon")}


class FakeController:
    """The feed flow reduced to what the API sees: states, refusals, settings lock, events."""

    def __init__(self, config: Config, bus: EventBus) -> None:
        self.settings: MealSettings = config.meal
        self.bus = bus
        self._state = State.IDLE
        self.meal_id: str | None = None
        self.flow_status: dict[str, Any] = {}  # a flow's part of the status ("flow", "drink", "objects", ...)
        self.bites = 0
        self.meals = 0

    @property
    def state(self) -> State:
        return self._state

    @property
    def moving(self) -> bool:
        return self._state in MOVING

    def set_state(self, state: State, trigger: str = "test") -> None:
        previous, self._state = self._state, state
        self.bus.publish(
            EventKind.STATE,
            state=state.value,
            previous=previous.value,
            description=DESCRIPTIONS[state],
            moving=self.moving,
            waiting_for="",
            trigger=trigger,
            meal_id=self.meal_id,
            pending=None,
        )

    def status(self) -> dict[str, Any]:
        return {
            "state": self._state.value,
            "description": DESCRIPTIONS[self._state],
            "moving": self.moving,
            "busy": self.moving,
            "waiting_for": "start a meal" if self.meal_id is None else "go for the next bite",
            "pending": None,
            "autonomy": self.settings.autonomy.value,
            "estopped": self._state is State.ESTOPPED,
            "fault": None,
            "clock": 1.5,
            "meal": None
            if self.meal_id is None
            else {
                "meal_id": self.meal_id,
                "food": "rice",
                "bite_index": self.bites,
                "bites_taken": self.bites,
                "attempt": 0,
                "path_length_m": 0.0,
            },
            "mouth": None,
            "health": {
                "arm": "ok",
                "cameras": {"scene": "ok", "spoon": "ok"},
                "loop": {
                    "ticks": 10,
                    "tick_overruns": 0,
                    "tick_late": 2,
                    "lag_p50_s": 0.001,
                    "lag_p99_s": 0.004,
                    "lag_max_s": 0.02,
                },
            },
            "ticks": 10,
            **self.flow_status,
        }

    def update_settings(self, changes: dict[str, Any]) -> MealSettings:
        if self.moving:
            raise MotionLocked("settings change only while the robot is not moving")
        merged = {**self.settings.model_dump(mode="json"), **changes}
        self.settings = MealSettings.model_validate_json(json.dumps(merged))
        self.bus.publish(EventKind.SETTINGS, settings=self.settings.model_dump(mode="json"))
        return self.settings

    def mouth_estimate(self) -> tuple[None, float]:
        return None, math.inf

    def camera_overlays(self) -> CameraOverlays:
        return CameraOverlays(mouth=None, mouth_age_s=math.inf)

    def finish_bite(self, grams: float, rescoops: int, bowl: tuple[str, str] | None = None) -> None:
        """What the real flow publishes at the end of one bite, then back to idle. ``bowl``: the
        (food, bowl name) its scoop and bite came from, as feed.Scoop and feed.Bite carry them."""
        self.bites += 1
        where = {} if bowl is None else {"food": bowl[0], "bowl": bowl[1]}
        if bowl is not None:
            self.bus.publish(
                EventKind.SCOOP,
                meal_id=self.meal_id,
                bite_index=self.bites,
                attempt=1,
                scoop_point=[0.45, -0.2, 0.02],
                correlation=0.9,
                estimated_grams=grams,
                enough=True,
                path_length_m=0.4,
                **where,
            )
        self.bus.publish(
            EventKind.BITE,
            meal_id=self.meal_id,
            bite_index=self.bites,
            result="taken",
            estimated_grams=grams,
            rescoops=rescoops,
            mouth_estimate=[0.7, 0.1, 0.4],
            path_length_m=1.2,
            duration_s=20.0,
            **where,
        )
        self.set_state(State.IDLE, "retreated")

    async def submit(self, command: Command) -> CommandResult:
        before = self._state
        kind = command.kind
        accepted = True
        if kind is CommandKind.ESTOP:
            self.set_state(State.ESTOPPED, "estop")
        elif kind is CommandKind.RESET and before is State.ESTOPPED:
            self.set_state(State.IDLE, "reset")
        elif kind is CommandKind.START_MEAL and before is State.IDLE and self.meal_id is None:
            self.meals += 1
            self.meal_id = f"meal-{self.meals}"
            self.bus.publish(
                EventKind.MEAL,
                action="started",
                meal_id=self.meal_id,
                food="rice",
                autonomy="bite",
                reason="",
            )
        elif kind is CommandKind.GO and before is State.IDLE and self.meal_id is not None:
            self.set_state(State.ACQUIRING, "go")
        elif kind is CommandKind.END_MEAL and before is State.IDLE and self.meal_id is not None:
            self.bus.publish(
                EventKind.MEAL,
                action="ended",
                meal_id=self.meal_id,
                food="rice",
                autonomy="bite",
                reason="ended",
                bites=self.bites,
                path_length_m=1.0,
            )
            self.meal_id = None
        else:
            accepted = False
        result = CommandResult(
            command,
            accepted,
            before.value,
            self._state.value,
            reason="" if accepted else refusal_reason(kind, before),
            code="ok" if accepted else "command_refused",
        )
        self.bus.publish(EventKind.COMMAND, **result.as_dict())
        return result


class FakeDaemon:
    def __init__(self, config: Config, data_dir: Path) -> None:
        self.config = config
        self.clock = FakeClock()
        self.bus = EventBus(self.clock.now)
        self.store = MealLog(data_dir / "meals.sqlite3")
        self.store.attach(self.bus)
        self.controller = FakeController(config, self.bus)
        self.driver = FakeDriver()
        self.active_profile = apply_active_profile(self.store, self.controller)  # as the daemon does

    speech = None
    switch = None

    async def submit(self, command: Command) -> CommandResult:
        return await self.controller.submit(command)

    async def calibrate_camera(self) -> dict[str, Any]:
        raise FeeddError("camera calibration is not available yet", code="not_available")

    def status(self) -> dict[str, Any]:
        status = self.controller.status()
        status["health"] = {**status.get("health", {}), "inputs": {}}
        return status


def make_config(tmp_path: Path, **api: Any) -> Config:
    return parse_config(
        {"store": {"data_dir": str(tmp_path)}, "api": {"host": "127.0.0.1", "port": 0, **api}}
    )


class Served:
    def __init__(self, daemon: FakeDaemon, server: ApiServer) -> None:
        self.daemon = daemon
        self.server = server
        self.base = f"http://127.0.0.1:{server.port}"
        self.ws_url = f"ws://127.0.0.1:{server.port}/api/v1/ws"

    def client(self, token: str | None = None) -> httpx.AsyncClient:
        headers = {"Authorization": f"Bearer {token}"} if token else {}
        return httpx.AsyncClient(base_url=self.base, headers=headers, timeout=10.0)


@pytest_asyncio.fixture
async def served_factory(tmp_path: Path) -> AsyncIterator[Any]:
    started: list[tuple[FakeDaemon, ApiServer]] = []

    async def start(**api: Any) -> Served:
        data_dir = tmp_path / f"data{len(started)}"
        daemon = FakeDaemon(make_config(data_dir, **api), data_dir)
        server = ApiServer(create_app(daemon), "127.0.0.1", 0)
        await server.start()
        started.append((daemon, server))
        return Served(daemon, server)

    yield start
    for daemon, server in started:
        await server.stop()
        daemon.store.close()


@pytest_asyncio.fixture
async def served(served_factory: Any) -> Served:
    return await served_factory()


# ---------------------------------------------------------------------------------------------- commands


async def test_status_says_state_what_it_waits_for_and_health(served: Served) -> None:
    async with served.client() as http:
        status = (await http.get("/api/v1/status")).json()
    assert status["state"] == "idle"
    assert status["waiting_for"] == "start a meal"
    assert status["health"]["cameras"] == {"scene": "ok", "spoon": "ok"}
    assert status["mouth_age_s"] is None and status["profile"] is None


async def test_commands_taken_and_refused_with_reason_and_stable_code(served: Served) -> None:
    async with served.client() as http:
        refused = await http.post("/api/v1/commands/go", headers=JSON)
        assert refused.status_code == 409
        body = refused.json()
        assert body["code"] == "command_refused"
        assert body["message"] == refusal_reason(CommandKind.GO, State.IDLE)
        assert body["result"]["accepted"] is False and body["result"]["state_after"] == "idle"

        taken = await http.post("/api/v1/commands/start_meal", json={"args": {"food": "rice"}})
        assert taken.status_code == 200, taken.text
        assert taken.json()["accepted"] is True and taken.json()["source"] == "http"
        assert (await http.post("/api/v1/commands/go", headers=JSON)).json()["state_after"] == "acquiring"

        # e-stop is taken whatever the state, and only reset leaves it
        stop = await http.post("/api/v1/commands/estop", headers=JSON)
        assert stop.status_code == 200 and stop.json()["state_after"] == "estopped"
        again = await http.post("/api/v1/commands/go", headers=JSON)
        assert again.status_code == 409 and "reset" in again.json()["message"]
        assert (await http.post("/api/v1/commands/reset", headers=JSON)).json()["state_after"] == "idle"


@pytest.mark.parametrize(
    ("path", "body", "content"),
    [
        ("/api/v1/commands/fly", None, None),  # no such command
        ("/api/v1/commands/go", {"args": [1, 2]}, None),  # args must be an object
        ("/api/v1/commands/go", {"arguments": {}}, None),  # unknown field
        ("/api/v1/commands/go", None, b"{not json"),
    ],
)
async def test_bad_command_requests_answer_422(
    served: Served, path: str, body: Any, content: bytes | None
) -> None:
    async with served.client() as http:
        if content is not None:
            r = await http.post(path, content=content, headers={"Content-Type": "application/json"})
        else:
            r = await http.post(path, json=body) if body is not None else await http.post(path, headers=JSON)
    assert r.status_code == 422, r.text
    assert r.json()["code"] == "bad_input" and r.json()["details"]
    assert served.daemon.controller.state is State.IDLE


# ---------------------------------------------------------------------------------------------- settings


async def test_settings_bounds_units_and_strictness(served: Served) -> None:
    async with served.client() as http:
        ok = await http.patch("/api/v1/settings", json={"speed_near_mps": 0.05, "autonomy": "auto"})
        assert ok.status_code == 200, ok.text
        assert ok.json()["settings"]["speed_near_mps"] == 0.05
        assert served.daemon.controller.settings.autonomy.value == "auto"
        for change, field in [
            ({"speed_far_mps": 2.0}, "speed_far_mps"),  # above the bound (0.25 m/s)
            ({"max_rescoops": -1}, "max_rescoops"),
            ({"distance_to_mouth_m": "0.05"}, "distance_to_mouth_m"),  # a string is not a number
            ({"autonomy": "sometimes"}, "autonomy"),
            ({"max_rescops": 2}, "max_rescops"),  # a typo is named, not ignored
        ]:
            r = await http.patch("/api/v1/settings", json=change)
            assert r.status_code == 422, (change, r.text)
            assert r.json()["code"] == "config_invalid"
            assert r.json()["details"][0]["loc"] == [field]
        cross = await http.patch("/api/v1/settings", json={"speed_near_mps": 0.15, "speed_far_mps": 0.1})
        assert cross.status_code == 422 and "speed_near_mps" in cross.json()["message"]
        assert served.daemon.controller.settings.speed_far_mps == 0.15  # nothing of a refused change applied
        schema = (await http.get("/openapi.json")).json()
    change_schema = schema["paths"]["/api/v1/settings"]["patch"]["requestBody"]["content"]["application/json"]
    far = change_schema["schema"]["properties"]["speed_far_mps"]
    assert "m/s" in far["description"]
    number = next(a for a in far["anyOf"] if a.get("type") == "number")
    assert (number["minimum"], number["maximum"]) == (0.02, 0.25)


async def test_settings_locked_while_moving(served: Served) -> None:
    async with served.client() as http:
        await http.post("/api/v1/commands/start_meal", headers=JSON)
        await http.post("/api/v1/commands/go", headers=JSON)
        assert (await http.get("/api/v1/settings")).json()["locked"] is True
        r = await http.patch("/api/v1/settings", json={"max_rescoops": 1})
        assert r.status_code == 409 and r.json()["code"] == "robot_moving"
        await http.put("/api/v1/profiles/bed", json={"settings": {"max_rescoops": 1}})
        r = await http.post("/api/v1/profiles/bed/activate", headers=JSON)
        assert r.status_code == 409 and r.json()["code"] == "robot_moving"
    assert served.daemon.controller.settings.max_rescoops == 3


async def test_profiles_create_switch_delete_and_persist(served: Served, tmp_path: Path) -> None:
    async with served.client() as http:
        r = await http.put("/api/v1/profiles/seated", json={"settings": {"speed_far_mps": 0.1}})
        assert r.status_code == 200 and r.json()["settings"]["speed_far_mps"] == 0.1
        assert (
            await http.put("/api/v1/profiles/bed", json={"settings": {"autonomy": "step"}})
        ).status_code == 200
        bad = await http.put("/api/v1/profiles/bad", json={"settings": {"speed_far_mps": 9}})
        assert bad.status_code == 422
        assert (await http.put("/api/v1/profiles/%20padded", json={})).status_code == 422
        names = [p["name"] for p in (await http.get("/api/v1/profiles")).json()["items"]]
        assert names == ["bed", "seated"]

        act = await http.post("/api/v1/profiles/seated/activate", headers=JSON)
        assert act.status_code == 200 and act.json()["profile"] == "seated"
        assert served.daemon.controller.settings.speed_far_mps == 0.1
        # a change while a profile is active is saved to it
        await http.patch("/api/v1/settings", json={"max_rescoops": 5})
        assert (await http.get("/api/v1/profiles/seated")).json()["settings"]["max_rescoops"] == 5
        assert (await http.get("/api/v1/status")).json()["profile"] == "seated"
        assert (await http.post("/api/v1/profiles/nobody/activate", headers=JSON)).status_code == 404

        assert (await http.delete("/api/v1/profiles/bed")).status_code == 204
        assert (await http.delete("/api/v1/profiles/bed")).status_code == 404
    # persisted: another log on the same file sees them, with the active one
    other = MealLog(served.daemon.store.path)
    try:
        assert [p.name for p in other.list_profiles()] == ["seated"]
        active = other.active_profile()
        assert active is not None and active.settings["max_rescoops"] == 5
    finally:
        other.close()


async def test_active_profile_is_applied_when_the_daemon_starts(served_factory: Any) -> None:
    first = await served_factory()
    async with first.client() as http:
        await http.put("/api/v1/profiles/bed", json={"settings": {"autonomy": "step", "max_rescoops": 7}})
        await http.post("/api/v1/profiles/bed/activate", headers=JSON)
    # a new daemon on the same data (a restart): the daemon puts the active profile in force itself,
    # before any API runs (so `feedd demo` honours it too), and the API reports it
    daemon = FakeDaemon(first.daemon.config, first.daemon.store.path.parent)
    assert daemon.controller.settings.max_rescoops == 7 and daemon.active_profile == "bed"
    server = ApiServer(create_app(daemon), "127.0.0.1", 0)
    await server.start()
    try:
        async with httpx.AsyncClient(base_url=f"http://127.0.0.1:{server.port}") as http:
            assert (await http.get("/api/v1/status")).json()["profile"] == "bed"
    finally:
        await server.stop()
        daemon.store.close()

    # a profile this version refuses (saved by hand, out of bounds) is dropped, the config's settings stay
    store = MealLog(first.daemon.store.path)
    try:
        store.save_profile("stale", {"max_rescoops": 7, "speed_far_mps": 99.0})
        store.set_active_profile("stale")
    finally:
        store.close()
    again = FakeDaemon(first.daemon.config, first.daemon.store.path.parent)
    try:
        assert again.active_profile is None and again.store.active_profile() is None
        assert again.controller.settings.max_rescoops == first.daemon.config.meal.max_rescoops
    finally:
        again.store.close()


# ---------------------------------------------------------------------------------------------- meals


async def test_meals_and_bites_from_the_log_with_paging(served: Served) -> None:
    controller = served.daemon.controller
    async with served.client() as http:
        for meal in range(3):
            await http.post("/api/v1/commands/start_meal", headers=JSON)
            for bite in range(meal + 1):
                await http.post("/api/v1/commands/go", headers=JSON)
                controller.finish_bite(grams=4.0 + bite, rescoops=bite % 2)
            await http.post("/api/v1/commands/end_meal", headers=JSON)
        await asyncio.to_thread(served.daemon.store.flush)
        first = (await http.get("/api/v1/meals", params={"limit": 2})).json()
        assert [m["id"] for m in first["items"]] == ["meal-3", "meal-2"] and first["next_offset"] == 2
        last = (await http.get("/api/v1/meals", params={"limit": 2, "offset": 2})).json()
        assert [m["id"] for m in last["items"]] == ["meal-1"] and last["next_offset"] is None
        meal = (await http.get("/api/v1/meals/meal-3")).json()
        assert [b["estimated_grams"] for b in meal["bites"]] == [4.0, 5.0, 6.0]
        assert meal["rescoops"] == 1 and meal["bites_taken"] == 3
        assert (await http.get("/api/v1/meals/meal-9")).status_code == 404
        assert (await http.get("/api/v1/meals", params={"limit": 0})).status_code == 422
        commands = (await http.get("/api/v1/commands", params={"meal_id": "meal-1"})).json()["items"]
        assert {c["command"] for c in commands} >= {"start_meal", "go"}


async def test_meal_says_which_bowl_each_bite_and_scoop_came_from(served: Served) -> None:
    """A meal that scoops from a second bowl: each bite and scoop in GET /meals/{id} names its food
    and bowl; a bite logged without them (an older flow) says null, not a guess."""
    controller = served.daemon.controller
    async with served.client() as http:
        await http.post("/api/v1/commands/start_meal", headers=JSON)
        controller.finish_bite(grams=4.0, rescoops=0, bowl=("rice", "feeding bowl"))
        controller.finish_bite(grams=3.0, rescoops=0, bowl=("peas", "bowl of peas"))
        controller.finish_bite(grams=5.0, rescoops=0)
        await asyncio.to_thread(served.daemon.store.flush)
        meal = (await http.get("/api/v1/meals/meal-1")).json()
    assert [(b["bite_index"], b["food"], b["bowl"]) for b in meal["bites"]] == [
        (1, "rice", "feeding bowl"),
        (2, "peas", "bowl of peas"),
        (3, None, None),
    ]
    assert [(s["bite_index"], s["food"], s["bowl"]) for s in meal["scoops"]] == [
        (1, "rice", "feeding bowl"),
        (2, "peas", "bowl of peas"),
    ]


# ---------------------------------------------------------------------------------------------- access


async def test_roles_and_tokens_on_rest(served_factory: Any) -> None:
    served = await served_factory(viewer_tokens=["view-secret"], operator_tokens=["op-secret"])
    async with (
        served.client() as anon,
        served.client("view-secret") as viewer,
        served.client("op-secret") as op,
    ):
        r = await anon.get("/api/v1/status")
        assert r.status_code == 401 and r.json()["code"] == "unauthorized"
        assert (await served.client("wrong").get("/api/v1/status")).status_code == 401
        assert (await viewer.get("/api/v1/status")).status_code == 200
        assert (await anon.get("/api/v1/status", params={"token": "view-secret"})).status_code == 200
        r = await viewer.post("/api/v1/commands/start_meal", headers=JSON)
        assert r.status_code == 403 and r.json()["code"] == "forbidden"
        assert (await viewer.patch("/api/v1/settings", json={"max_rescoops": 1})).status_code == 403
        assert served.daemon.controller.meal_id is None
        # a viewer may stop the robot, and only an operator may reset it
        assert (await viewer.post("/api/v1/commands/estop", headers=JSON)).status_code == 200
        assert (await viewer.post("/api/v1/commands/reset", headers=JSON)).status_code == 403
        assert (await op.post("/api/v1/commands/reset", headers=JSON)).status_code == 200
        assert (await anon.post("/api/v1/commands/estop", headers=JSON)).status_code == 401
        assert (await anon.get("/metrics")).status_code == 401
        assert (await viewer.get("/metrics")).status_code == 200
        # the dashboard itself is static and needs no token (it asks for one)
        assert (await anon.get("/")).status_code == 200


async def test_roles_and_tokens_on_the_websocket(served_factory: Any) -> None:
    served = await served_factory(viewer_tokens=["view-secret"], operator_tokens=["op-secret"])
    async with ws_connect(served.ws_url) as ws:
        frame = json.loads(await ws.recv())
        assert frame["type"] == "error" and frame["code"] == "unauthorized"
        await ws.wait_closed()
        assert ws.close_code == 4401
    async with ws_connect(served.ws_url + "?token=view-secret") as ws:
        assert json.loads(await ws.recv())["role"] == "viewer"
        await ws.send(json.dumps({"type": "command", "command": "start_meal", "ref": 1}))
        reply = await _next_of(ws, {"error", "result"})
        assert reply["code"] == "forbidden" and reply["status"] == 403 and reply["ref"] == 1
    async with ws_connect(served.ws_url, additional_headers={"Authorization": "Bearer op-secret"}) as ws:
        assert json.loads(await ws.recv())["role"] == "operator"
        await ws.send(json.dumps({"type": "command", "command": "start_meal", "ref": "a"}))
        assert (await _next_of(ws, {"error", "result"}))["result"]["accepted"] is True


def test_a_reachable_bind_without_tokens_refuses_to_start(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="without tokens"):
        check_bind(make_config(tmp_path, host="0.0.0.0").api)
    check_bind(make_config(tmp_path, host="0.0.0.0", operator_tokens=["op-secret-of-16-chars"]).api)
    check_bind(make_config(tmp_path, host="::1").api)


async def test_serve_api_refuses_and_stops_the_daemon_on_an_open_bind(tmp_path: Path) -> None:
    config = make_config(tmp_path, host="0.0.0.0")
    daemon = FakeDaemon(config, tmp_path)
    stop = asyncio.Event()
    try:
        with pytest.raises(ConfigError, match=r"api\.operator_tokens"):
            await serve_api(daemon, config, stop)
        assert stop.is_set()
    finally:
        daemon.store.close()


async def test_no_cors_unless_configured(served_factory: Any) -> None:
    closed = await served_factory()
    opened = await served_factory(cors_origins=["http://tablet.local"])
    headers = {"Origin": "http://tablet.local"}
    async with closed.client() as http:
        assert (
            "access-control-allow-origin" not in (await http.get("/api/v1/status", headers=headers)).headers
        )
    async with opened.client() as http:
        r = await http.get("/api/v1/status", headers=headers)
        assert r.headers["access-control-allow-origin"] == "http://tablet.local"
        r = await http.get("/api/v1/status", headers={"Origin": "http://elsewhere"})
        assert "access-control-allow-origin" not in r.headers


# ---------------------------------------------------------------------------------------------- websocket


async def _next_of(ws: Any, types: set[str], wait_s: float = 10.0) -> dict[str, Any]:
    while True:
        frame = json.loads(await asyncio.wait_for(ws.recv(), wait_s))
        if frame["type"] in types:
            return dict(frame)


async def test_websocket_snapshot_events_in_order_and_commands(served: Served) -> None:
    async with ws_connect(served.ws_url) as ws:
        snapshot = json.loads(await ws.recv())
        assert snapshot["type"] == "snapshot" and snapshot["status"]["state"] == "idle"
        assert snapshot["settings"]["max_rescoops"] == 3
        await ws.send(
            json.dumps({"type": "command", "command": "start_meal", "args": {"food": "rice"}, "ref": 7})
        )
        await ws.send(json.dumps({"type": "command", "command": "go", "ref": 8}))
        results = [await _next_of(ws, {"result"}), await _next_of(ws, {"result"})]
        assert [(r["ref"], r["result"]["source"]) for r in results] == [(7, "ws"), (8, "ws")]
        served.daemon.controller.finish_bite(grams=5.0, rescoops=1)
        kinds: list[str] = []
        seqs: list[int] = []
        while "bite" not in kinds or kinds[-1] != "state":
            event = await _next_of(ws, {"event"})
            kinds.append(event["kind"])
            seqs.append(event["seq"])
        assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)
        assert kinds.index("meal") < kinds.index("bite")

        # a refused command answers the same error body as REST
        await ws.send(json.dumps({"type": "command", "command": "reset", "ref": 9}))
        error = await _next_of(ws, {"error"})
        async with served.client() as http:
            rest = (await http.post("/api/v1/commands/reset", headers=JSON)).json()
        assert {k: error[k] for k in ("code", "message", "status")} == {
            k: rest[k] for k in ("code", "message", "status")
        }
        for bad in [
            "{nope",
            json.dumps([1]),
            json.dumps({"type": "command", "command": "fly"}),
            json.dumps({"type": "command", "command": "go", "args": 3}),
        ]:
            await ws.send(bad)
            assert (await _next_of(ws, {"error"}))["status"] == 422
        await ws.send(json.dumps({"type": "ping", "ref": "p"}))
        assert (await _next_of(ws, {"pong"}))["ref"] == "p"


async def test_websocket_heartbeats(served: Served, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr("api.ws.HEARTBEAT_S", 0.05)
    async with ws_connect(served.ws_url) as ws:
        beat = await _next_of(ws, {"heartbeat"})
        assert beat["clock"] == 1.5 and beat["dropped"] == 0


# ------------------------------------------------------------------------------------- cameras, metrics


async def test_latest_frame_as_jpeg(served: Served) -> None:
    scene = served.daemon.driver.cameras["scene"]
    async with served.client() as http:
        r = await http.get("/api/v1/cameras/scene/latest.jpg")
        assert r.status_code == 503 and r.json()["code"] == "no_frame"
        scene.produce(stamp=2.0)
        for overlay in (False, True):
            r = await http.get("/api/v1/cameras/scene/latest.jpg", params={"overlay": overlay})
            assert r.status_code == 200 and r.headers["content-type"] == "image/jpeg"
            image = cv2.imdecode(np.frombuffer(r.content, np.uint8), cv2.IMREAD_COLOR)
            assert image.shape == (120, 160, 3)
            if not overlay:  # the red half is red after the RGB -> BGR swap (BGR: red is the last channel)
                b, g, red = image[60, 20]
                assert red > 150 and b < 80 and g < 80
        assert (await http.get("/api/v1/cameras/wrist/latest.jpg")).status_code == 422


async def test_mjpeg_stream_sends_each_new_frame(served: Served) -> None:
    camera = served.daemon.driver.cameras["spoon"]
    camera.produce(stamp=1.0)
    parts = 0
    async with served.client() as http, http.stream("GET", "/api/v1/cameras/spoon/stream") as r:
        assert r.headers["content-type"].startswith("multipart/x-mixed-replace")
        buffer = b""
        async for chunk in r.aiter_bytes():
            buffer += chunk
            while b"\xff\xd9" in buffer:  # end of one JPEG
                _, buffer = buffer.split(b"\xff\xd9", 1)
                parts += 1
                camera.produce(stamp=1.0 + parts)
            if parts >= 3:
                break
    assert parts >= 3


async def test_metrics_count_commands_and_bites(served: Served) -> None:
    async with served.client() as http:
        await http.post("/api/v1/commands/go", headers=JSON)
        await http.post("/api/v1/commands/start_meal", headers=JSON)
        await http.post("/api/v1/commands/go", headers=JSON)
        served.daemon.controller.finish_bite(grams=4.5, rescoops=2)
        text = (await http.get("/metrics")).text
    assert (
        'feedd_commands_total{code="command_refused",command="go",result="refused",source="http"} 1.0' in text
    )
    assert 'feedd_bites_total{result="taken"} 1.0' in text
    assert "feedd_rescoops_total 2.0" in text
    assert 'feedd_state_duration_seconds_count{state="acquiring"} 1.0' in text
    assert "feedd_control_ticks_total 10.0" in text
    assert "feedd_control_ticks_late_total 2.0" in text  # the loop's lateness, from the public status
    assert 'feedd_control_tick_lag_seconds{quantile="0.99"} 0.004' in text


# ---------------------------------------------------------------------------------------------- serving


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


async def test_serve_api_stops_cleanly_with_open_streams_and_sockets(tmp_path: Path) -> None:
    port = _free_port()
    config = make_config(tmp_path, port=port)
    daemon = FakeDaemon(config, tmp_path)
    daemon.driver.cameras["scene"].produce(1.0)
    stop = asyncio.Event()
    task = asyncio.create_task(serve_api(daemon, config, stop))
    base = f"127.0.0.1:{port}"
    try:
        async with httpx.AsyncClient(base_url=f"http://{base}", timeout=10.0) as http:
            for _ in range(200):
                with contextlib.suppress(httpx.ConnectError):
                    if (await http.get("/api/v1/status")).status_code == 200:
                        break
                await asyncio.sleep(0.05)
            async with (
                ws_connect(f"ws://{base}/api/v1/ws") as ws,
                http.stream("GET", "/api/v1/cameras/scene/stream") as r,
            ):
                assert json.loads(await ws.recv())["type"] == "snapshot"
                chunks = r.aiter_bytes()
                received = b""
                while b"image/jpeg" not in received:
                    received += await anext(chunks)
                stop.set()
                await asyncio.wait_for(task, 20)  # returns although a viewer and a socket are open
                with contextlib.suppress(httpx.HTTPError):
                    async for _ in chunks:
                        pass
                await ws.wait_closed()
                assert ws.close_code in (1001, 1012)
    finally:
        stop.set()
        if not task.done():
            task.cancel()
        daemon.store.close()


async def test_dashboard_is_served_with_a_policy_that_forbids_other_origins(served: Served) -> None:
    async with served.client() as http:
        page = await http.get("/")
        assert page.status_code == 200 and "E-STOP" in page.text
        assert "default-src 'self'" in page.headers["content-security-policy"]
        assert (await http.get("/dashboard.js")).status_code == 200
        missing = await http.get("/api/v1/nothing")
        assert missing.status_code == 404 and missing.json()["code"] == "not_found"
