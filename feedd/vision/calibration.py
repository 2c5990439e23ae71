"""Camera-to-robot calibration from points seen by the camera and known in the base frame.

Four calibrations share one Procrustes (``fit_rigid_transform``): the speech paper's three points,
the workspace camera's turn axis (below), the feeding paper's ball on the end effector (RANSAC sphere
fit, then Procrustes over N poses) and, for a camera on the wrist, hand-eye on a board (AX = XB).
What `feedd calibrate` stores per setup is ``CameraExtrinsics`` (``extrinsics_from_dict`` reads it).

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
from enum import StrEnum
from typing import Final

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from feedd.drivers.protocol import FloatArray, Frame, Intrinsics
from feedd.vision.geometry import kabsch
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
    rotation, translation = kabsch(camera, base)
    transform = np.eye(4)
    transform[:3, :3] = rotation
    transform[:3, 3] = translation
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


# ------------------------------------------------------------------ the ball on the end effector
#
# The feeding paper's calibration: an orange ball fixed to the end effector is moved through N arm
# poses; in each RGB-D frame the ball's pixels are found by colour, their 3-D points fitted with a
# sphere by RANSAC (the camera sees only the front cap of the ball: the known radius puts the centre
# behind it), and the N centres in the optical frame are matched with the N ball centres the arm's
# kinematics give in the base frame by orthogonal Procrustes (fit_rigid_transform).

# An orange ball under the sim's and a room's light: hue 5-25 (OpenCV's 0-180), saturated, not dark.
BALL_HSV_LOWER: Final = (5, 120, 70)
BALL_HSV_UPPER: Final = (25, 255, 255)
MIN_BALL_POINTS = 30
# RANSAC: a point is an inlier within this of the sphere (m): about three standard deviations of a
# D435's depth noise at half a metre. Chosen from the sensor's noise, not fitted to the figures.
SPHERE_INLIER_M = 0.003
SPHERE_ITERATIONS = 200


@dataclass(frozen=True)
class SphereFit:
    centre: FloatArray  # m, in the points' frame
    inliers: int
    points: int
    rms_m: float  # of the inliers' distances to the sphere


def ball_points(
    frame: Frame,
    hsv_lower: tuple[int, int, int] = BALL_HSV_LOWER,
    hsv_upper: tuple[int, int, int] = BALL_HSV_UPPER,
) -> FloatArray:
    """The optical-frame points (N x 3) of the pixels of the ball's colour that have a depth reading."""
    if frame.depth is None:
        raise CalibrationError("the ball calibration needs a depth camera; this camera gives colour only")
    hsv = cv2.cvtColor(frame.rgb, cv2.COLOR_RGB2HSV)
    mask = cv2.inRange(hsv, np.array(hsv_lower, np.uint8), np.array(hsv_upper, np.uint8)) > 0
    points, valid = deproject_image(frame.depth, frame.intrinsics)
    selected: FloatArray = points[mask & valid]
    return selected


def _sphere_through(points: FloatArray) -> tuple[FloatArray, float] | None:
    """The sphere through four points (|p|^2 = 2 c.p + k, linear in c and k); None if degenerate."""
    a = np.column_stack([2.0 * points, np.ones(len(points))])
    b = (points**2).sum(axis=1)
    if abs(np.linalg.det(a)) < 1e-15:
        return None
    solution = np.linalg.solve(a, b)
    centre = solution[:3]
    radius_sq = float(solution[3] + centre @ centre)
    return (centre, math.sqrt(radius_sq)) if radius_sq > 0 else None


def _refine_centre(points: FloatArray, centre: FloatArray, radius: float, steps: int = 10) -> FloatArray:
    """Gauss-Newton on the centre of a sphere of known radius: min sum (|p - c| - r)^2."""
    c = centre.copy()
    for _ in range(steps):
        offsets = c - points
        distances = np.linalg.norm(offsets, axis=1)
        distances[distances < 1e-12] = 1e-12
        jacobian = offsets / distances[:, None]
        residual = distances - radius
        step = np.linalg.lstsq(jacobian, -residual, rcond=None)[0]
        c += step
        if float(np.linalg.norm(step)) < 1e-9:
            break
    return c


