"""Pinhole geometry between pixels, the camera's optical frame and the robot base frame.

Pixel coordinates follow OpenCV: (u, v) = (column, row) with integer values at pixel centres. The
optical frame is x right, y down, z forward; depth is the z coordinate (metres along the optical axis),
not the length of the ray. ``camera_pose`` is the 4x4 pose of the optical frame in the base frame.
"""

from __future__ import annotations

import math
from typing import Final

import numpy as np
from numpy.typing import ArrayLike, NDArray

from feedd.drivers.protocol import FloatArray, Intrinsics

# Depth cameras report 0 (or NaN) where they measured nothing; anything nearer than this is no reading.
MIN_VALID_DEPTH: Final = 0.05  # m
MAX_VALID_DEPTH: Final = 10.0  # m


def pixel_ray(pixel: ArrayLike, intrinsics: Intrinsics) -> FloatArray:
    """Direction of the ray through ``pixel`` (shape (..., 2)) in the optical frame, scaled to z = 1."""
    uv = np.asarray(pixel, dtype=np.float64)
    x = (uv[..., 0] - intrinsics.cx) / intrinsics.fx
    y = (uv[..., 1] - intrinsics.cy) / intrinsics.fy
    return np.stack([x, y, np.ones_like(x)], axis=-1)


def deproject(pixel: ArrayLike, depth: ArrayLike, intrinsics: Intrinsics) -> FloatArray:
    """Point(s) in the optical frame seen at ``pixel`` (..., 2) with ``depth`` (...) metres."""
    z = np.asarray(depth, dtype=np.float64)
    return pixel_ray(pixel, intrinsics) * z[..., np.newaxis]


def project(points_in_camera: ArrayLike, intrinsics: Intrinsics) -> FloatArray:
    """Pixel(s) (..., 2) where optical-frame point(s) (..., 3) appear. Points must have z > 0."""
    p = np.asarray(points_in_camera, dtype=np.float64)
    z = p[..., 2]
    if np.any(z <= 0.0):
        raise ValueError("cannot project a point at or behind the camera plane")
    u = intrinsics.fx * p[..., 0] / z + intrinsics.cx
    v = intrinsics.fy * p[..., 1] / z + intrinsics.cy
    return np.stack([u, v], axis=-1)


def camera_to_base(points_in_camera: ArrayLike, camera_pose: FloatArray) -> FloatArray:
    """Optical-frame point(s) (..., 3) expressed in the base frame."""
    p = np.asarray(points_in_camera, dtype=np.float64)
    rotation = camera_pose[:3, :3]
    return p @ rotation.T + camera_pose[:3, 3]


def base_to_camera(points_in_base: ArrayLike, camera_pose: FloatArray) -> FloatArray:
    """Base-frame point(s) (..., 3) expressed in the optical frame."""
    p = np.asarray(points_in_base, dtype=np.float64)
    rotation = camera_pose[:3, :3]
    # The inverse of a rigid transform: R^T (p - t); (p - t) @ R is that, row-wise.
    return (p - camera_pose[:3, 3]) @ rotation


def pixel_in_image(pixel: ArrayLike, intrinsics: Intrinsics) -> bool:
    uv = np.asarray(pixel, dtype=np.float64)
    return bool(-0.5 <= uv[0] < intrinsics.width - 0.5 and -0.5 <= uv[1] < intrinsics.height - 0.5)


def robust_depth(
    depth: NDArray[np.float32],
    pixel: ArrayLike,
    radius: int = 2,
    *,
    min_valid_fraction: float = 0.3,
    min_depth: float = MIN_VALID_DEPTH,
    max_depth: float = MAX_VALID_DEPTH,
) -> float | None:
    """Median of the valid depths in the (2 radius + 1)^2 window around ``pixel``.

    A single depth pixel is noisy and often missing at edges; the median of a window ignores both.
    Returns None when fewer than ``min_valid_fraction`` of the window (clipped to the image) hold a
    valid reading: a mostly-empty window says nothing reliable about the pixel.
    """
    uv = np.asarray(pixel, dtype=np.float64)
    if not (math.isfinite(uv[0]) and math.isfinite(uv[1])):
        return None
    height, width = depth.shape
    u, v = round(float(uv[0])), round(float(uv[1]))
    u0, u1 = max(u - radius, 0), min(u + radius + 1, width)
    v0, v1 = max(v - radius, 0), min(v + radius + 1, height)
    if u0 >= u1 or v0 >= v1:
        return None
    window = depth[v0:v1, u0:u1]
    valid = window[np.isfinite(window) & (window > min_depth) & (window < max_depth)]
    if valid.size == 0 or valid.size < min_valid_fraction * window.size:
        return None
    return float(np.median(valid))


def kabsch(source: ArrayLike, target: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """The rotation R and translation t minimising sum |R source_i + t - target_i|^2 (both (N, 3),
    N >= 3; Kabsch's SVD). A reflection fits mirrored points as well as a rotation does; a rigid body
    (a camera mount, a head) is never mirrored, so the last axis's sign is fixed to keep det R = +1."""
    source = np.asarray(source, dtype=np.float64)
    target = np.asarray(target, dtype=np.float64)
    source_mean, target_mean = source.mean(axis=0), target.mean(axis=0)
    covariance = (source - source_mean).T @ (target - target_mean)
    u, _, vt = np.linalg.svd(covariance)
    flip = np.diag([1.0, 1.0, math.copysign(1.0, float(np.linalg.det(vt.T @ u.T)))])
    rotation: FloatArray = vt.T @ flip @ u.T
    translation: FloatArray = target_mean - rotation @ source_mean
    return rotation, translation
