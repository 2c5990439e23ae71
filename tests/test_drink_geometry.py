"""The drink's motions as geometry (feedd/motion/drink.py): waypoints every 2 cm on the line, the
stand-off on the face normal, the rim under the lips, the tilt as an orbit about the rim pivot."""

from __future__ import annotations

import math

import numpy as np
import pytest

from feedd.errors import ConfigError, SafetyFault
from feedd.motion.drink import (
    LIP_DROP_M,
    LIP_OUT_M,
    TiltGoal,
    WaypointGoal,
    carry_waypoints,
    lips_pose,
    orbit,
    standoff_pose,
    tilt_of,
    tilted,
    upright_toward,
)
from feedd.motion.rotations import quat_to_matrix

MOUTH = np.array([0.72, 0.10, 0.40])
NORMAL = np.array([-math.cos(math.radians(26)), -math.sin(math.radians(26)), 0.05])  # a little upward


def test_waypoints_are_evenly_spaced_on_the_line_and_end_at_the_goal() -> None:
    start, goal = np.array([0.3, -0.4, 0.2]), np.array([0.5, 0.0, 0.4])
    points = carry_waypoints(start, goal, 0.02)
    length = float(np.linalg.norm(goal - start))
    assert len(points) == math.ceil(length / 0.02)
    steps = np.linalg.norm(np.diff(np.vstack([start, points]), axis=0), axis=1)
    assert np.all(steps[:-1] == pytest.approx(0.02)) and 0.0 < steps[-1] <= 0.02 + 1e-12
    assert np.allclose(points[-1], goal)
    # every point on the segment: no sideways error
    direction = (goal - start) / length
    offsets = (points - start) - np.outer((points - start) @ direction, direction)
    assert float(np.max(np.linalg.norm(offsets, axis=1))) < 1e-12
    assert np.allclose(carry_waypoints(goal, goal, 0.02), [goal]), "already there: one waypoint, the goal"
    with pytest.raises(ConfigError):
        carry_waypoints(start, goal, 0.0)


def test_waypoint_goal_hands_out_the_next_point_only_once_the_cup_is_near() -> None:
    points = carry_waypoints(np.zeros(3), np.array([0.1, 0.0, 0.0]), 0.02)
    tool = {"at": np.zeros(3)}
    goal = WaypointGoal(points, upright_toward([1.0, 0.0, 0.0]), lambda: tool["at"], reach=0.015)
    first, quat = goal(0.0)
    assert np.allclose(first, points[0]) and goal.progress(0.0) == 0.0
    tool["at"] = points[1] + np.array([0.0, 0.05, 0.0])  # pushed 5 cm off the line: no skipping ahead
    assert np.allclose(goal(0.1)[0], points[0])
    tool["at"] = points[0].copy()
    assert np.allclose(goal(0.2)[0], points[1]) and goal.index == 1
    tool["at"] = points[1].copy()
    assert np.allclose(goal(0.3)[0], points[2]) and 0.0 < goal.progress(0.3) < 1.0
    for point in points[2:]:  # the cup follows the points to the end
        tool["at"] = point.copy()
        goal(0.3)
    assert goal.finished(0.3) and goal.progress(0.3) == 1.0
    assert np.allclose(quat_to_matrix(quat)[:, 2], [0.0, 0.0, 1.0]), "upright all along"


def test_standoff_is_on_the_horizontal_face_normal_with_the_rim_toward_the_mouth() -> None:
    position, quat = standoff_pose(MOUTH, NORMAL, 0.20)
    flat = NORMAL * np.array([1.0, 1.0, 0.0])
    flat /= np.linalg.norm(flat)
    assert np.allclose(position, MOUTH + 0.20 * flat)
    rotation = quat_to_matrix(quat)
    assert np.allclose(rotation[:, 2], [0, 0, 1], atol=1e-9), "the cup upright"
    assert np.allclose(rotation[:, 0], -flat, atol=1e-9), "the rim pivot (tool x) toward the face"
    with pytest.raises(SafetyFault):
        standoff_pose(MOUTH, [0.0, 0.0, 1.0], 0.20)


def test_lips_pose_puts_the_rim_just_out_of_the_face_and_under_the_mouth() -> None:
    position, quat = lips_pose(MOUTH, NORMAL)
    flat = NORMAL * np.array([1.0, 1.0, 0.0])
    flat /= np.linalg.norm(flat)
    assert float(np.dot(position - MOUTH, flat)) == pytest.approx(LIP_OUT_M)
    assert position[2] == pytest.approx(MOUTH[2] - LIP_DROP_M)
    assert tilt_of(quat_to_matrix(quat)) == pytest.approx(0.0, abs=1e-6)


