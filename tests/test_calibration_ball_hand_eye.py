"""The ball (RANSAC sphere + Procrustes) and hand-eye calibrations as pure functions, on synthetic data
with known answers; the setup file's format."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from feedd.drivers.protocol import Frame, Intrinsics
from feedd.vision.calibration import (
    CalibrationError,
    CameraExtrinsics,
    Mount,
    TargetBoard,
    ball_calibration,
    ball_points,
    board_pose_in_camera,
    extrinsics_from_dict,
    fit_sphere_ransac,
    hand_eye_calibration,
    pose_error,
)


def _rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    return cv2.Rodrigues(np.asarray(axis, dtype=float) / np.linalg.norm(axis) * angle)[0]


def _pose(rotation: np.ndarray, translation: np.ndarray) -> np.ndarray:
    pose = np.eye(4)
    pose[:3, :3], pose[:3, 3] = rotation, translation
    return pose


def _random_pose(rng: np.random.Generator, max_angle: float, max_shift: float) -> np.ndarray:
    return _pose(
        _rotation(rng.normal(size=3), rng.uniform(0, max_angle)), rng.uniform(-max_shift, max_shift, 3)
    )


def _cap(centre: np.ndarray, radius: float, count: int, rng: np.random.Generator) -> np.ndarray:
    """Points of the half of a ball a camera at the origin sees."""
    directions = rng.normal(size=(count * 3, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    facing = directions @ (-centre / np.linalg.norm(centre)) > 0.1
    return centre + radius * directions[facing][:count]


def test_the_sphere_fit_finds_the_centre_behind_a_noisy_cap_with_outliers() -> None:
    rng = np.random.default_rng(3)
    centre, radius = np.array([0.05, -0.02, 0.5]), 0.025
    surface = _cap(centre, radius, 400, rng) + rng.normal(scale=0.001, size=(400, 3))
    flying = centre + rng.uniform(-0.1, 0.1, size=(80, 3)) + np.array([0.0, 0.0, 0.05])  # 17 % off it
    fit = fit_sphere_ransac(np.vstack([surface, flying]), radius, np.random.default_rng(0))
    assert np.linalg.norm(fit.centre - centre) < 0.001
    assert 0.8 * 400 < fit.inliers <= 400 + 10 and fit.points == 480
    assert fit.rms_m < 0.0015
    # The centroid of the cap is in front of the centre: a fit that ignored the radius would be off.
    assert np.linalg.norm(surface.mean(axis=0) - centre) > 0.01


def test_the_sphere_fit_refuses_too_few_points_or_the_wrong_ball() -> None:
    rng = np.random.default_rng(4)
    with pytest.raises(CalibrationError, match="is the ball in view"):
        fit_sphere_ransac(_cap(np.array([0.0, 0.0, 0.5]), 0.025, 10, rng), 0.025, rng)
    flat = np.column_stack([rng.uniform(-0.05, 0.05, (300, 2)), np.full(300, 0.5)])  # a wall, no ball
    with pytest.raises(CalibrationError, match="no sphere of radius 25 mm"):
        fit_sphere_ransac(flat, 0.025, rng)
    with pytest.raises(CalibrationError, match="positive length"):
        fit_sphere_ransac(_cap(np.array([0.0, 0.0, 0.5]), 0.025, 100, rng), -1.0, rng)


def test_ball_points_are_the_orange_pixels_with_depth() -> None:
    intrinsics = Intrinsics(40, 30, 30.0, 30.0, 19.5, 14.5)
    rgb = np.full((30, 40, 3), 200, np.uint8)
    rgb[10:20, 10:20] = (255, 115, 13)  # orange
    depth = np.full((30, 40), 0.8, np.float32)
    depth[10:15, 10:20] = 0.5
    depth[15:20, 10:20] = 0.0  # no return
    frame = Frame(rgb, depth, 0.0, intrinsics, np.eye(4))
    points = ball_points(frame)
    assert points.shape == (50, 3) and np.allclose(points[:, 2], 0.5)
    with pytest.raises(CalibrationError, match="depth camera"):
        ball_points(Frame(rgb, None, 0.0, intrinsics, np.eye(4)))


def test_ball_calibration_recovers_the_camera_from_noisy_centres() -> None:
    rng = np.random.default_rng(5)
    base_from_camera = _pose(_rotation(np.array([1.0, 2.0, 0.5]), 2.0), np.array([0.35, -0.3, 0.4]))
    in_base = rng.uniform([0.3, -0.2, 0.1], [0.7, 0.2, 0.5], size=(12, 3))
    camera_from_base = np.linalg.inv(base_from_camera)
    in_camera = in_base @ camera_from_base[:3, :3].T + camera_from_base[:3, 3]
    fit = ball_calibration(in_camera + rng.normal(scale=0.0005, size=in_camera.shape), in_base)
    error = pose_error(fit.base_from_camera, base_from_camera)
    assert error.translation_m < 0.001 and error.rotation_deg < 0.2
    assert 0.0002 < fit.rms < 0.0012


def test_hand_eye_recovers_the_wrist_camera_and_reports_the_targets_spread() -> None:
    rng = np.random.default_rng(6)
    tool_from_camera = _pose(_rotation(np.array([0.3, 1.0, 0.2]), 2.2), np.array([-0.045, 0.0, 0.075]))
    base_from_target = _pose(np.eye(3), np.array([0.52, 0.0, 0.0]))
    tools, targets = [], []
    for _ in range(10):
        tool = _pose(
            _rotation(rng.normal(size=3), rng.uniform(0.1, 0.4)),
            rng.uniform([0.4, -0.1, 0.1], [0.6, 0.1, 0.2]),
        )
        target = np.linalg.inv(tool_from_camera) @ np.linalg.inv(tool) @ base_from_target
        noise = _pose(_rotation(rng.normal(size=3), math.radians(0.05)), rng.normal(scale=0.0003, size=3))
        tools.append(tool)
        targets.append(target @ noise)
    fit = hand_eye_calibration(tools, targets)
    error = pose_error(fit.tool_from_camera, tool_from_camera)
    assert error.translation_m < 0.002 and error.rotation_deg < 0.2
    assert pose_error(fit.target_in_base, base_from_target).translation_m < 0.002
    assert fit.rms < 0.002 and fit.spread_m.shape == (10,)


def test_hand_eye_refuses_poses_that_do_not_turn() -> None:
    tools = [_pose(np.eye(3), np.array([0.5 + 0.01 * k, 0.0, 0.2])) for k in range(4)]
    with pytest.raises(CalibrationError, match=r"turn at most 0\.0 degrees"):
        hand_eye_calibration(tools, [np.eye(4)] * 4)
    with pytest.raises(CalibrationError, match="at least three poses"):
        hand_eye_calibration(tools[:2], [np.eye(4)] * 2)


def _board_view(board: TargetBoard, camera_from_board: np.ndarray, intrinsics: Intrinsics) -> np.ndarray:
    """The board as a pinhole camera sees it: the printed image warped by the plane's homography."""
    pixels, margin = 800, 40
    image = board.image(pixels, margin)
    metres_per_pixel = board.width_m / (pixels - 2 * margin)
    board_from_image = np.array(
        [
            [metres_per_pixel, 0, -margin * metres_per_pixel],
            [0, metres_per_pixel, -margin * metres_per_pixel],
            [0, 0, 1],
        ]
    )
    k = np.array([[intrinsics.fx, 0, intrinsics.cx], [0, intrinsics.fy, intrinsics.cy], [0, 0, 1]])
    plane = np.column_stack([camera_from_board[:3, 0], camera_from_board[:3, 1], camera_from_board[:3, 3]])
    warped = cv2.warpPerspective(
        image, k @ plane @ board_from_image, (intrinsics.width, intrinsics.height), borderValue=255
    )
    return cv2.cvtColor(warped, cv2.COLOR_GRAY2RGB)


