"""Camera-to-robot calibration from points seen by the camera and known in the base frame.

The speech paper takes three points on the workspace, known in the robot base frame, finds them in
the camera image and solves for the transform (its Eq. 2, a 2-D affine map with a pixel-to-mm
ratio). With a depth camera the points are 3-D, so the same three points give the full rigid
transform: orthogonal Procrustes (Kabsch), which the feeding paper also uses for its ball
calibration. More than three points are a least-squares fit; the residual says how well they agree.

Finding a point of the arm in the image (``marker_centroid``, ``turn_axis``): the hand turns about its
own vertical axis (the last joint) through several headings, and what it holds (the spoon, which
sticks out beyond the wrist) is seen in each heading against a reference frame of the empty table.
The centroids of what was seen lie on a circle about that axis; a linear least-squares fit with the
headings the arm reports gives its centre, whatever the held thing's shape. The centre is put at the
arm's known height above the table plane the camera measures (a few thousand depth readings fix the
plane's tilt far better than three points would).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Final

import numpy as np
from numpy.typing import ArrayLike

from feedd.drivers.protocol import FloatArray, Frame
from feedd.vision.objects import TablePlane, deproject_image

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


# --------------------------------------------------------------------- the arm's point in the image

MARKER_CHANGE_M = 0.01  # a pixel whose depth differs this much from the empty table's shows the arm
MIN_MARKER_PIXELS = 60
# A heading whose seen area is below this share of the largest was partly hidden (by the wrist): its
# centroid is pulled off the circle.
MIN_AREA_SHARE = 0.85
MAX_AXIS_RESIDUAL_M = 0.002  # per heading, of the circle fit: larger and the worst heading is dropped


@dataclass(frozen=True)
class MarkerView:
    """What changed against the empty table in one heading, within the height band of the marker."""

    centroid: FloatArray  # optical frame, m: area-weighted (a pixel far away covers more table)
    area_m2: float
    pixels: int


def marker_centroid(
    frame: Frame, reference_depth: FloatArray, table: TablePlane, low_m: float, high_m: float
) -> MarkerView | None:
    """The pixels whose depth differs from the empty table's and whose point is ``low_m`` to
    ``high_m`` above the table: the part of the held tool below the fingers (the arm is above the
    band, the table and what stands on it unchanged). None when fewer than a few dozen."""
    if frame.depth is None:
        raise CalibrationError("the workspace camera gives no depth")
    depth = frame.depth.astype(np.float64)
    reference = np.asarray(reference_depth, dtype=np.float64)
    if reference.shape != depth.shape:
        raise CalibrationError("the reference frame and this frame differ in size")
    points, valid = deproject_image(frame.depth, frame.intrinsics)
    height = table.height(points)
    with np.errstate(invalid="ignore"):
        changed = valid & ~(np.abs(depth - reference) <= MARKER_CHANGE_M)
    mask = changed & (height > low_m) & (height < high_m)
    count = int(np.count_nonzero(mask))
    if count < MIN_MARKER_PIXELS:
        return None
    z = depth[mask]
    weights = z * z / (frame.intrinsics.fx * frame.intrinsics.fy)  # each pixel's footprint, m^2
    centroid: FloatArray = (points[mask] * weights[:, None]).sum(axis=0) / weights.sum()
    return MarkerView(centroid, float(weights.sum()), count)


@dataclass(frozen=True)
class TurnAxis:
    point: FloatArray  # optical frame, m: on the axis, at the height asked for
    radius_m: float  # of the circle the centroids made
    residual_rms_m: float
    used: tuple[int, ...]  # the headings that went into the fit


def _plane_basis(normal: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Two unit vectors in the plane, with (e1, e2, normal) right-handed."""
    helper = np.array([1.0, 0.0, 0.0]) if abs(normal[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(normal, helper)
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(normal, e1)


def turn_axis(
    views: list[MarkerView | None],
    yaws: list[float],
    table: TablePlane,
    height_m: float,
    shifts: list[FloatArray] | None = None,
) -> TurnAxis:
    """The vertical axis the views turned about, from their centroids and the headings (rad, about
    the base's z, which is the table's normal): each centroid c_k = axis + R(yaw_k) v in the
    table's plane, linear in the axis and v. ``shifts`` (optical frame) are taken off the centroids
    first: how far the axis itself was from where it should be in each view (a motion ends within
    millimetres of its goal). Headings partly hidden (small area) are left out, and then the worst
    while the fit disagrees; CalibrationError with fewer than two left."""
    if len(views) != len(yaws) or (shifts is not None and len(shifts) != len(views)):
        raise CalibrationError("one heading per view")
    present = {k: view for k, view in enumerate(views) if view is not None}
    if not present:
        raise CalibrationError("the held tool was not seen in any heading")
    largest = max(view.area_m2 for view in present.values())
    used = [k for k, view in present.items() if view.area_m2 >= MIN_AREA_SHARE * largest]
    normal = np.asarray(table.normal, dtype=np.float64)
    e1, e2 = _plane_basis(normal)
    centroids = {k: present[k].centroid - (0.0 if shifts is None else shifts[k]) for k in used}
    flat = {k: (float(c @ e1), float(c @ e2)) for k, c in centroids.items()}

    def fit(subset: list[int]) -> tuple[FloatArray, FloatArray]:
        rows: list[list[float]] = []
        rhs: list[float] = []
        for k in subset:
            cos, sin = math.cos(yaws[k]), math.sin(yaws[k])
            rows += [[1.0, 0.0, cos, -sin], [0.0, 1.0, sin, cos]]
            rhs += flat[k]
        a, b = np.array(rows), np.array(rhs)
        solution = np.linalg.lstsq(a, b, rcond=None)[0]
        return solution, np.linalg.norm((a @ solution - b).reshape(-1, 2), axis=1)

    if len(used) < 2:
        areas = ", ".join("-" if v is None else f"{1e4 * v.area_m2:.1f}" for v in views)
        raise CalibrationError(
            f"the held tool was seen whole in {len(used)} heading(s) of {len(views)}; need two "
            f"(seen area per heading, cm2: {areas})"
        )
    solution, per_heading = fit(used)
    while per_heading.max() > MAX_AXIS_RESIDUAL_M:
        if len(used) <= 3:  # two headings fit any circle: which one is off cannot be told
            raise CalibrationError(
                f"the held tool's headings disagree by {1000 * per_heading.max():.1f} mm about one axis"
            )
        # Leave out the heading without which the rest agree best.
        trials = [(fit(used[:j] + used[j + 1 :]), j) for j in range(len(used))]
        (solution, per_heading), worst = min(trials, key=lambda t: float(t[0][1].max()))
        used.pop(worst)
    point: FloatArray = solution[0] * e1 + solution[1] * e2 + normal * (table.offset + height_m)
    return TurnAxis(
        point=point,
        radius_m=float(np.hypot(solution[2], solution[3])),
        residual_rms_m=float(np.sqrt(np.mean(per_heading**2))),
        used=tuple(used),
    )
