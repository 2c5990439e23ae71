"""Camera-to-robot calibration from points seen by the camera and known in the base frame.

The speech paper takes three points on the workspace, known in the robot base frame, finds them in
the camera image and solves for the transform (its Eq. 2, a 2-D affine map with a pixel-to-mm
ratio). With a depth camera the points are 3-D, so the same three points give the full rigid
transform: orthogonal Procrustes (Kabsch), which the feeding paper also uses for its ball
calibration. More than three points are a least-squares fit; the residual says how well they agree.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Final

import numpy as np
from numpy.typing import ArrayLike

from feedd.drivers.protocol import FloatArray

# Three points closer to a line than this (m: the smallest height of their triangle) fix no rotation
# about that line: a 1 mm error there would tilt the frame by degrees.
MIN_SPREAD: Final = 0.03


class CalibrationError(ValueError):
    """The points cannot define a transform (too few, non-finite, collinear, mismatched)."""


@dataclass(frozen=True)
class RigidFit:
    base_from_camera: FloatArray  # 4x4: a point p in the optical frame is R p + t in the base frame
    residuals: FloatArray  # m, per point: |fit(camera point) - base point|
    spread: float  # m: the smallest height of the triangle of the best-spread three points

    @property
    def rms(self) -> float:
        return float(np.sqrt(np.mean(self.residuals**2)))

    @property
    def max_residual(self) -> float:
        return float(self.residuals.max())


def fit_rigid_transform(points_in_camera: ArrayLike, points_in_base: ArrayLike) -> RigidFit:
    """The rotation and translation taking camera points onto base points (least squares, N >= 3)."""
    camera = np.asarray(points_in_camera, dtype=np.float64)
    base = np.asarray(points_in_base, dtype=np.float64)
    if camera.ndim != 2 or camera.shape[1] != 3 or camera.shape != base.shape:
        raise CalibrationError(
            f"need two lists of 3-D points of one length, got {camera.shape} and {base.shape}"
        )
    if len(camera) < 3:
        raise CalibrationError(f"need at least three points, got {len(camera)}")
    if not (np.all(np.isfinite(camera)) and np.all(np.isfinite(base))):
        raise CalibrationError("the points must be finite")
    spread = min(_spread(camera), _spread(base))
    if spread < MIN_SPREAD:
        raise CalibrationError(
            f"the points are nearly on a line ({spread * 1000:.0f} mm off it; "
            f"need {MIN_SPREAD * 1000:.0f} mm)"
        )
    camera_centre, base_centre = camera.mean(axis=0), base.mean(axis=0)
    covariance = (camera - camera_centre).T @ (base - base_centre)
    u, _, vt = np.linalg.svd(covariance)
    # A reflection fits mirrored points as well as a rotation does; a camera is never mirrored.
    flip = np.diag([1.0, 1.0, math.copysign(1.0, float(np.linalg.det(vt.T @ u.T)))])
    rotation = vt.T @ flip @ u.T
    transform = np.eye(4)
    transform[:3, :3] = rotation
    transform[:3, 3] = base_centre - rotation @ camera_centre
    residuals = np.linalg.norm(camera @ rotation.T + transform[:3, 3] - base, axis=1)
    return RigidFit(transform, residuals, spread)


def three_point_calibration(points_in_camera: ArrayLike, points_in_base: ArrayLike) -> RigidFit:
    """The paper's calibration: exactly three non-collinear points (a rigid fit has zero residual
    only if the two triangles are congruent; the residual is the measurement's disagreement)."""
    camera = np.asarray(points_in_camera, dtype=np.float64)
    if camera.shape != (3, 3):
        raise CalibrationError(f"the three-point calibration takes three points, got {camera.shape}")
    return fit_rigid_transform(camera, points_in_base)


@dataclass(frozen=True)
class PoseError:
    rotation_deg: float
    translation_m: float


def pose_error(estimated: FloatArray, true: FloatArray) -> PoseError:
    """Angle of the rotation between two poses and the distance between their origins."""
    relative = np.asarray(estimated)[:3, :3].T @ np.asarray(true)[:3, :3]
    cosine = max(-1.0, min(1.0, (float(np.trace(relative)) - 1.0) / 2.0))
    distance = float(np.linalg.norm(np.asarray(estimated)[:3, 3] - np.asarray(true)[:3, 3]))
    return PoseError(math.degrees(math.acos(cosine)), distance)


def _spread(points: FloatArray) -> float:
    """Smallest height of the largest-area triangle the points make (0 for collinear points)."""
    best = 0.0
    n = len(points)
    for i in range(n):
        for j in range(i + 1, n):
            for k in range(j + 1, n):
                a, b, c = points[i], points[j], points[k]
                area2 = float(np.linalg.norm(np.cross(b - a, c - a)))
                longest = max(np.linalg.norm(b - a), np.linalg.norm(c - b), np.linalg.norm(a - c))
                if longest > 0:
                    best = max(best, area2 / float(longest))
        if n > 12:  # enough: the first twelve points' triangles say whether they span a plane
            break
    return best
