"""Portion control in the feed flow, on the kinematic fake (logic only; the real sim: test_portion_sim.py).

The fake's spoon camera shows an empty synthetic spoon until the spoon dips into the bowl, then a
spoon covered with food; the calibration given here maps its area to grams so that frame passes a
5 g target. The fake has no depth: 3D falls back to 2D and must say so.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from feedd.commands import Command, CommandKind, CommandSource
from feedd.errors import BadInput
from feedd.events import Event, EventBus, EventKind
from feedd.flows import MealController, State
from feedd.vision.portion import calibration_from_knots
from feedd.vision.portion.stored import FoodPortion
from tests.fakes import dip_demo, fake_driver, make_config
from tests.test_meal_machine import _wait_state

TICK_S = 1.0 / 60.0


def _fake_rice() -> FoodPortion:
    # The synthetic spoon's head is 7047 px; its covered frame hides 5276 px of it: about 10.5 g here.
    return FoodPortion(
        food="rice",
        area_grams=calibration_from_knots([0.0, 7047.0], [0.0, 14.0], "px"),
        volume_grams=calibration_from_knots([0.0, 10.0], [0.0, 14.0], "cm3"),
        speed_mps=0.015,
        capacity_grams=12.0,
        camera=(160, 120),
    )


async def _controller(
    portion: str = "off", bite_grams: float = 5.0, **meal: Any
) -> tuple[MealController, EventBus]:
    # The config's own check reads the shipped calibration (feedd/data): portion control is switched on
    # as a settings change, which the flow checks against the calibration given here.
    config = make_config(**meal)
    driver, _world = fake_driver(config)
    bus = EventBus(driver.clock.now)
    controller = MealController(
        driver, config, bus, lockstep=True, scoop_demo=dip_demo(), portions={"rice": _fake_rice()}
    )
    await controller.start()
    controller.update_settings({"portion": portion, "bite_grams": bite_grams})
    return controller, bus


async def _one_scoop(
    controller: MealController, bus: EventBus
) -> tuple[list[Event], list[tuple[float, str, Any]]]:
    """Start a meal and scoop once, recording every event and, each tick, (time, motion, tool point)."""
    events: list[Event] = []
    bus.listen(events.append)
    track: list[tuple[float, str, Any]] = []
    assert (await controller.submit(Command(CommandKind.START_MEAL, CommandSource.CLI))).accepted
    await _wait_state(controller, State.IDLE)
    assert (await controller.submit(Command(CommandKind.GO, CommandSource.CLI))).accepted
    for _ in range(20_000):
        motion = controller.motion
        tool = controller.kin.tool_pose(controller.driver.arm.joint_state().positions)[:3, 3]
        track.append((controller.clock.now(), motion.name if motion else "", tool.copy()))
        if any(e.kind is EventKind.SCOOP for e in events):
            break
        assert controller.state is not State.FAULT, controller.fault_message
        await controller.timers.next_tick()
    return events, track


def _portion_events(events: list[Event], action: str) -> list[dict[str, Any]]:
    return [
        e.data
        for e in events
        if e.kind is EventKind.PERCEPTION
        and e.data.get("sensor") == "portion"
        and e.data.get("action") == action
    ]


async def test_a_scoop_that_sees_the_target_stops_within_one_control_tick() -> None:
    controller, bus = await _controller(portion="2d", bite_grams=5.0, autonomy="bite")
    try:
        events, track = await _one_scoop(controller, bus)
        stops = _portion_events(events, "stop")
        assert len(stops) == 1, "the estimate reached the target once and stopped the scoop"
        stop = stops[0]
        assert stop["estimated_grams"] >= 5.0 and stop["mode"] == "2d"
        assert stop["stop_latency_s"] <= TICK_S + 1e-9, "stopped within the tick the estimate came in"
        # The spoon went no further along the scoop: the scoop motion ended within one tick of the frame
        # that crossed, the tool at most a millimetre from where it was then; then the stopped scoop lifted.
        scoop_ticks = [(t, p) for t, name, p in track if name == "scoop"]
        assert scoop_ticks[-1][0] - stop["frame_stamp"] <= TICK_S + 1e-9
        at_cross = next(p for t, p in scoop_ticks if t >= stop["frame_stamp"] - 1e-9)
        travel = max(float(np.linalg.norm(p - at_cross)) for t, p in scoop_ticks if t >= stop["frame_stamp"])
        assert travel < 0.001, f"the spoon kept going {travel * 1000:.1f} mm after the stop"
        names = [name for _, name, _ in track]
        assert "portion_lift" in names and names.index("portion_lift") > names.index("scoop")
        scoop = next(e.data for e in events if e.kind is EventKind.SCOOP)
        assert scoop["portion"] == "2d" and scoop["portion_mode"] == "2d"
        assert scoop["portion_stopped"] is True and scoop["target_grams"] == 5.0
        assert scoop["enough"] is True and scoop["estimated_grams"] == pytest.approx(stop["estimated_grams"])
    finally:
        await controller.stop()


async def test_a_scoop_that_never_reaches_the_target_ends_short_and_re_scoops() -> None:
    controller, bus = await _controller(portion="2d", bite_grams=11.5, autonomy="bite", max_rescoops=1)
    try:
        events, _track = await _one_scoop(controller, bus)
        assert not _portion_events(events, "stop"), "10.5 g never reaches 11.5 g"
        scoop = next(e.data for e in events if e.kind is EventKind.SCOOP)
        assert scoop["portion_stopped"] is False
        # the spoon check decides as without portion control: this one says enough (a full fake spoon)
        assert scoop["enough"] is True
    finally:
        await controller.stop()


async def test_without_depth_3d_falls_back_to_2d_and_says_so() -> None:
    controller, bus = await _controller(portion="3d", bite_grams=5.0, autonomy="bite")
    try:
        events, _track = await _one_scoop(controller, bus)
        fallbacks = _portion_events(events, "fallback")
        assert fallbacks and "no depth" in fallbacks[0]["reason"]
        stop = _portion_events(events, "stop")[0]
        assert stop["mode"] == "2d"
        scoop = next(e.data for e in events if e.kind is EventKind.SCOOP)
        assert scoop["portion"] == "3d" and scoop["portion_mode"] == "2d"
        assert "no depth" in scoop["portion_note"] and "2D" in scoop["portion_note"]
    finally:
        await controller.stop()


async def test_a_bite_size_the_spoon_cannot_hold_is_refused_with_its_range() -> None:
    controller, _bus = await _controller()
    try:
        with pytest.raises(BadInput) as refused:
            controller.update_settings({"portion": "2d", "bite_grams": 20.0})
        assert refused.value.code == "target_out_of_range"
        assert "up to 12.00 g" in refused.value.message and "rice" in refused.value.message
        assert controller.settings.portion.value == "off", "a refused change changes nothing"
        assert controller.update_settings({"portion": "2d", "bite_grams": 6.0}).bite_grams == 6.0
    finally:
        await controller.stop()


async def test_auto_picks_2d_above_the_speed_crossover_and_says_the_heap_was_not_checked() -> None:
    controller, bus = await _controller(portion="auto", bite_grams=5.0, autonomy="bite")
    try:
        events, _track = await _one_scoop(controller, bus)
        stop = _portion_events(events, "stop")[0]
        assert stop["mode"] == "2d" and "above the 12.6 mm/s crossover" in stop["reason"]
        assert "heap not checked" in stop["reason"], "the fake has no camera that sees the bowl's depth"
        scoop = next(e.data for e in events if e.kind is EventKind.SCOOP)
        assert scoop["portion"] == "auto" and scoop["portion_mode"] == "2d"
    finally:
        await controller.stop()