def fit_sphere_ransac(
    points: ArrayLike,
    radius: float,
    rng: np.random.Generator,
    inlier_m: float = SPHERE_INLIER_M,
    iterations: int = SPHERE_ITERATIONS,
) -> SphereFit:
    """The centre of a ball of known ``radius`` (m) from points on its surface, some not on it (a
    finger, an edge pixel of the table): RANSAC over four-point spheres whose radius is near the
    known one, then a least-squares centre on the best set's inliers."""
    cloud = np.asarray(points, dtype=np.float64)
    if cloud.ndim != 2 or cloud.shape[1] != 3:
        raise CalibrationError(f"need N x 3 points, got {cloud.shape}")
    cloud = cloud[np.all(np.isfinite(cloud), axis=1)]
    if len(cloud) < MIN_BALL_POINTS:
        raise CalibrationError(
            f"{len(cloud)} points of the ball's colour with depth; need {MIN_BALL_POINTS}: "
            "is the ball in view?"
        )
    if not (math.isfinite(radius) and radius > 0):
        raise CalibrationError(f"the ball's radius must be a positive length, got {radius!r}")
    best_inliers: NDArray[np.bool_] | None = None
    best_count = 0
    for _ in range(iterations):
        sample = cloud[rng.choice(len(cloud), 4, replace=False)]
        sphere = _sphere_through(sample)
        if sphere is None or abs(sphere[1] - radius) > 0.2 * radius:
            continue
        inliers = np.abs(np.linalg.norm(cloud - sphere[0], axis=1) - radius) < inlier_m
        count = int(np.count_nonzero(inliers))
        if count > best_count:
            best_inliers, best_count = inliers, count
    if best_inliers is None or best_count < MIN_BALL_POINTS:
        raise CalibrationError(
            f"no sphere of radius {radius * 1000:.0f} mm in the ball's points (best: {best_count} of "
            f"{len(cloud)} within {inlier_m * 1000:.0f} mm): check the ball's radius and colour range"
        )
    chosen = cloud[best_inliers]
    # The four-point sphere's centre is noisy; start from the inliers' centroid pushed back by r along
    # the viewing ray (the camera sees the cap facing it), then solve for the known radius.
    centroid = chosen.mean(axis=0)
    start = centroid + radius * centroid / max(float(np.linalg.norm(centroid)), 1e-9)
    centre = _refine_centre(chosen, start, radius)
    residual = np.linalg.norm(chosen - centre, axis=1) - radius
    return SphereFit(centre, best_count, len(cloud), float(np.sqrt(np.mean(residual**2))))


def ball_calibration(centres_in_camera: ArrayLike, ball_in_base: ArrayLike) -> RigidFit:
    """base_from_camera from the ball's N fitted centres and where the arm put it (N >= 3 poses)."""
    return fit_rigid_transform(centres_in_camera, ball_in_base)


def ball_in_base(tool_pose: FloatArray, ball_in_tool: ArrayLike) -> FloatArray:
    """Where the ball's centre is for a tool pose: its offset from the tool frame is the mount's."""
    offset = np.asarray(ball_in_tool, dtype=np.float64)
    centre: FloatArray = tool_pose[:3, :3] @ offset + tool_pose[:3, 3]
    return centre


# --------------------------------------------------------------------- hand-eye (the wrist camera)
#
# A camera on the wrist sees a fixed target (an ArUco grid board on the table) from N arm poses. With
# A_i the tool pose, B_i the target's pose in the camera and X the camera in the tool frame,
# A_i X B_i is the target in the base frame, the same for every i: AX = XB for every pair of poses.
# OpenCV's calibrateHandEye solves it (Park-Martin, Tsai, ...). Its error without a ground truth is
# how far the N poses of the target disagree.

ARUCO_DICTIONARY: Final = "DICT_4X4_50"


@dataclass(frozen=True)
class TargetBoard:
    """An ArUco grid board: ``columns`` x ``rows`` markers of ``marker_m`` with gaps of ``gap_m``."""

    columns: int = 3
    rows: int = 3
    marker_m: float = 0.03
    gap_m: float = 0.008

    @property
    def width_m(self) -> float:
        return self.columns * self.marker_m + (self.columns - 1) * self.gap_m

    @property
    def height_m(self) -> float:
        return self.rows * self.marker_m + (self.rows - 1) * self.gap_m

    def cv_board(self) -> object:
        dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, ARUCO_DICTIONARY))
        return cv2.aruco.GridBoard((self.columns, self.rows), self.marker_m, self.gap_m, dictionary)

    def image(self, pixels: int, margin: int) -> NDArray[np.uint8]:
        """The board to print (or texture), ``pixels`` square with a white ``margin`` (pixels): the
        board's own frame has its origin at the top-left marker's corner, x right, y down the image."""
        board = self.cv_board()
        image: NDArray[np.uint8] = board.generateImage((pixels, pixels), marginSize=margin)  # type: ignore[attr-defined]
        return image


