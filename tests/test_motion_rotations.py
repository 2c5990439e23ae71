import math

import numpy as np
import pytest

from feedd.motion.rotations import (
    angle_between,
    level_orientation,
    limit_rotation,
    matrix_to_quat,
    matrix_to_rotation_vector,
    pitch_matrix,
    pose_matrix,
    quat_multiply,
    quat_to_matrix,
    quat_to_rotation_vector,
    rotation_between,
    rotation_vector_to_matrix,
    rotation_vector_to_quat,
    slerp,
    tilt_from_level,
    yaw_matrix,
    yaw_quat,
)


def random_quats(n: int, seed: int = 1) -> np.ndarray:
    q = np.random.default_rng(seed).normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def test_quaternion_matrix_round_trip_for_random_rotations() -> None:
    for q in random_quats(200):
        r = quat_to_matrix(q)
        assert np.allclose(r @ r.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(r) == pytest.approx(1.0)
        back = matrix_to_quat(r)
        # q and -q are one rotation; matrix_to_quat picks w >= 0.
        assert back[3] >= 0.0
        assert np.allclose(back, q if q[3] >= 0 else -q, atol=1e-9)


def test_quaternion_convention_is_xyzw() -> None:
    # 90 degrees about z, written (x, y, z, w): base x goes to base y.
    q = np.array([0.0, 0.0, math.sin(math.pi / 4), math.cos(math.pi / 4)])
    assert np.allclose(quat_to_matrix(q) @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=1e-12)


def test_matrix_to_quat_is_stable_near_half_turns() -> None:
    for axis in ([1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 0], [1, -2, 3]):
        axis = np.asarray(axis, float) / np.linalg.norm(axis)
        for angle in (math.pi - 1e-7, math.pi, math.pi - 1e-3):
            r = rotation_vector_to_matrix(axis * angle)
            assert np.allclose(quat_to_matrix(matrix_to_quat(r)), r, atol=1e-9)
            v = matrix_to_rotation_vector(r)
            assert np.linalg.norm(v) == pytest.approx(angle, abs=1e-6)


def test_rotation_vector_round_trip_including_tiny_angles() -> None:
    rng = np.random.default_rng(2)
    for scale in (1e-10, 1e-6, 1e-3, 0.5, 2.5):
        for _ in range(20):
            axis = rng.normal(size=3)
            v = axis / np.linalg.norm(axis) * scale
            assert np.allclose(
                quat_to_rotation_vector(rotation_vector_to_quat(v)), v, atol=1e-12 + 1e-9 * scale
            )


def test_rotation_between_is_expressed_in_the_base_frame() -> None:
    for qa, qb in zip(random_quats(50, 3), random_quats(50, 4), strict=True):
        ra, rb = quat_to_matrix(qa), quat_to_matrix(qb)
        w = rotation_between(ra, rb)
        assert np.allclose(rotation_vector_to_matrix(w) @ ra, rb, atol=1e-9)
        assert angle_between(ra, rb) == pytest.approx(np.linalg.norm(w))
        assert 0.0 <= angle_between(ra, rb) <= math.pi + 1e-12


def test_quat_multiply_composes_like_matrices() -> None:
    for qa, qb in zip(random_quats(30, 5), random_quats(30, 6), strict=True):
        assert np.allclose(quat_to_matrix(quat_multiply(qa, qb)), quat_to_matrix(qa) @ quat_to_matrix(qb))


def test_limit_rotation_caps_the_angle_and_keeps_the_axis() -> None:
    v = np.array([0.3, -0.4, 1.2])
    limited = limit_rotation(v, 0.1)
    assert np.linalg.norm(limited) == pytest.approx(0.1)
    assert np.allclose(limited / 0.1, v / np.linalg.norm(v))
    small = np.array([0.01, 0.0, 0.0])
    assert np.array_equal(limit_rotation(small, 0.1), small)


def test_slerp_ends_midpoint_and_short_way_round() -> None:
    qa, qb = random_quats(2, 7)
    assert np.allclose(slerp(qa, qb, 0.0), qa)
    assert np.allclose(quat_to_matrix(slerp(qa, qb, 1.0)), quat_to_matrix(qb), atol=1e-9)
    ra, rb = quat_to_matrix(qa), quat_to_matrix(qb)
    mid = quat_to_matrix(slerp(qa, qb, 0.5))
    assert angle_between(ra, mid) == pytest.approx(angle_between(ra, rb) / 2, abs=1e-9)
    # Given -qb (the same rotation) slerp still takes the shorter arc.
    assert np.allclose(quat_to_matrix(slerp(qa, -qb, 0.5)), mid, atol=1e-9)


def test_level_orientation_points_x_along_the_heading_with_z_up() -> None:
    r = level_orientation([0.72, 0.10, 0.3])
    assert tilt_from_level(r) == pytest.approx(0.0, abs=1e-12)
    heading = np.array([0.72, 0.10, 0.0]) / np.hypot(0.72, 0.10)
    assert np.allclose(r[:, 0], heading)
    assert tilt_from_level(rotation_vector_to_matrix([0.2, 0.0, 0.0])) == pytest.approx(0.2)
    with pytest.raises(ValueError):
        level_orientation([0.0, 0.0, 1.0])


def test_yaw_and_pitch_turn_about_z_and_y_as_their_rotation_vectors_do() -> None:
    for angle in (-2.5, -0.3, 0.0, 0.7, 3.0):
        assert np.allclose(quat_to_matrix(yaw_quat(angle)), rotation_vector_to_matrix([0.0, 0.0, angle]))
        assert np.allclose(yaw_matrix(angle), rotation_vector_to_matrix([0.0, 0.0, angle]))
        assert np.allclose(pitch_matrix(angle), rotation_vector_to_matrix([0.0, angle, 0.0]))
    # A positive pitch in the tool frame (x forward, z up) tips the tip (+x) down.
    assert (pitch_matrix(0.3) @ np.array([1.0, 0.0, 0.0]))[2] < 0.0


def test_pose_matrix_places_the_rotation_and_the_position() -> None:
    q = random_quats(1, 3)[0]
    pose = pose_matrix([0.1, -0.2, 0.3], 2.0 * q)  # any scale of a quaternion is the same rotation
    assert np.allclose(pose[:3, :3], quat_to_matrix(q))
    assert np.array_equal(pose[:3, 3], [0.1, -0.2, 0.3])
    assert np.array_equal(pose[3], [0.0, 0.0, 0.0, 1.0])
    with pytest.raises(ValueError):
        pose_matrix([0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0])
