"""Portion control in the real sim (PyBullet in lockstep, the real daemon and API): one 2D scoop to a
target stops while it is being made, and the API refuses a bite size the spoon cannot hold."""

from __future__ import annotations

from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import httpx
import pytest
import pytest_asyncio

from api.app import create_app
from api.server import ApiServer
from feedd.commands import Command, CommandKind, CommandSource
from feedd.config import load_config, parse_config
from feedd.daemon import Daemon
from feedd.events import Event, EventKind
from feedd.flows import State
from feedd.vision.portion.control import PortionMode
from feedd.vision.portion.stored import load_food_portion

pytestmark = [pytest.mark.sim, pytest.mark.asyncio(loop_scope="module")]

TICK_S = 1.0 / 60.0
SEED = 917  # used by no other test, nor by the calibration's fit (bench/fit_portion.py)
TARGET_G = 3.0


@pytest_asyncio.fixture(scope="module", loop_scope="module")
async def served(
    tmp_path_factory: pytest.TempPathFactory,
) -> AsyncIterator[tuple[Daemon, ApiServer, list[Event]]]:
    data_dir = tmp_path_factory.mktemp("portion-data")
    data = load_config(environ={}).model_dump(mode="json")
    data["driver"].update(realtime=False, seed=SEED)
    # The longest watchdog the config takes: a test of the stop, on a CI machine other sims load (the
    # default 0.25 s tripped here while the daemon waited for a core, before any scoop began).
    data["control"]["watchdog_s"] = 1.0
    data["meal"].update(portion="2d", bite_grams=TARGET_G, autonomy="bite")
    data["store"]["data_dir"] = str(data_dir)
    data["api"] = {**data["api"], "host": "127.0.0.1", "port": 0}
    data["inputs"] = {"udp": {"enabled": False}, "lsl": {"enabled": False}}
    daemon = Daemon(parse_config(data, origin="test"), data_dir=Path(data_dir))
    await daemon.start()
    events: list[Event] = []
    detach = daemon.bus.listen(events.append)
    server = ApiServer(create_app(daemon), "127.0.0.1", 0)
    await server.start()
    try:
        yield daemon, server, events
    finally:
        detach()
        await server.stop()
        await daemon.stop()


async def test_the_api_refuses_a_bite_size_outside_the_spoons_range(
    served: tuple[Daemon, ApiServer, list[Event]],
) -> None:
    daemon, server, _events = served
    stored = load_food_portion("rice")
    assert stored is not None
    top = stored.spoon_range(PortionMode.AREA_2D).max_grams
    async with httpx.AsyncClient(base_url=f"http://127.0.0.1:{server.port}", timeout=30.0) as http:
        refused = await http.patch("/api/v1/settings", json={"bite_grams": round(top + 3.0, 1)})
        assert refused.status_code == 422, refused.text
        body = refused.json()
        assert body["code"] == "target_out_of_range", body
        assert f"up to {top:.2f} g" in body["message"]
        assert daemon.controller.settings.bite_grams == TARGET_G


async def test_a_2d_portion_scoop_stops_at_the_target_while_scooping(
    served: tuple[Daemon, ApiServer, list[Event]],
) -> None:
    daemon, _server, events = served
    controller = daemon.controller
    track: list[tuple[float, str, Any]] = []
    assert (await daemon.submit(Command(CommandKind.START_MEAL, CommandSource.CLI))).accepted
    went = False
    for _ in range(60 * 240):  # 4 min of sim time at most: a safety net, not a timing assertion
        motion = controller.motion
        tool = controller.kin.tool_pose(controller.driver.arm.joint_state().positions)[:3, 3]
        track.append((controller.clock.now(), motion.name if motion else "", tool.copy()))
        if any(e.kind is EventKind.SCOOP for e in events):
            break
        if controller.state is State.FAULT:
            seen = [
                e.data for e in events if e.kind is EventKind.PERCEPTION and e.data.get("sensor") == "portion"
            ]
            raise AssertionError(
                f"{controller.fault_message} (in motion {track[-2][1]!r}; portion events {seen})"
            )
        if not went and controller.state is State.IDLE and controller.meal is not None:
            went = (await daemon.submit(Command(CommandKind.GO, CommandSource.CLI))).accepted
        await controller.timers.next_tick()
    scoop = next(e.data for e in events if e.kind is EventKind.SCOOP)
    assert scoop["portion"] == "2d" and scoop["portion_mode"] == "2d" and scoop["target_grams"] == TARGET_G
    stops = [e.data for e in events if e.kind is EventKind.PERCEPTION and e.data.get("action") == "stop"]
    assert scoop["portion_stopped"] is True and len(stops) == 1, "a whole scoop holds more than 3 g"
    stop = stops[0]
    assert stop["stop_latency_s"] <= TICK_S + 1e-9
    # the scoop motion ended within a few ticks of the crossing frame (the planner catching up with its
    # goal), then the stopped scoop lifted
    scoop_ticks = [t for t, name, _ in track if name == "scoop"]
    assert scoop_ticks[-1] - stop["frame_stamp"] <= 10 * TICK_S
    assert "portion_lift" in {name for _, name, _ in track}
    # it stopped with food on the spoon (not on shading while the spoon tipped in), and says how much
    assert scoop["true_grams"] > 0.0 and scoop["estimated_grams"] >= TARGET_G