MIN_BOARD_MARKERS = 2
MAX_REPROJECTION_PX = 2.0


def board_pose_in_camera(rgb: NDArray[np.uint8], intrinsics: Intrinsics, board: TargetBoard) -> FloatArray:
    """4x4 pose of the board's frame in the camera's optical frame, from its markers (solvePnP on
    every corner found); CalibrationError when too few markers are seen or they do not agree."""
    cv_board = board.cv_board()
    detector = cv2.aruco.ArucoDetector(cv_board.getDictionary())  # type: ignore[attr-defined]
    gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
    corners, ids, _ = detector.detectMarkers(gray)
    if ids is None or len(ids) < MIN_BOARD_MARKERS:
        raise CalibrationError(
            f"{0 if ids is None else len(ids)} markers of the board seen; need {MIN_BOARD_MARKERS}"
        )
    object_points, image_points = cv_board.matchImagePoints(corners, ids)  # type: ignore[attr-defined]
    camera = np.array(
        [[intrinsics.fx, 0.0, intrinsics.cx], [0.0, intrinsics.fy, intrinsics.cy], [0.0, 0.0, 1.0]]
    )
    ok, rvec, tvec = cv2.solvePnP(object_points, image_points, camera, None, flags=cv2.SOLVEPNP_IPPE)
    if not ok:
        raise CalibrationError("the board's pose could not be solved from its corners")
    rvec, tvec = cv2.solvePnPRefineLM(object_points, image_points, camera, None, rvec, tvec)
    projected, _ = cv2.projectPoints(object_points, rvec, tvec, camera, None)
    error = float(np.sqrt(np.mean(np.sum((projected - image_points) ** 2, axis=-1))))
    if error > MAX_REPROJECTION_PX:
        raise CalibrationError(f"the board's corners disagree by {error:.1f} px (a marker misread?)")
    pose = np.eye(4)
    pose[:3, :3] = cv2.Rodrigues(rvec)[0]
    pose[:3, 3] = tvec.reshape(3)
    return pose


@dataclass(frozen=True)
class HandEyeFit:
    tool_from_camera: FloatArray  # 4x4: the camera's optical frame in the kinematic model's tool frame
    target_in_base: FloatArray  # 4x4: the mean of the target poses the fit implies
    spread_m: FloatArray  # per pose: how far its target position is from the mean (m)
    spread_deg: FloatArray  # per pose: how far its target rotation is from the mean (degrees)

    @property
    def rms(self) -> float:
        return float(np.sqrt(np.mean(self.spread_m**2)))


def _mean_rotation(rotations: list[FloatArray]) -> FloatArray:
    u, _, vt = np.linalg.svd(sum(rotations))
    flip = np.diag([1.0, 1.0, math.copysign(1.0, float(np.linalg.det(u @ vt)))])
    mean: FloatArray = u @ flip @ vt
    return mean


def hand_eye_calibration(tool_poses: list[FloatArray], targets_in_camera: list[FloatArray]) -> HandEyeFit:
    """The wrist camera in the tool frame from N >= 3 tool poses (base frame) and the target's pose
    seen by the camera in each (OpenCV's Park-Martin solution of AX = XB)."""
    if len(tool_poses) != len(targets_in_camera):
        raise CalibrationError("one target pose per tool pose")
    if len(tool_poses) < 3:
        raise CalibrationError(f"hand-eye needs at least three poses, got {len(tool_poses)}")
    tools = [np.asarray(p, dtype=np.float64) for p in tool_poses]
    targets = [np.asarray(p, dtype=np.float64) for p in targets_in_camera]
    for pose in tools + targets:
        if pose.shape != (4, 4) or not np.all(np.isfinite(pose)):
            raise CalibrationError("poses must be finite 4x4 transforms")
    turns = [pose_error(tools[0], tool).rotation_deg for tool in tools[1:]]
    if max(turns) < 5.0:
        raise CalibrationError(
            f"the tool poses turn at most {max(turns):.1f} degrees from the first: hand-eye needs "
            "rotations about at least two axes (turn the wrist by 10 degrees or more)"
        )
    rotation, translation = cv2.calibrateHandEye(
        [t[:3, :3] for t in tools],
        [t[:3, 3] for t in tools],
        [b[:3, :3] for b in targets],
        [b[:3, 3] for b in targets],
        method=cv2.CALIB_HAND_EYE_PARK,
    )
    camera = np.eye(4)
    camera[:3, :3] = rotation
    camera[:3, 3] = np.asarray(translation).reshape(3)
    if not np.all(np.isfinite(camera)):
        raise CalibrationError("hand-eye found no solution: the poses are degenerate")
    in_base = [tool @ camera @ target for tool, target in zip(tools, targets, strict=True)]
    mean = np.eye(4)
    mean[:3, :3] = _mean_rotation([p[:3, :3] for p in in_base])
    mean[:3, 3] = np.mean([p[:3, 3] for p in in_base], axis=0)
    errors = [pose_error(p, mean) for p in in_base]
    return HandEyeFit(
        tool_from_camera=camera,
        target_in_base=mean,
        spread_m=np.array([e.translation_m for e in errors]),
        spread_deg=np.array([e.rotation_deg for e in errors]),
    )