def test_tilt_turns_about_the_rim_toward_the_person_and_the_hand_orbits_the_pivot() -> None:
    upright = upright_toward([0.9, 0.44, 0.0])
    for angle in (10.0, 35.0, 70.0):
        rotation = quat_to_matrix(tilted(upright, angle))
        assert tilt_of(rotation) == pytest.approx(angle, abs=1e-6)
        # the cup's mouth tips toward its heading (the person), not away
        assert float(np.dot(rotation[:, 2], quat_to_matrix(upright)[:, 0])) > 0.0
    # The pivot 4 cm out and 5 cm up from the hand (like a held cup's rim): the hand's points for each
    # angle stay at the pivot's lever from it, on a circle in the plane normal to the tilt axis.
    offset = np.eye(4)
    offset[:3, 3] = [0.04, 0.0, 0.05]
    pivot = np.array([0.6, 0.05, 0.39])
    angles = np.linspace(0.0, 70.0, 15)
    hands = orbit(pivot, upright, offset, angles)
    radii = np.linalg.norm(hands - pivot, axis=1)
    assert np.allclose(radii, math.hypot(0.04, 0.05))
    axis = quat_to_matrix(upright)[:, 1]
    assert np.allclose((hands - pivot) @ axis, 0.0, atol=1e-12), "the orbit is in one plane"
    assert np.linalg.norm(hands[-1] - hands[0]) > 0.03, "the hand really moves round the pivot"


def test_tilt_goal_keeps_the_pivot_and_turns_at_the_set_speed() -> None:
    upright = upright_toward([1.0, 0.0, 0.0])
    pivot = np.array([0.6, 0.0, 0.4])
    goal = TiltGoal(pivot, upright, 10.0, 30.0, speed_dps=8.0)
    assert goal.duration == pytest.approx(2.5)
    p0, q0 = goal(5.0)  # the clock starts at the first call
    p1, q1 = goal(6.25)
    p2, q2 = goal(9.0)
    assert np.allclose(p0, pivot) and np.allclose(p1, pivot) and np.allclose(p2, pivot)
    assert tilt_of(quat_to_matrix(q0)) == pytest.approx(10.0, abs=1e-6)
    assert tilt_of(quat_to_matrix(q1)) == pytest.approx(20.0, abs=1e-6)
    assert tilt_of(quat_to_matrix(q2)) == pytest.approx(30.0, abs=1e-6)
    assert not goal.finished(7.0) and goal.finished(7.5)
    back = TiltGoal(pivot, upright, 30.0, 0.0, speed_dps=16.0)
    back(0.0)
    assert tilt_of(quat_to_matrix(back(5.0)[1])) == pytest.approx(0.0, abs=1e-6)
    with pytest.raises(ConfigError):
        TiltGoal(pivot, upright, 0.0, 10.0, speed_dps=0.0)


def test_a_rim_point_moved_round_the_cup_stays_on_its_rim_and_turns_counter_clockwise() -> None:
    from feedd.drivers.protocol import ToolName
    from feedd.motion.tools import round_the_cup, turned_half
    from sim.tools import tool_frames

    frames = tool_frames()
    grasp = frames[ToolName.GRASP]

    def in_rim(frame: np.ndarray) -> np.ndarray:  # the grasp point (on the cup's axis) in a rim frame
        return frame[:3, :3].T @ (grasp.offset[:3, 3] - frame[:3, 3])

    for held in (frames[ToolName.CUP_RIM], turned_half(frames[ToolName.CUP_RIM], grasp)):
        f = held.offset
        assert np.allclose(round_the_cup(held, grasp, 0.0).offset, f)
        assert np.allclose(round_the_cup(round_the_cup(held, grasp, 30.0), grasp, -30.0).offset, f)
        for degrees in (45.0, 90.0, -120.0):
            moved = round_the_cup(held, grasp, degrees).offset
            assert np.allclose(in_rim(moved), in_rim(f)), "same radius and height over the grasp point"
            assert np.allclose(moved[:3, 2], f[:3, 2]), "the cup's axis is not turned"
        # Counter-clockwise about the cup's axis: a quarter turn puts the point where the rim frame's
        # +y was, and its x (out to the rim) along that +y.
        quarter = round_the_cup(held, grasp, 90.0).offset
        radius = float(-in_rim(f)[0])
        axis_point = f[:3, 3] - radius * f[:3, 0]
        assert np.allclose(quarter[:3, 3], axis_point + radius * f[:3, 1], atol=1e-9)
        assert np.allclose(quarter[:3, 0], f[:3, 1], atol=1e-9)
