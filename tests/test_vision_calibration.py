"""The three-point camera-to-robot calibration (rigid fit), on known transforms."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from feedd.config import load_config, parse_config
from feedd.daemon import Daemon
from feedd.drivers.protocol import Frame, Intrinsics
from feedd.errors import FeeddError
from feedd.flows.give import (
    PointLooks,
    calibrate_workspace_camera,
    calibration_points,
    evaluate_calibration,
    solve_points,
)
from feedd.runtime.machine import Core
from feedd.vision.calibration import (
    CalibrationError,
    MarkerView,
    fit_rigid_transform,
    marker_centroid,
    pose_error,
    three_point_calibration,
    turn_axis,
)
from feedd.vision.objects import TablePlane, deproject_image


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


# ------------------------------------------------------------------ the arm's point in the image

INTRINSICS = Intrinsics(320, 240, fx=300.0, fy=300.0, cx=159.5, cy=119.5)
TABLE_DEPTH = 0.7  # a camera looking straight down at the table from 0.7 m
# The table as the camera fits it: normal toward the camera, height = 0.7 - z.
TABLE = TablePlane(normal=np.array([0.0, 0.0, -1.0]), offset=-TABLE_DEPTH, inlier_fraction=1.0, rms=0.0)


def _frame(depth: np.ndarray) -> Frame:
    rgb = np.zeros((*depth.shape, 3), dtype=np.uint8)
    return Frame(rgb, depth.astype(np.float32), 0.0, INTRINSICS, np.eye(4))


def test_the_marker_is_what_changed_within_its_height_band() -> None:
    reference = np.full((240, 320), TABLE_DEPTH)
    depth = reference.copy()
    depth[100:130, 200:240] = TABLE_DEPTH - 0.15  # the spoon, 15 cm over the table
    depth[20:60, 40:120] = TABLE_DEPTH - 0.40  # the arm above it: outside the band
    view = marker_centroid(_frame(depth), reference, TABLE, 0.01, 0.2)
    assert view is not None and view.pixels == 30 * 40
    points, _ = deproject_image(depth.astype(np.float32), INTRINSICS)
    np.testing.assert_allclose(view.centroid, points[100:130, 200:240].reshape(-1, 3).mean(axis=0))
    # 1200 pixels of (0.55 m / 300 px)^2 each.
    assert view.area_m2 == pytest.approx(1200 * (0.55 / 300) ** 2)
    assert marker_centroid(_frame(reference), reference, TABLE, 0.01, 0.2) is None


def _views(
    axis: np.ndarray, offset: np.ndarray, yaws: list[float], area: float = 1e-3
) -> list[MarkerView | None]:
    """Centroids at axis + R(yaw) offset in the table's plane, as the camera above sees them: the
    base's +z (the turn's axis) is the camera's -z here, and the base's x and y map to the camera's
    x and -y."""
    views: list[MarkerView | None] = []
    for yaw in yaws:
        c, s = math.cos(yaw), math.sin(yaw)
        x, y = c * offset[0] - s * offset[1], s * offset[0] + c * offset[1]
        views.append(MarkerView(axis + np.array([x, -y, 0.0]), area, 500))
    return views


def test_the_turn_axis_is_found_from_the_headings_whatever_the_tool_offset() -> None:
    axis = np.array([0.03, -0.02, TABLE_DEPTH - 0.2])
    yaws = [0.3, 0.8, 1.3, 1.8]
    found = turn_axis(_views(axis, np.array([0.15, 0.02]), yaws), yaws, TABLE, 0.2)
    np.testing.assert_allclose(found.point, axis, atol=1e-9)
    assert found.radius_m == pytest.approx(math.hypot(0.15, 0.02))
    assert found.used == (0, 1, 2, 3) and found.residual_rms_m < 1e-9


def test_partly_hidden_and_disagreeing_headings_are_left_out() -> None:
    axis = np.array([0.0, 0.0, TABLE_DEPTH - 0.25])
    yaws = [0.0, 0.5, 1.0, 1.5, 2.0, 2.5, 3.0]
    views = _views(axis, np.array([0.15, 0.0]), yaws)
    hidden = views[1]
    assert hidden is not None
    views[1] = MarkerView(hidden.centroid + 0.02, 0.3e-3, 150)  # half behind the wrist: small, off
    outlier = views[3]
    assert outlier is not None
    views[3] = MarkerView(outlier.centroid + np.array([0.01, 0.0, 0.0]), 1e-3, 500)
    views[4] = None  # not seen at all
    found = turn_axis(views, yaws, TABLE, 0.25)
    assert found.used == (0, 2, 5, 6)
    np.testing.assert_allclose(found.point, axis, atol=1e-9)
    # With three headings one off cannot be told from the others: refused, not guessed.
    with pytest.raises(CalibrationError, match="disagree"):
        turn_axis([views[k] for k in (0, 2, 3)], [yaws[k] for k in (0, 2, 3)], TABLE, 0.25)


def test_too_few_headings_seen_whole_is_refused_with_the_areas() -> None:
    yaws = [0.0, 0.5, 1.0]
    views = _views(np.array([0.0, 0.0, 0.5]), np.array([0.15, 0.0]), yaws)
    views[0], views[1] = None, MarkerView(np.zeros(3), 0.1e-3, 80)
    with pytest.raises(CalibrationError, match="1 heading"):
        turn_axis(views, yaws, TABLE, 0.2)
    with pytest.raises(CalibrationError, match="any heading"):
        turn_axis([None, None], [0.0, 1.0], TABLE, 0.2)


# ------------------------------------------------------------------ the give flow's calibration


def _table_seen_from(pose: np.ndarray) -> TablePlane:
    """The table (z = 0 of the base frame) in the optical frame of a camera at ``pose``."""
    return TablePlane(
        normal=pose[:3, :3].T @ np.array([0.0, 0.0, 1.0]), offset=-pose[2, 3], inlier_fraction=1.0, rms=0.0
    )


def test_the_points_are_solved_with_the_arms_drift_taken_off() -> None:
    rng = np.random.default_rng(7)
    spoon = np.array([0.155, 0.0, -0.03])  # in the grasp frame: out and below the fingers
    looks = []
    for point in calibration_points(TRUE, 3):
        yaws = list(np.radians([0.0, 30.0, 60.0, 90.0]) + 0.4)
        at = [point + rng.normal(0.0, 0.0015, 3) for _ in yaws]  # a turn ends within 1.5 mm
        views: list[MarkerView | None] = []
        for yaw, grasp in zip(yaws, at, strict=True):
            c, s = math.cos(yaw), math.sin(yaw)
            centroid = grasp + np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]) @ spoon
            views.append(MarkerView(_in_camera(centroid[None], TRUE)[0], 1e-3, 900))
        looks.append(PointLooks(views, yaws, at))
    seen, known, headings = solve_points(looks, _table_seen_from(TRUE))
    assert headings == [4, 4, 4]
    result = evaluate_calibration(seen, known, TRUE, headings)
    assert result.rotation_error_deg is not None and result.rotation_error_deg < 0.01
    assert result.translation_error_m is not None and result.translation_error_m < 1e-4
    assert result.point_errors_m is not None and max(result.point_errors_m) < 1e-4
    assert result.as_dict()["points"] == 3


def test_the_calibration_points_span_a_triangle_and_their_count_is_checked() -> None:
    for count in (3, 6):
        points = np.array(calibration_points(TRUE, count))
        assert len(points) == count
        fit_rigid_transform(points, points)  # raises when they are nearly on a line
    for count in (2, 7):
        with pytest.raises(CalibrationError, match="3 to 6"):
            calibration_points(TRUE, count)


@pytest.mark.sim
@pytest.mark.slow
async def test_the_dashboards_calibration_in_the_sim_is_within_a_grasps_tolerance(tmp_path: Path) -> None:
    """The real give flow's calibration, as POST /calibration/camera runs it (one run: about a minute
    and a half of wall time on 2 cores). The bounds are the brief's goal; bench/bench_calibration.py
    prints the figures over several seeds."""
    data = load_config(environ={}).model_dump(mode="json")
    data["driver"].update(realtime=False, seed=1)
    data["meal"].update({"speed_far_mps": 0.25, "speed_near_mps": 0.15})
    data["vision"]["scene_rate_hz"] = 0.0
    data["store"]["data_dir"] = str(tmp_path)
    data["inputs"]["udp"]["enabled"] = False
    data["control"]["watchdog_s"] = 1.0  # lockstep on a loaded machine
    daemon = Daemon(parse_config(data))
    await daemon.start()
    try:
        runtime = daemon.controller
        with pytest.raises(FeeddError, match="3 to 6"):
            await calibrate_workspace_camera(runtime, points=2)
        answer = await calibrate_workspace_camera(runtime)
        assert answer["ok"], answer
        assert answer["points"] == 3 and answer["applied"] is False
        assert answer["rotation_error_deg"] < 1.0 and answer["translation_error_mm"] < 10.0
        assert answer["error_at_table_mm"] < 10.0
        assert runtime.perception.workspace_pose is None  # not applied unless asked
        assert runtime.state is Core.IDLE and not runtime.displaced
    finally:
        await daemon.stop()
