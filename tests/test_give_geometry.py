"""The give flow's geometry and its resolution of descriptions (pure: no sim)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from feedd.inputs.scene import SceneObject as SpokenObject
from feedd.motion.handover import (
    MAX_GRASP_DEPTH_M,
    MIN_GRASP_ABOVE_TABLE_M,
    distance_from_body,
    grasp_yaw,
    handover_path,
    pick_points,
    tool_goal,
    upright,
)
from feedd.motion.rotations import quat_to_matrix
from feedd.scene import Refusal, SceneObject, SceneTable, resolve
from feedd.scene.table import VOCABULARY, from_spoken
from feedd.vision.objects import ObjectCandidate, ObjectClass

MOUTH = np.array([0.72, 0.10, 0.40])
ACROSS = (-1.0, 0.0, 0.0)  # the person looks along -x, toward the robot


def test_the_handover_is_300_mm_down_then_forward_to_250_mm_from_the_body() -> None:
    path = handover_path(MOUTH, ACROSS, down_m=0.30, from_body_m=0.25, approach_m=0.15)
    assert path.face[2] == pytest.approx(MOUTH[2])
    assert path.lowered == pytest.approx(path.face - [0, 0, 0.30])
    assert path.handover[2] == pytest.approx(MOUTH[2] - 0.30)
    assert distance_from_body(path.handover, MOUTH, ACROSS) == pytest.approx(0.25)
    assert distance_from_body(path.lowered, MOUTH, ACROSS) == pytest.approx(0.40)
    # "forward" is toward the person only: the last leg is horizontal, along the facing direction
    leg = path.handover - path.lowered
    assert leg[2] == pytest.approx(0.0) and leg @ np.array(ACROSS) < 0
    assert np.cross(leg, ACROSS) == pytest.approx([0, 0, 0])
    turned = handover_path(MOUTH, (0.0, 1.0, 0.0), down_m=0.2, from_body_m=0.3)
    assert turned.handover[:2] == pytest.approx([0.72, 0.40])
    with pytest.raises(ValueError):
        handover_path(MOUTH, (0.0, 0.0, 1.0), down_m=0.3, from_body_m=0.25)


def test_a_tool_goal_puts_the_grasp_point_where_it_was_asked() -> None:
    offset = np.eye(4)
    offset[:3, 3] = [-0.155, 0.0, 0.03]  # the grasp point behind and above the spoon bowl
    target = np.array([0.1, -0.5, 0.04])
    position, quat = tool_goal(target, upright(0.7), offset)
    tool = np.eye(4)
    tool[:3, :3], tool[:3, 3] = quat_to_matrix(quat), position
    grasp = tool @ offset
    assert grasp[:3, 3] == pytest.approx(target)
    assert grasp[:3, 2] == pytest.approx([0, 0, 1])  # upright
    assert math.atan2(grasp[1, 0], grasp[0, 0]) == pytest.approx(0.7)


def test_an_elongated_object_is_gripped_across_its_short_side() -> None:
    along_y = np.array([0.0, 1.0, 0.0])
    yaw = grasp_yaw(0.3, long_axis=along_y, elongated=True)
    # the fingers travel along the grasp frame's y: its x goes along the long side
    assert yaw == pytest.approx(math.pi / 2)
    assert grasp_yaw(-2.0, long_axis=along_y, elongated=True) == pytest.approx(-math.pi / 2)
    assert grasp_yaw(0.4, long_axis=along_y, elongated=False) == pytest.approx(0.4)


def test_pick_points_grasp_at_the_centroid_but_not_into_the_table() -> None:
    jar = pick_points([0.0, -0.4, 0.0335], 0.067, lift_m=0.12)
    assert jar.grasp == pytest.approx([0.0, -0.4, 0.0335], abs=0.002)  # at the centroid
    assert jar.above[2] > 0.067 and jar.lifted[2] == pytest.approx(jar.grasp[2] + 0.12)
    flat = pick_points([0.0, -0.6, 0.006], 0.012, lift_m=0.1)
    assert flat.grasp[2] == pytest.approx(MIN_GRASP_ABOVE_TABLE_M)
    bottle = pick_points([0.14, -0.56, 0.078], 0.156, lift_m=0.1)  # held by its neck, not its middle
    assert bottle.grasp[2] == pytest.approx(0.156 - MAX_GRASP_DEPTH_M)


def _candidate(kind: ObjectClass, colours: tuple[str, ...], x: float, y: float) -> ObjectCandidate:
    return ObjectCandidate(
        label=0, pixel_centroid=(0.0, 0.0), bbox=(10, 20, 30, 40), area_px=100, colours=colours,
        top_colour=colours[0], height=0.06, length=0.05, width=0.05, flat_top=0.9, circularity=0.9,
        kind=kind, centre_in_camera=np.array([x, y, 0.03]), long_axis_in_camera=np.array([1.0, 0.0, 0.0]),
    )  # fmt: skip


def test_two_red_jars_are_ambiguous_until_a_side_is_said_and_the_status_has_boxes() -> None:
    table = SceneTable()
    table.update(
        [_candidate("jar", ("red",), -0.1, -0.42), _candidate("jar", ("red",), -0.1, -0.60)], np.eye(4), 10.0
    )
    refusal = resolve("the red jar", table, now=10.2)
    assert isinstance(refusal, Refusal) and refusal.code == "ambiguous"
    assert refusal.reason == "two red jars: left or right?"
    left = resolve("the red jar on the left", table, now=10.2)
    assert isinstance(left, SceneObject) and left.position[1] == pytest.approx(-0.60)  # -y: the left
    shown = left.as_status()
    assert shown["bbox_px"] == [10, 20, 30, 40] and shown["side"] == "left" and shown["name"] == "red jar"
    assert left.long_axis is not None and left.long_axis == pytest.approx([1.0, 0.0, 0.0])
    again = table.get(left.id, 10.2)
    assert again is not None and again.position == pytest.approx(left.position)
    assert table.get(999, 10.2) is None


def test_a_spoken_scene_resolves_through_the_same_resolver_and_the_vocabulary_covers_the_table() -> None:
    spoken = [
        SpokenObject("medicine jar", "blue", (0.5, 0.2, 0.0)),
        SpokenObject("bottle", "green", (0.5, -0.2, 0.0)),
    ]
    scene = from_spoken(spoken, ACROSS)
    chosen = resolve("the medicine jar with blue cover", scene, now=0.0)
    assert isinstance(chosen, SceneObject) and spoken[chosen.id].name == "medicine jar"
    assert [o.side for o in scene] == ["right", "left"]
    names = {o.name for o in VOCABULARY}
    assert {"jar", "medicine jar", "bottle", "thermometer", "apple", "bread", "peas"} <= names


def test_spoken_words_reach_the_flow_unresolved_when_the_speech_side_has_no_scene() -> None:
    from feedd.commands import Command, CommandKind
    from feedd.inputs.intents import interpret

    give = interpret(
        "robot give me the red jar on the left", [], person_facing=ACROSS, min_lateral_separation_m=0.03
    )
    assert isinstance(give, Command) and give.kind is CommandKind.GIVE
    assert give.args["description"] == "the red jar on the left" and "object" not in give.args
    feed = interpret("feed me the peas", [], person_facing=ACROSS, min_lateral_separation_m=0.03)
    assert isinstance(feed, Command) and feed.kind is CommandKind.FEED and feed.args["food"] == "peas"


def test_food_that_is_not_in_the_feeding_bowl_is_refused_honestly() -> None:
    from feedd.scene.resolve import food_refusal

    assert food_refusal("bread", "rice") == "the bread is not in a bowl: say give me the bread"
    assert "second bowl" in food_refusal("peas", "rice")
    assert food_refusal("soup", "rice") == "there is no soup on this table (the bowl holds rice)"


async def test_a_give_that_cannot_be_taken_is_refused_at_once_with_its_reason_and_code() -> None:
    import dataclasses

    from feedd.commands import Command, CommandKind, CommandSource
    from feedd.drivers.protocol import ToolFrame, ToolName
    from feedd.events import EventBus
    from feedd.flows import MealController
    from tests.fakes import dip_demo, fake_driver, make_config

    config = make_config()
    driver, _world = fake_driver(config)
    no_gripper = MealController(
        driver, config, EventBus(driver.clock.now), lockstep=True, scoop_demo=dip_demo()
    )
    await no_gripper.start()
    try:
        said = await no_gripper.submit(
            Command(CommandKind.GIVE, CommandSource.HTTP, {"description": "the jar"})
        )
        assert not said.accepted and said.code == "not_available" and "gripper" in said.reason
        opened = await no_gripper.submit(Command(CommandKind.OPEN, CommandSource.HTTP))
        assert not opened.accepted and "nothing in the gripper" in opened.reason
    finally:
        await no_gripper.stop()
    driver, _world = fake_driver(config)
    tools = {**driver.info.tools, ToolName.GRASP: ToolFrame(ToolName.GRASP, np.eye(4))}
    driver.info = dataclasses.replace(driver.info, tools=tools)
    c = MealController(driver, config, EventBus(driver.clock.now), lockstep=True, scoop_demo=dip_demo())
    await c.start()
    try:
        for args, code in (
            ({}, "bad_input"),
            ({"description": "   "}, "bad_input"),
            ({"description": "jar " * 100}, "bad_input"),
            ({"object_id": "3"}, "bad_input"),
            ({"object_id": True}, "bad_input"),
        ):
            result = await c.submit(Command(CommandKind.GIVE, CommandSource.HTTP, args))
            assert not result.accepted and result.code == code and result.reason, args
            assert c.state.value == "idle"
    finally:
        await c.stop()


def test_what_the_fingers_cannot_hold_is_not_picked_up_even_when_tapped() -> None:
    from dataclasses import replace

    from feedd.flows.give import not_handed_over

    table = SceneTable()
    # The drinking cup on its stand, as the workspace camera sees it: one grey blob 89 mm across.
    stand = replace(_candidate("object", ("grey", "blue"), -0.1, -0.42), width=0.089, length=0.103)
    table.update(
        [stand, _candidate("jar", ("red",), -0.1, -0.60), _candidate("cup", ("white",), 0.1, -0.5)],
        np.eye(4),
        1.0,
    )
    seen = {o.name: o for o in table.snapshot(1.0)}
    refusal = not_handed_over(seen["object"], "rice")
    assert refusal == Refusal(
        "not_graspable", "the grey object is 89 mm across: the fingers hold at most 70 mm"
    )
    assert not_handed_over(seen["cup"], "rice") == Refusal(
        "not_graspable", "a cup is drunk from, not handed over: say drink"
    )
    assert not_handed_over(seen["jar"], "rice") is None
