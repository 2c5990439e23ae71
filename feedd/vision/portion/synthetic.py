"""Synthetic spoon-camera depth frames of food of known volume, for tests and benchmarks.

A scene is a height field in the tool (spoon) frame, z up: the spoon's surface, with food on it,
and nothing (no return) off the spoon's outline. ``render_depth`` casts the camera's rays into it
and returns metric depth along the optical axis, 0 where a ray hits nothing, like an RGB-D sensor.
The spoon is an ellipse 4 cm x 3 cm, as sim/spoon.py's bowl; flat (the paper's skimmer) or a
paraboloid bowl 8 mm deep.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from feedd.drivers.protocol import FloatArray, Intrinsics

HeightField = Callable[[FloatArray, FloatArray], FloatArray]

SPOON_HALF_LENGTH = 0.020  # m, along x
SPOON_HALF_WIDTH = 0.015  # m, along y
BOWL_DEPTH = 0.008  # m, rim above the centre of the paraboloid bowl
_OFF_SPOON = np.nan  # no surface: the ray goes on to a table far outside the spoon cylinder


def _ellipse_r2(x: FloatArray, y: FloatArray) -> FloatArray:
    return np.asarray((x / SPOON_HALF_LENGTH) ** 2 + (y / SPOON_HALF_WIDTH) ** 2)


def flat_spoon(x: FloatArray, y: FloatArray) -> FloatArray:
    return np.where(_ellipse_r2(x, y) < 1.0, 0.0, _OFF_SPOON)


def bowl_spoon(x: FloatArray, y: FloatArray) -> FloatArray:
    r2 = _ellipse_r2(x, y)
    return np.where(r2 < 1.0, BOWL_DEPTH * r2, _OFF_SPOON)


def bowl_capacity_cm3() -> float:
    """What the paraboloid bowl holds level to its rim."""
    return math.pi * SPOON_HALF_LENGTH * SPOON_HALF_WIDTH * BOWL_DEPTH / 2.0 * 1e6


def with_box(base: HeightField, length: float, width: float, height: float) -> HeightField:
    """A box of food standing on ``base`` at the spoon's centre (volume length x width x height)."""

    def surface(x: FloatArray, y: FloatArray) -> FloatArray:
        inside = (np.abs(x) <= length / 2) & (np.abs(y) <= width / 2)
        below = base(x, y)
        return np.where(inside, below + height, below)

    return surface


def with_cap(base: HeightField, radius: float, height: float) -> HeightField:
    """A spherical cap of food on ``base`` at the centre: volume pi h (3 a^2 + h^2) / 6."""
    sphere = (radius**2 + height**2) / (2.0 * height)

    def surface(x: FloatArray, y: FloatArray) -> FloatArray:
        r2 = x * x + y * y
        cap = np.sqrt(np.clip(sphere**2 - r2, 0.0, None)) - (sphere - height)
        below = base(x, y)
        return np.where(r2 < radius**2, below + cap, below)

    return surface


def cap_volume_cm3(radius: float, height: float) -> float:
    return math.pi * height * (3.0 * radius**2 + height**2) / 6.0 * 1e6


def with_level_fill(base: HeightField, level: float) -> HeightField:
    """Food filling the spoon flat up to ``level`` (m above the bowl's centre)."""

    def surface(x: FloatArray, y: FloatArray) -> FloatArray:
        below = base(x, y)
        return np.where(np.isfinite(below), np.maximum(below, level), below)

    return surface


def level_fill_volume_cm3(level: float) -> float:
    """Food level with ``level`` in the paraboloid bowl: pi a b level^2 / (2 depth)."""
    return math.pi * SPOON_HALF_LENGTH * SPOON_HALF_WIDTH * level**2 / (2.0 * BOWL_DEPTH) * 1e6


def camera_intrinsics(width: int, height: int, vertical_fov_deg: float = 60.0) -> Intrinsics:
    """Pinhole intrinsics as sim/cameras.py makes them (square pixels, the axis at the image centre)."""
    focal = (height / 2.0) / math.tan(math.radians(vertical_fov_deg) / 2.0)
    return Intrinsics(width, height, focal, focal, (width - 1) / 2.0, (height - 1) / 2.0)


