"""The object table and resolving a description against it: unique, ambiguous, none, stale, sides."""

from __future__ import annotations

import numpy as np
import pytest

from feedd.scene import Refusal, SceneObject, SceneTable, resolve
from feedd.vision.objects import ObjectCandidate, ObjectClass

CAMERA_IS_BASE = np.eye(4)  # candidates given straight in the base frame


def _candidate(
    kind: ObjectClass, colours: tuple[str, ...], x: float, y: float, top: str = ""
) -> ObjectCandidate:
    return ObjectCandidate(
        label=0, pixel_centroid=(0.0, 0.0), bbox=(0, 0, 1, 1), area_px=100, colours=colours,
        top_colour=top or colours[0], height=0.06, length=0.05, width=0.05, flat_top=0.9, circularity=0.9,
        kind=kind, centre_in_camera=np.array([x, y, 0.03]),
    )  # fmt: skip


def _table(*candidates: ObjectCandidate, stamp: float = 100.0) -> SceneTable:
    table = SceneTable()
    table.update(candidates, CAMERA_IS_BASE, stamp)
    return table


# The person faces -x: their left is -y, their right +y.
JAR_LEFT = _candidate("jar", ("red",), 0.1, -0.60)
JAR_RIGHT = _candidate("jar", ("red",), 0.1, -0.40)
MEDICINE = _candidate("jar", ("blue", "white"), 0.0, -0.37)
BOTTLE = _candidate("bottle", ("green",), 0.2, -0.63)
APPLE = _candidate("apple", ("red",), 0.0, -0.50)


def test_a_unique_description_resolves_to_its_object() -> None:
    table = _table(JAR_RIGHT, MEDICINE, BOTTLE, APPLE)
    chosen = resolve("the red jar", table, now=100.5)
    assert isinstance(chosen, SceneObject)
    assert chosen.name == "jar" and chosen.colours == ("red",)
    assert chosen.position == pytest.approx([0.1, -0.40, 0.03])
    assert chosen.age == pytest.approx(0.5)


def test_with_a_colour_cover_and_a_qualifier_noun() -> None:
    table = _table(JAR_RIGHT, MEDICINE, BOTTLE)
    chosen = resolve("the medicine jar with blue cover", table, now=100.0)
    assert isinstance(chosen, SceneObject) and chosen.colours == ("blue", "white")
    assert isinstance(resolve("a slice of apple", _table(APPLE, BOTTLE), now=100.0), SceneObject)


def test_two_matches_without_a_side_are_refused_saying_what_is_ambiguous() -> None:
    refusal = resolve("the red jar", _table(JAR_LEFT, JAR_RIGHT, BOTTLE), now=100.0)
    assert refusal == Refusal("ambiguous", "two red jars: left or right?")


def test_left_and_right_are_the_persons_own() -> None:
    table = _table(JAR_LEFT, JAR_RIGHT, BOTTLE)
    left = resolve("the red jar on the left", table, now=100.0)
    right = resolve("the red jar on the right", table, now=100.0)
    assert isinstance(left, SceneObject) and left.position[1] == pytest.approx(-0.60)
    assert isinstance(right, SceneObject) and right.position[1] == pytest.approx(-0.40)
    # Seen by a person facing +x instead, the same jars swap sides.
    turned = resolve("the red jar on the left", table, now=100.0, person_facing=(1.0, 0.0, 0.0))
    assert isinstance(turned, SceneObject) and turned.position[1] == pytest.approx(-0.40)


def test_sides_in_the_snapshot_are_relative_to_the_other_objects() -> None:
    sides = {
        round(float(o.position[1]), 2): o.side for o in _table(JAR_LEFT, APPLE, JAR_RIGHT).snapshot(100.0)
    }
    assert sides == {-0.60: "left", -0.50: "middle", -0.40: "right"}


def test_two_matches_side_by_side_cannot_be_told_apart_by_a_side() -> None:
    close = _candidate("jar", ("red",), 0.25, -0.41)
    refusal = resolve("the red jar on the left", _table(JAR_RIGHT, close), now=100.0)
    assert isinstance(refusal, Refusal) and refusal.code == "ambiguous"


def test_a_lone_match_on_the_other_side_is_refused() -> None:
    refusal = resolve("the bottle on the right", _table(JAR_RIGHT, MEDICINE, BOTTLE), now=100.0)
    assert refusal == Refusal("wrong_side", "the green bottle is on your left, not your right")


def test_nothing_matching_is_refused_with_what_is_there() -> None:
    refusal = resolve("the red jar", _table(MEDICINE, BOTTLE, APPLE), now=100.0)
    assert refusal == Refusal(
        "not_seen", "no red jar in view; I see: a blue jar, a green bottle, a red apple"
    )
    unknown = resolve("the remote control", _table(BOTTLE), now=100.0)
    assert isinstance(unknown, Refusal) and unknown.code == "not_seen"
    empty = resolve("the red jar", SceneTable(), now=100.0)
    assert isinstance(empty, Refusal) and empty.code == "no_objects"


def test_a_stale_table_or_a_stale_match_is_refused() -> None:
    table = _table(JAR_RIGHT, BOTTLE, stamp=100.0)
    stale = resolve("the red jar", table, now=110.0, max_age_s=3.0)
    assert isinstance(stale, Refusal) and stale.code == "stale"
    # The jar was hidden in the newer frame (the arm in front of it): the bottle is fresh, the jar is not.
    table.update([BOTTLE], CAMERA_IS_BASE, stamp=109.0)
    hidden = resolve("the red jar", table, now=110.0, max_age_s=3.0)
    assert isinstance(hidden, Refusal) and hidden.code == "stale"
    assert isinstance(resolve("the bottle", table, now=110.0, max_age_s=3.0), SceneObject)


def test_an_object_seen_again_keeps_its_entry_and_one_gone_long_is_forgotten() -> None:
    table = _table(JAR_RIGHT, BOTTLE, stamp=0.0)
    first = {o.name: o.id for o in table.snapshot(0.0)}
    moved = _candidate("jar", ("red",), 0.11, -0.41)
    table.update([moved, BOTTLE], CAMERA_IS_BASE, stamp=1.0)
    again = {o.name: o for o in table.snapshot(1.0)}
    assert again["jar"].id == first["jar"] and again["jar"].position == pytest.approx([0.11, -0.41, 0.03])
    table.update([BOTTLE], CAMERA_IS_BASE, stamp=40.0)
    assert [o.name for o in table.snapshot(40.0)] == ["bottle"]


def test_unclear_words_are_refused() -> None:
    refusal = resolve("the jar with stripes", _table(JAR_RIGHT), now=100.0)
    assert isinstance(refusal, Refusal) and refusal.code == "unclear"
    assert resolve("the", _table(JAR_RIGHT), now=100.0) == Refusal(
        "unclear", "which object? Say its name, colour or side"
    )