def test_the_board_pose_is_found_from_its_markers() -> None:
    board = TargetBoard()
    intrinsics = Intrinsics(640, 480, 550.0, 550.0, 319.5, 239.5)
    camera_from_board = _pose(_rotation(np.array([1.0, 0.2, 0.1]), 0.35), np.array([-0.05, -0.04, 0.3]))
    rgb = _board_view(board, camera_from_board, intrinsics)
    found = board_pose_in_camera(rgb, intrinsics, board)
    error = pose_error(found, camera_from_board)
    assert error.translation_m < 0.001 and error.rotation_deg < 0.5
    with pytest.raises(CalibrationError, match="0 markers of the board seen"):
        board_pose_in_camera(np.full_like(rgb, 255), intrinsics, board)


def test_the_setup_file_round_trips_and_names_what_is_wrong() -> None:
    pose = _pose(_rotation(np.array([0.0, 0.0, 1.0]), 0.5), np.array([0.1, 0.2, 0.3]))
    entry = CameraExtrinsics(Mount.WRIST, pose, "hand-eye", 0.0012, 10)
    read = extrinsics_from_dict({"cameras": {"spoon": entry.to_dict()}})["spoon"]
    assert read.mount is Mount.WRIST and read.poses == 10 and read.method == "hand-eye"
    np.testing.assert_allclose(read.pose, pose)
    assert read.rms_m == pytest.approx(0.0012)
    with pytest.raises(CalibrationError, match='no "cameras" table'):
        extrinsics_from_dict({"scene": {}})
    with pytest.raises(CalibrationError, match=r"cameras\.spoon\.mount: 'ceiling' is neither"):
        extrinsics_from_dict({"cameras": {"spoon": {**entry.to_dict(), "mount": "ceiling"}}})
    skewed = pose.copy()
    skewed[0, 0] = 2.0
    with pytest.raises(CalibrationError, match=r"cameras\.spoon\.pose: not a rigid 4x4 transform"):
        extrinsics_from_dict({"cameras": {"spoon": {**entry.to_dict(), "pose": skewed.tolist()}}})
    with pytest.raises(CalibrationError, match=r"cameras\.spoon\.pose: not a rigid"):
        extrinsics_from_dict({"cameras": {"spoon": {**entry.to_dict(), "pose": [[1, 0], [0, 1]]}}})
