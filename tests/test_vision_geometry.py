"""Pixels, depth, the optical frame and the base frame."""

from __future__ import annotations

import math

import numpy as np
import pytest

from feedd.drivers.protocol import Intrinsics
from feedd.vision.geometry import (
    base_to_camera,
    camera_to_base,
    deproject,
    pixel_ray,
    project,
    robust_depth,
)

INTR = Intrinsics(width=640, height=480, fx=554.3, fy=550.1, cx=319.5, cy=241.2)


def random_pose(rng: np.random.Generator) -> np.ndarray:
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    angle = rng.uniform(-math.pi, math.pi)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    rotation = np.eye(3) + math.sin(angle) * k + (1 - math.cos(angle)) * k @ k
    pose = np.eye(4)
    pose[:3, :3] = rotation
    pose[:3, 3] = rng.uniform(-1.0, 1.0, 3)
    return pose


def test_deproject_and_project_round_trip():
    rng = np.random.default_rng(0)
    pixels = rng.uniform([0, 0], [639, 479], size=(50, 2))
    depths = rng.uniform(0.2, 3.0, 50)
    points = deproject(pixels, depths, INTR)
    assert np.allclose(points[:, 2], depths)  # depth is z, not the ray's length
    assert np.allclose(project(points, INTR), pixels)
    # One pixel at a time works the same.
    assert np.allclose(project(deproject((100.0, 20.0), 0.7, INTR), INTR), (100.0, 20.0))


def test_the_principal_point_looks_along_the_optical_axis():
    assert np.allclose(deproject((INTR.cx, INTR.cy), 1.5, INTR), (0.0, 0.0, 1.5))
    # x right, y down: a pixel right of and below the centre is at +x, +y.
    point = deproject((INTR.cx + INTR.fx * 0.1, INTR.cy + INTR.fy * 0.2), 2.0, INTR)
    assert np.allclose(point, (0.2, 0.4, 2.0))
    assert np.allclose(pixel_ray((INTR.cx, INTR.cy), INTR), (0.0, 0.0, 1.0))


def test_project_refuses_points_behind_the_camera():
    with pytest.raises(ValueError):
        project((0.0, 0.0, -1.0), INTR)


def test_camera_and_base_frames_round_trip():
    rng = np.random.default_rng(1)
    for _ in range(5):
        pose = random_pose(rng)
        points = rng.normal(size=(10, 3))
        in_base = camera_to_base(points, pose)
        assert np.allclose(base_to_camera(in_base, pose), points)
        # The same as the homogeneous product.
        homogeneous = (pose @ np.column_stack([points, np.ones(10)]).T).T[:, :3]
        assert np.allclose(in_base, homogeneous)


def test_camera_to_base_of_a_known_mount():
    # A camera 1 m above the base origin looking straight down (z forward = base -z), image x = base x.
    pose = np.eye(4)
    pose[:3, :3] = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])
    pose[:3, 3] = (0.0, 0.0, 1.0)
    assert np.allclose(camera_to_base((0.1, 0.2, 0.8), pose), (0.1, -0.2, 0.2))


def test_robust_depth_takes_the_median_of_valid_readings():
    depth = np.full((48, 64), 0.80, np.float32)
    depth[20:27, 30:37] = 0.60
    depth[22, 32] = 0.0  # no reading
    depth[23, 33] = np.nan  # no reading
    depth[24, 34] = 5.0  # a flying pixel
    assert robust_depth(depth, (33, 23), radius=3) == pytest.approx(0.60)
    # At the image corner the window is clipped and still answers.
    assert robust_depth(depth, (0, 0), radius=2) == pytest.approx(0.80)


def test_robust_depth_gives_up_on_a_mostly_empty_window():
    depth = np.zeros((48, 64), np.float32)
    depth[10, 10] = 0.7
    assert robust_depth(depth, (10, 10), radius=2) is None
    assert robust_depth(depth, (200, 10), radius=2) is None
    assert robust_depth(depth, (math.nan, 10), radius=2) is None