@dataclass(frozen=True, eq=False)
class SpoonView:
    """Where the camera is in the tool frame: eye position and optical-frame rotation (columns x, y, z)."""

    eye: FloatArray
    rotation: FloatArray

    @property
    def camera_in_tool(self) -> FloatArray:
        pose = np.eye(4)
        pose[:3, :3] = self.rotation
        pose[:3, 3] = self.eye
        return pose


def overhead_view(distance: float = 0.09) -> SpoonView:
    """Straight down on the spoon from ``distance`` above its centre."""
    rotation = np.column_stack([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])
    return SpoonView(np.array([0.0, 0.0, distance]), rotation)


def render_depth(
    surface: HeightField,
    view: SpoonView,
    intrinsics: Intrinsics,
    *,
    z_range: tuple[float, float] = (-0.012, 0.025),
    half_extent: tuple[float, float] = (1.2 * SPOON_HALF_LENGTH, 1.2 * SPOON_HALF_WIDTH),
    step: float = 0.001,
    refine: int = 14,
) -> NDArray[np.float32]:
    """Depth (m along the optical axis, float32, 0 = no return) of the height field seen from ``view``.

    Only rays that pass over the scene's footprint (``half_extent`` in x and y) are cast. Each is
    marched in ``step`` between where it crosses the planes z_range[1] and z_range[0] (the only
    heights a scene has), then the first crossing is refined by bisection.
    """
    u, v = np.meshgrid(np.arange(intrinsics.width), np.arange(intrinsics.height))
    in_camera = np.stack(
        [(u - intrinsics.cx) / intrinsics.fx, (v - intrinsics.cy) / intrinsics.fy, np.ones(u.shape)], axis=-1
    ).reshape(-1, 3)
    rays = in_camera @ view.rotation.T  # tool-frame offset per metre of depth
    eye = view.eye
    dz = rays[:, 2]
    descending = dz < -1e-9
    top, bottom = z_range[1], z_range[0]
    with np.errstate(divide="ignore", invalid="ignore"):
        start = np.where(descending, (top - eye[2]) / dz, np.nan)
        stop = np.where(descending, (bottom - eye[2]) / dz, np.nan)
    start = np.maximum(start, 1e-3)
    # A ray can hit the scene only if its segment between the two planes passes over the footprint.
    ends = [eye[:2] + rays[:, :2] * np.nan_to_num(t)[:, np.newaxis] for t in (start, stop)]
    low_xy, high_xy = np.minimum(*ends), np.maximum(*ends)
    extent = np.asarray(half_extent)
    descending &= np.all((high_xy >= -extent) & (low_xy <= extent), axis=1)
    length = float(np.nanmax(stop - start)) if np.any(descending) else 0.0
    samples = max(2, math.ceil(length / step) + 1)
    depth = np.zeros(rays.shape[0])
    if not np.any(descending):
        return depth.reshape(intrinsics.height, intrinsics.width).astype(np.float32)

    index = np.nonzero(descending)[0]
    z = start[index, np.newaxis] + step * np.arange(samples)[np.newaxis, :]
    points = eye + rays[index, np.newaxis, :] * z[..., np.newaxis]
    with np.errstate(invalid="ignore"):
        under = points[..., 2] <= surface(points[..., 0], points[..., 1])
    under &= z <= stop[index, np.newaxis]
    hits = under.any(axis=1)
    first = np.argmax(under, axis=1)
    index, first = index[hits], first[hits]
    high = start[index] + step * first
    low = np.maximum(high - step, start[index])
    ray = rays[index]
    for _ in range(refine):
        middle = 0.5 * (low + high)
        p = eye + ray * middle[:, np.newaxis]
        with np.errstate(invalid="ignore"):
            is_under = p[:, 2] <= surface(p[:, 0], p[:, 1])
        high = np.where(is_under, middle, high)
        low = np.where(is_under, low, middle)
    depth[index] = high
    return depth.reshape(intrinsics.height, intrinsics.width).astype(np.float32)
