import math

import numpy as np
import pytest

from feedd.errors import ConfigError, SafetyFault
from feedd.motion.delivery import (
    DeliveryGeometry,
    approach_direction,
    approach_pose,
    retreat_pose,
    stand_off_pose,
    tracking_goal,
)
from feedd.motion.rotations import quat_to_matrix, tilt_from_level

MOUTH = np.array([0.72, 0.10, 0.40])


def test_stand_off_is_20_cm_in_front_of_the_mouth_toward_the_robot_spoon_level_and_aimed() -> None:
    position, quaternion = stand_off_pose(MOUTH)
    offset = position - MOUTH
    assert np.linalg.norm(offset) == pytest.approx(0.20)
    assert offset[2] == pytest.approx(0.0)  # horizontal approach
    # Toward the robot base at the origin: on the line from the mouth to the base axis.
    toward_base = -MOUTH[:2] / np.linalg.norm(MOUTH[:2])
    assert np.allclose(offset[:2] / 0.20, toward_base)
    rotation = quat_to_matrix(quaternion)
    assert tilt_from_level(rotation) == pytest.approx(0.0, abs=1e-9)
    # The spoon tip (tool x) points at the mouth.
    assert np.allclose(rotation[:, 0], (MOUTH - position) / 0.20)


def test_approach_and_retreat_lie_on_the_same_line_with_the_same_level_spoon() -> None:
    geometry = DeliveryGeometry(distance_to_mouth=0.03)
    stand_p, stand_q = stand_off_pose(MOUTH, geometry)
    near_p, near_q = approach_pose(MOUTH, geometry)
    back_p, back_q = retreat_pose(MOUTH, geometry)
    assert np.linalg.norm(near_p - MOUTH) == pytest.approx(0.03)
    assert np.allclose(back_p, stand_p)
    direction = (MOUTH - stand_p) / np.linalg.norm(MOUTH - stand_p)
    assert np.allclose((MOUTH - near_p) / 0.03, direction)
    for q in (stand_q, near_q, back_q):
        assert np.allclose(quat_to_matrix(q), quat_to_matrix(stand_q))
        assert tilt_from_level(quat_to_matrix(q)) < 1e-9


def test_a_known_face_normal_sets_the_approach_direction() -> None:
    geometry = DeliveryGeometry(face_forward=(-1.0, 0.3, 0.2))  # looking toward -x, a little up and aside
    direction = approach_direction(MOUTH, geometry)
    assert direction[2] == 0.0 and np.linalg.norm(direction) == pytest.approx(1.0)
    assert np.allclose(direction, np.array([-1.0, 0.3, 0.0]) / math.hypot(1.0, 0.3))
    position, _ = stand_off_pose(MOUTH, geometry)
    assert np.allclose(position, MOUTH + 0.20 * direction)


def test_distance_to_mouth_is_settable_only_within_1_to_10_cm() -> None:
    DeliveryGeometry(distance_to_mouth=0.01)
    DeliveryGeometry(distance_to_mouth=0.10)
    for bad in (0.005, 0.12):
        with pytest.raises(ConfigError, match="distance_to_mouth"):
            DeliveryGeometry(distance_to_mouth=bad)
    with pytest.raises(ConfigError, match="stand_off"):
        DeliveryGeometry(stand_off=0.05, distance_to_mouth=0.08)


def test_a_mouth_straight_above_the_base_has_no_approach_direction() -> None:
    with pytest.raises(SafetyFault):
        stand_off_pose(np.array([0.0, 0.0, 0.5]))


def test_tracking_goal_follows_the_mouth_and_reports_its_loss() -> None:
    seen = {0.0: MOUTH, 1.0: MOUTH + np.array([0.0, 0.05, -0.02]), 2.0: None}
    goal = tracking_goal(lambda now: seen[now], 0.05)
    for now, mouth in seen.items():
        pose = goal(now)
        if mouth is None:
            assert pose is None
        else:
            assert pose is not None
            assert np.allclose(pose[0], approach_pose(mouth, DeliveryGeometry(distance_to_mouth=0.05))[0])


# ---------------------------------------------------------------------- the spoon tilt at the mouth


def test_tilt_about_tip_keeps_the_tip_and_tips_it_down() -> None:
    from feedd.motion.delivery import SPOON_TIP_OFFSET, tilted_about_tip
    from feedd.motion.rotations import angle_between

    rotation = np.eye(3)
    position = np.array([0.6, 0.05, 0.4])
    for degrees in (5.0, 25.0, 45.0):
        new_position, quat = tilted_about_tip(position, rotation, math.radians(degrees), SPOON_TIP_OFFSET)
        new_rotation = quat_to_matrix(quat)
        tip_before = position + rotation @ SPOON_TIP_OFFSET
        tip_after = new_position + new_rotation @ SPOON_TIP_OFFSET
        assert np.linalg.norm(tip_after - tip_before) < 1e-9
        assert math.degrees(angle_between(rotation, new_rotation)) == pytest.approx(degrees, abs=1e-6)
        assert new_rotation[2, 0] < 0  # the spoon's x (toward the mouth) points down: food slides off
        assert new_position[2] > position[2]  # the bowl rises behind the tip


def test_tilt_goal_ramps_at_its_rate_and_refuses_too_far() -> None:
    from feedd.motion.delivery import tilt_goal, tilted_about_tip
    from feedd.motion.rotations import angle_between

    goal = tilt_goal(np.zeros(3), np.eye(3), math.radians(20), math.radians(10), started=100.0)
    for now, expected in ((100.0, 0.0), (101.0, 10.0), (102.0, 20.0), (110.0, 20.0)):
        pose = goal(now)
        assert pose is not None
        assert math.degrees(angle_between(np.eye(3), quat_to_matrix(pose[1]))) == pytest.approx(
            expected, abs=1e-6
        )
    with pytest.raises(SafetyFault):
        tilted_about_tip(np.zeros(3), np.eye(3), math.radians(80), np.zeros(3))