# ------------------------------------------------------------------- what a setup's file stores


class Mount(StrEnum):
    TABLE = "table"  # fixed: the stored pose is base_from_camera
    WRIST = "wrist"  # on the hand: the stored pose is tool_from_camera


@dataclass(frozen=True)
class CameraExtrinsics:
    """One camera's calibration as `feedd calibrate` stores it per setup."""

    mount: Mount
    pose: FloatArray  # 4x4; table: base_from_camera, wrist: tool_from_camera
    method: str  # ball, hand-eye or three-point
    rms_m: float  # the fit's own error (residuals or the target's spread), m
    poses: int  # how many arm poses or points went into it

    def to_dict(self) -> dict[str, object]:
        return {
            "mount": self.mount.value,
            "pose": [[float(v) for v in row] for row in self.pose],
            "method": self.method,
            "rms_mm": round(1000.0 * self.rms_m, 3),
            "poses": self.poses,
        }


def extrinsics_from_dict(data: object) -> dict[str, CameraExtrinsics]:
    """``{"cameras": {name: {...}}}`` as written by ``CameraExtrinsics.to_dict``; CalibrationError
    naming the camera and the field that is wrong."""
    if not isinstance(data, dict) or not isinstance(data.get("cameras"), dict):
        raise CalibrationError('not a calibration file: no "cameras" table')
    cameras: dict[str, CameraExtrinsics] = {}
    for name, entry in data["cameras"].items():
        where = f"cameras.{name}"
        if not isinstance(entry, dict):
            raise CalibrationError(f"{where}: not a table")
        try:
            mount = Mount(str(entry.get("mount")))
        except ValueError:
            raise CalibrationError(
                f"{where}.mount: {entry.get('mount')!r} is neither table nor wrist"
            ) from None
        try:
            pose = np.array(entry.get("pose"), dtype=np.float64)
        except (TypeError, ValueError):
            raise CalibrationError(f"{where}.pose: not a 4x4 matrix of numbers") from None
        rotation = pose[:3, :3] if pose.shape == (4, 4) else np.zeros((3, 3))
        if (
            pose.shape != (4, 4)
            or not np.all(np.isfinite(pose))
            or not np.allclose(rotation @ rotation.T, np.eye(3), atol=1e-6)
            or np.linalg.det(rotation) <= 0
            or not np.allclose(pose[3], [0.0, 0.0, 0.0, 1.0])
        ):
            raise CalibrationError(f"{where}.pose: not a rigid 4x4 transform")
        rms_mm, poses = entry.get("rms_mm", 0.0), entry.get("poses", 0)
        if not isinstance(rms_mm, int | float) or not isinstance(poses, int):
            raise CalibrationError(f"{where}: rms_mm must be a number and poses an integer")
        cameras[str(name)] = CameraExtrinsics(
            mount, pose, str(entry.get("method", "")), rms_mm / 1000.0, poses
        )
    return cameras


@dataclass(frozen=True)
class CalibrationRun:
    """One calibration as `feedd calibrate` reports and stores it."""

    camera: str  # the camera's name in the driver (scene, spoon)
    extrinsics: CameraExtrinsics
    truth_error: PoseError | None  # against a simulator's ground truth; None on a real robot
    summary: str  # how many poses saw the target, and the like
