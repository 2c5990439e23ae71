"""The three-point camera-to-robot calibration (rigid fit), on known transforms."""

from __future__ import annotations

import math

import numpy as np
import pytest

from feedd.vision.calibration import (
    CalibrationError,
    fit_rigid_transform,
    pose_error,
    three_point_calibration,
)


def _pose(yaw: float, pitch: float, translation: tuple[float, float, float]) -> np.ndarray:
    cy, sy, cp, sp = math.cos(yaw), math.sin(yaw), math.cos(pitch), math.sin(pitch)
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    rx = np.array([[1, 0, 0], [0, cp, -sp], [0, sp, cp]])
    pose = np.eye(4)
    pose[:3, :3], pose[:3, 3] = rz @ rx, translation
    return pose


TRUE = _pose(0.7, 2.6, (0.02, -0.32, 0.72))
BASE_POINTS = np.array([[0.14, -0.36, 0.02], [0.02, -0.655, 0.006], [-0.10, -0.42, 0.03]])


def _in_camera(points: np.ndarray, pose: np.ndarray) -> np.ndarray:
    return (points - pose[:3, 3]) @ pose[:3, :3]


def test_three_exact_points_give_the_transform_back() -> None:
    fit = three_point_calibration(_in_camera(BASE_POINTS, TRUE), BASE_POINTS)
    error = pose_error(fit.base_from_camera, TRUE)
    assert error.rotation_deg < 1e-6 and error.translation_m < 1e-9
    assert fit.max_residual < 1e-9


def test_noisy_points_give_a_small_error_and_say_so_in_the_residual() -> None:
    rng = np.random.default_rng(4)
    noisy = _in_camera(BASE_POINTS, TRUE) + rng.normal(0, 0.003, size=(3, 3))
    fit = three_point_calibration(noisy, BASE_POINTS)
    assert pose_error(fit.base_from_camera, TRUE).rotation_deg < 3.0
    # The camera's origin is 0.75 m from the points, so a degree moves it about 1.3 cm; what a grasp
    # needs is the error where the objects are, on the table.
    on_table = rng.uniform([-0.1, -0.7, 0.0], [0.2, -0.3, 0.1], size=(50, 3))
    mapped = _in_camera(on_table, TRUE) @ fit.base_from_camera[:3, :3].T + fit.base_from_camera[:3, 3]
    assert float(np.linalg.norm(mapped - on_table, axis=1).max()) < 0.01
    assert 0.0 < fit.rms < 0.01


def test_more_points_are_a_least_squares_fit() -> None:
    rng = np.random.default_rng(5)
    base = rng.uniform([-0.1, -0.7, 0.0], [0.2, -0.3, 0.1], size=(12, 3))
    fit = fit_rigid_transform(_in_camera(base, TRUE) + rng.normal(0, 0.002, size=base.shape), base)
    assert pose_error(fit.base_from_camera, TRUE).translation_m < 0.01


def test_a_mirror_image_is_never_returned() -> None:
    mirrored = _in_camera(BASE_POINTS, TRUE) * np.array([1.0, 1.0, -1.0])
    fit = three_point_calibration(mirrored, BASE_POINTS)
    assert np.linalg.det(fit.base_from_camera[:3, :3]) == pytest.approx(1.0)


@pytest.mark.parametrize(
    ("camera", "base", "message"),
    [
        (np.zeros((2, 3)), np.zeros((2, 3)), "three"),
        (
            np.array([[0, 0, 0], [0.1, 0, 0], [0.2, 0.001, 0]]),
            np.array([[0, 0, 0], [0.1, 0, 0], [0.2, 0.001, 0]]),
            "line",
        ),
        (np.full((3, 3), np.nan), BASE_POINTS, "finite"),
        (np.zeros((3, 2)), np.zeros((3, 2)), "3-D points"),
    ],
)
def test_points_that_define_no_transform_are_refused(
    camera: np.ndarray, base: np.ndarray, message: str
) -> None:
    with pytest.raises(CalibrationError, match=message):
        fit_rigid_transform(camera, base)
