""" "Feed me the peas": the feed flow on the second bowl (issue 9, item 4).

Unit tests of the routing (which bowl a food names, what is refused and why, the demo turned to the
bowl's heading) on the flow with a stand-in context, and one real-sim bite of peas: the spoon goes to
the second bowl, comes back with peas on it, and the bite in the meal log says which food and bowl.
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import AsyncIterator
from pathlib import Path
from types import SimpleNamespace
from typing import Any, cast

import numpy as np
import pytest

from feedd.commands import Command, CommandKind, CommandSource
from feedd.config import Config, load_config, parse_config
from feedd.daemon import Daemon
from feedd.errors import ConfigError
from feedd.events import EventKind
from feedd.flows import State
from feedd.flows.feed import FEEDING_BOWL, Bowl, FeedFlow, bowl_for
from feedd.inputs.intents import interpret
from feedd.motion.rotations import quat_to_matrix
from feedd.motion.scoop import load_scoop_demo
from feedd.runtime.context import FlowContext
from feedd.runtime.machine import Core
from feedd.scene.resolve import food_refusal
from tests.test_meal_sim import sim_config

ACROSS = (-1.0, 0.0, 0.0)


def _flow(config: Config | None = None, state: Any = Core.IDLE) -> FeedFlow:
    """The feed flow on a stand-in context: enough for prepare() and entered(), which only route."""
    config = config or load_config(environ={})
    ctx = SimpleNamespace(
        config=config,
        driver_info=SimpleNamespace(food="rice"),
        state=state,
        settings=config.meal,
        now=lambda: 0.0,
        publish=lambda *_, **__: None,
        publish_state=lambda *_: None,
    )
    return FeedFlow(cast(FlowContext, ctx), scoop_demo=load_scoop_demo())


def _feed(food: str | None) -> Command:
    return Command(CommandKind.FEED, CommandSource.HTTP, {} if food is None else {"food": food})


# ---------------------------------------------------------------------- routing (unit)


@pytest.mark.parametrize("said", ["peas", "the peas", "green peas", "bowl of peas", "pea"])
def test_a_food_in_the_second_bowl_opens_the_meal_on_that_bowl(said: str) -> None:
    flow = _flow()
    assert flow.prepare(_feed(said)) is CommandKind.START_MEAL
    flow.meal = None
    flow.entered(Core.IDLE, State.CALIBRATING, "start_meal")
    assert flow.bowl is not None and flow.bowl.name == "bowl of peas" and flow.bowl.food == "peas"
    assert flow.meal is not None and flow.meal.food == "peas"
    np.testing.assert_allclose(flow.bowl.scoop_centre, flow.ctx.config.poses.bowls[0].scoop_center)


def test_feed_without_a_food_and_feed_me_the_rice_stay_on_the_feeding_bowl() -> None:
    for said in (None, "rice", "the rice"):
        flow = _flow()
        assert flow.prepare(_feed(said)) is CommandKind.START_MEAL
        flow.entered(Core.IDLE, State.CALIBRATING, "start_meal")
        bowl = flow.bowl or flow.feeding_bowl()
        assert bowl.name == FEEDING_BOWL and bowl.turn is None and flow.meal is not None
        assert flow.meal.food == "rice"


def test_in_an_open_meal_feed_me_the_peas_makes_the_next_bite_peas_and_a_plain_go_keeps_it() -> None:
    flow = _flow()
    flow.prepare(Command(CommandKind.START_MEAL, CommandSource.HTTP))
    flow.entered(Core.IDLE, State.CALIBRATING, "start_meal")
    assert flow.bowl is None  # the feeding bowl
    assert flow.prepare(_feed("peas")) is CommandKind.GO
    flow.entered(Core.IDLE, State.ACQUIRING, "go")
    assert flow.bowl is not None and flow.bowl.food == "peas"
    assert flow.prepare(Command(CommandKind.GO, CommandSource.HTTP)) is None
    flow.entered(Core.IDLE, State.ACQUIRING, "go")
    assert flow.bowl is not None and flow.bowl.food == "peas", "a plain go keeps the bowl"
    flow.prepare(_feed("rice"))
    flow.entered(Core.IDLE, State.ACQUIRING, "go")
    assert flow.bowl is not None and flow.bowl.name == FEEDING_BOWL


def test_a_refused_feed_leaves_the_bowl_as_it_was() -> None:
    flow = _flow()
    flow.prepare(_feed("peas"))
    flow.entered(Core.IDLE, State.CALIBRATING, "start_meal")
    # "feed me the rice" refused by the machine (say, mid-bite): the next plain go is still peas
    flow.prepare(_feed("rice"))
    flow.prepare(Command(CommandKind.GO, CommandSource.HTTP))
    flow.entered(Core.IDLE, State.ACQUIRING, "go")
    assert flow.bowl is not None and flow.bowl.food == "peas"


def test_start_meal_with_the_food_of_another_bowl_scoops_from_it_and_other_labels_stay() -> None:
    flow = _flow()
    flow.prepare(Command(CommandKind.START_MEAL, CommandSource.HTTP, {"food": "peas"}))
    flow.entered(Core.IDLE, State.CALIBRATING, "start_meal")
    assert flow.bowl is not None and flow.bowl.food == "peas"
    flow = _flow()
    flow.prepare(Command(CommandKind.START_MEAL, CommandSource.HTTP, {"food": "fried rice"}))
    flow.entered(Core.IDLE, State.CALIBRATING, "start_meal")
    assert flow.bowl is None and flow.meal is not None and flow.meal.food == "fried rice"


@pytest.mark.parametrize(
    ("said", "reason"),
    [
        ("bread", "the bread is not in a bowl: say give me the bread"),
        ("apple", "the apple is not in a bowl: say give me the apple"),
        ("soup", "there is no soup on this table (the bowls hold rice and peas)"),
        ("bowl", "there is no bowl on this table (the bowls hold rice and peas)"),
    ],
)
def test_what_cannot_be_scooped_is_refused_and_says_what_is_there(said: str, reason: str) -> None:
    flow = _flow()
    outcome = flow.prepare(_feed(said))
    assert outcome == (False, reason, "not_available")
    assert flow.meal is None and flow.bowl is None


def test_without_a_taught_second_bowl_the_peas_are_refused_honestly() -> None:
    data = load_config(environ={}).model_dump(mode="json")
    data["poses"]["bowls"] = []
    flow = _flow(parse_config(data))
    accepted, reason, code = cast(tuple[bool, str, str], flow.prepare(_feed("peas")))
    assert not accepted and code == "not_available"
    assert "second bowl" in reason and "not taught" in reason
    assert food_refusal("soup", "rice") == "there is no soup on this table (the bowl holds rice)"


def test_spoken_feed_me_the_peas_carries_the_food_the_flow_routes() -> None:
    command = interpret(
        "robot feed me the green peas", [], person_facing=ACROSS, min_lateral_separation_m=0.03
    )
    assert isinstance(command, Command) and command.kind is CommandKind.FEED
    bowl = bowl_for(command.args["food"], _flow().other_bowls())
    assert bowl is not None and bowl.name == "bowl of peas"


def test_the_demo_is_turned_to_the_bowls_heading_and_keeps_its_shape() -> None:
    flow = _flow()
    demo = flow.scoop_demo
    (peas,) = flow.other_bowls()
    turned = peas.demo(demo)
    # the same path, turned: the same lengths and heights, the drag along the bowl's heading
    lengths = np.linalg.norm(demo.positions, axis=1)
    np.testing.assert_allclose(np.linalg.norm(turned.positions, axis=1), lengths)
    np.testing.assert_allclose(turned.positions[:, 2], demo.positions[:, 2], atol=1e-12)
    drag = turned.positions[-1] - turned.positions[0]
    heading = quat_to_matrix(flow.ctx.config.poses.bowls[0].above_quaternion)[:, 0]
    assert float(drag[:2] @ heading[:2]) > 0.03
    assert math.isclose(peas.rectangle_yaw, math.radians(60.0), abs_tol=1e-3)
    # the spoon ends level at the bowl's heading, as the recorded one ends level at the feeding bowl's
    end = quat_to_matrix(turned.quaternions[-1])
    assert end[2, 2] > math.cos(math.radians(3))
    assert float(end[:2, 0] @ heading[:2]) > 0.99
    assert Bowl.feeding(flow.ctx.config.poses, "rice").demo(demo) is demo


def test_bowls_config_is_checked() -> None:
    data = load_config(environ={}).model_dump(mode="json")
    data["poses"]["bowls"] = [dict(data["poses"]["bowls"][0]), dict(data["poses"]["bowls"][0])]
    with pytest.raises(ConfigError, match="two bowls"):
        parse_config(data)
    data["poses"]["bowls"] = [{**data["poses"]["bowls"][0], "above": [0.14, -0.29, 1.5]}]
    with pytest.raises(ConfigError, match=r"poses\.bowls\[0\]\.above"):
        parse_config(data)
    data["poses"]["bowls"] = [{**data["poses"]["bowls"][0], "above_quaternion": [0.0, 0.0, 0.0, 2.0]}]
    with pytest.raises(ConfigError, match="unit quaternion"):
        parse_config(data)


# ---------------------------------------------------------------------- the real sim


def _sim_config(data_dir: Path) -> Config:
    # The watchdog has its own tests; in lockstep the physics waits for the loop anyway, and on a loaded
    # 2-core machine a render can hold the loop past half a second.
    return sim_config(
        data_dir,
        settings={"head_motion": "still", "grain_count": 60},
        meal={"max_rescoops": 1, "bite_timeout_s": 8.0},
        watchdog_s=1.0,
    )


@pytest.fixture
async def daemon(tmp_path: Path) -> AsyncIterator[Daemon]:
    d = Daemon(_sim_config(tmp_path))
    await d.start()
    yield d
    await d.stop()


@pytest.mark.sim
async def test_feed_me_the_peas_brings_a_bite_of_peas_from_the_second_bowl(daemon: Daemon) -> None:
    c = daemon.controller
    sub = daemon.bus.subscribe(maxsize=100_000)
    said = interpret("feed me the peas", [], person_facing=ACROSS, min_lateral_separation_m=0.03)
    assert isinstance(said, Command)
    assert (await daemon.submit(said)).accepted
    second = np.asarray(daemon.config.poses.bowls[0].scoop_center)
    nearest = math.inf
    scoops: list[dict[str, Any]] = []
    bites: list[dict[str, Any]] = []

    async def collect() -> None:
        while (event := await sub.get()) is not None:
            if event.kind is EventKind.SCOOP:
                scoops.append(event.data)
            elif event.kind is EventKind.BITE:
                bites.append(event.data)

    collector = asyncio.create_task(collect())
    try:
        for _ in range(60 * 600):  # a safety net of 600 s of sim time, not a timing assertion
            if bites:
                break
            assert c.state is not State.FAULT, c.fault_message
            if c.state is Core.IDLE and c.meal is not None and c.meal.bite_index == 0:
                assert (await daemon.submit(Command(CommandKind.GO, CommandSource.HTTP))).accepted
            if c.state is State.ACQUIRING:
                tool = c.kin.tool_pose(c.driver.arm.joint_state().positions)[:3, 3]
                nearest = min(nearest, float(np.linalg.norm(tool - second)))
            await c.timers.next_tick()
    finally:
        sub.close()
        await collector
    bite = bites[0] if bites else None
    assert bite is not None, f"no bite; stuck in {c.state}"
    assert nearest < 0.02, f"the spoon came no nearer than {nearest:.3f} m to the peas' scoop centre"
    assert scoops and all(s["food"] == "peas" and s["bowl"] == "bowl of peas" for s in scoops)
    assert scoops[-1]["true_grams"] > 0.0, "no peas on the spoon at the check"
    assert bite["food"] == "peas" and bite["bowl"] == "bowl of peas"
    assert bite["result"] == "taken" and bite["true_grams"] > 0.0, bite
    meal = daemon.store.get_meal(bite["meal_id"])
    assert meal.summary.food == "peas"


def test_the_peas_bowl_has_its_own_enough_threshold_that_more_and_less_move_too() -> None:
    flow = _flow()
    (peas,) = flow.other_bowls()
    assert peas.spoon_threshold == flow.ctx.config.poses.bowls[0].spoon_threshold == 0.985
    meal_threshold = flow.ctx.config.meal.spoon_threshold
    assert flow._spoon_threshold() == meal_threshold  # no bite yet: the meal's
    flow._bite_bowl = flow.feeding_bowl()
    assert flow._spoon_threshold() == meal_threshold  # the feeding bowl: unchanged
    flow._bite_bowl = peas
    assert flow._spoon_threshold() == pytest.approx(0.985)
    flow.ctx.settings = flow.ctx.config.meal.model_copy(update={"spoon_threshold": meal_threshold - 0.02})
    assert flow._spoon_threshold() == pytest.approx(0.965), "'more' lowers the peas' threshold as well"


def test_the_peas_bowl_has_its_own_grams_line_and_the_feeding_bowl_keeps_the_fitted_one() -> None:
    flow = _flow()
    spoon = flow.ctx.config.vision.spoon
    params = flow._spoon_params()
    assert (params.grams_intercept, params.grams_slope) == (spoon.grams_intercept, spoon.grams_slope)
    flow._bite_bowl = flow.feeding_bowl()
    assert flow._spoon_params().grams_intercept == spoon.grams_intercept
    (flow._bite_bowl,) = flow.other_bowls()
    peas = flow._spoon_params()
    assert (peas.grams_intercept, peas.grams_slope) == flow.ctx.config.poses.bowls[0].grams_line
    # a spoon of peas at correlation 0.93 is about 2.3 g on the peas' line, 4.5 g on rice's
    assert 2.0 < peas.grams.grams(0.93) < 2.6 < params.grams.grams(0.93)
