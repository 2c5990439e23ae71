"""The mouth's depth, even while the spoon or the arm hides it (the drinking paper, Mouth Detection).

The depth is read from the depth image at the mouth pixel, unless the reading is clearly off the face:
then it comes from the plane through three points that stay visible while the spoon approaches (the
forehead and both cheeks), shifted by a per-user offset that one unoccluded frame calibrates.

The paper writes the shifted plane as P(u) = u fh + s (fh - rc) + t (fh - lc), with u a scale of the
forehead point in the camera frame. Here u is the signed distance in metres from that plane to the mouth
along the plane's normal: the same at the calibration distance, but it stays right when the person
leans toward or away from the camera, where a scale would grow or shrink with the distance.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np
from numpy.typing import ArrayLike, NDArray

from feedd.drivers.protocol import FloatArray, Intrinsics
from feedd.vision.face import FaceBox, Pixel, mouth_pixel
from feedd.vision.geometry import deproject, pixel_ray, robust_depth


class MouthMethod(StrEnum):
    DEPTH = "depth"  # read at the mouth pixel
    PLANE = "plane"  # from the forehead-cheek plane (the mouth is occluded or unread)


@dataclass(frozen=True)
class FacePlaneParams:
    # Fractions (of the face box width, height) of the three points. The Haar box's top edge runs across
    # the forehead; the cheek points sit under the eyes, beside the nose, above the mouth, where a spoon
    # coming to the mouth does not reach. "Left" is the image's left (the person's right cheek).
    forehead: tuple[float, float] = (0.5, 0.12)
    left_cheek: tuple[float, float] = (0.25, 0.58)
    right_cheek: tuple[float, float] = (0.75, 0.58)
    # Radius of each depth window as a fraction of the face width (a 150 px face: 6 px).
    window_fraction: float = 0.04
    # A face plane turned further than this from the camera's view is not a frontal face (the Haar
    # detector finds only those): one of the points is on the spoon, the hair or the background.
    max_tilt_rad: float = math.radians(60.0)


@dataclass(frozen=True)
class MouthDepthParams:
    plane: FacePlaneParams = field(default_factory=FacePlaneParams)
    # Radius of the depth window at the mouth as a fraction of the face width.
    mouth_window_fraction: float = 0.04
    # A depth reading this much nearer (or farther) than the calibrated plane predicts is not the
    # mouth: a spoon or arm in front, or a hole in the depth image. It must stay below the distance
    # the spoon stops in front of the mouth (1-10 cm): a spoon closer to the face plane than this is
    # read as the mouth, and the spoon, aiming that distance in front of itself, would stop short.
    # 1 cm is still several times a depth camera's noise at arm's length after the window median.
    occlusion_margin: float = 0.01  # m
    # Lips stand at most a few cm off the forehead-cheek plane; an offset beyond this is an occluder.
    max_offset: float = 0.05  # m


@dataclass(frozen=True, eq=False)
class FacePlane:
    """The plane through the forehead and cheek points, in the optical frame; normal toward the camera."""

    forehead: FloatArray
    left_cheek: FloatArray
    right_cheek: FloatArray
    normal: FloatArray

    def signed_distance(self, point: ArrayLike) -> float:
        """Metres from the plane to ``point``, positive on the camera's side."""
        return float(np.dot(self.normal, np.asarray(point, dtype=np.float64) - self.forehead))

    def intersect(self, ray: FloatArray, offset: float = 0.0) -> FloatArray | None:
        """Where the ray from the camera centre along ``ray`` meets the plane shifted ``offset`` toward
        the camera, or None if it runs (nearly) parallel to it or meets it behind the camera."""
        along = float(np.dot(self.normal, ray))
        if abs(along) < 1e-6 * float(np.linalg.norm(ray)):
            return None
        scale = (float(np.dot(self.normal, self.forehead)) + offset) / along
        if scale <= 0.0:
            return None
        result: FloatArray = scale * ray
        return result


def face_plane_pixels(face: FaceBox, params: FacePlaneParams | None = None) -> tuple[Pixel, Pixel, Pixel]:
    params = params or FacePlaneParams()
    return face.point(*params.forehead), face.point(*params.left_cheek), face.point(*params.right_cheek)


def _window_radius(face: FaceBox, fraction: float) -> int:
    return max(1, round(fraction * face.width))


def fit_face_plane(
    depth: NDArray[np.float32], intrinsics: Intrinsics, face: FaceBox, params: FacePlaneParams | None = None
) -> FacePlane | None:
    """The forehead-cheek plane of ``face``, or None when a point has no depth or the three points do
    not make a plausible frontal face."""
    params = params or FacePlaneParams()
    radius = _window_radius(face, params.window_fraction)
    points = []
    for pixel in face_plane_pixels(face, params):
        z = robust_depth(depth, pixel, radius)
        if z is None:
            return None
        points.append(deproject(pixel, z, intrinsics))
    forehead, left_cheek, right_cheek = points
    normal = np.cross(right_cheek - forehead, left_cheek - forehead)
    length = float(np.linalg.norm(normal))
    if length < 1e-9:
        return None
    normal /= length
    if np.dot(normal, forehead) > 0.0:
        normal = -normal  # toward the camera centre (the origin)
    view = -forehead / float(np.linalg.norm(forehead))
    if math.acos(float(np.clip(np.dot(normal, view), -1.0, 1.0))) > params.max_tilt_rad:
        return None
    return FacePlane(forehead, left_cheek, right_cheek, normal)


def mouth_offset(plane: FacePlane, mouth_in_camera: ArrayLike) -> float:
    """The per-user offset u: signed distance (m) of an unoccluded mouth from its face plane."""
    return plane.signed_distance(mouth_in_camera)


def mouth_on_plane(
    plane: FacePlane, pixel: Pixel, intrinsics: Intrinsics, offset: float
) -> FloatArray | None:
    """The mouth seen at ``pixel`` on the face plane shifted by the user's offset, in the optical frame."""
    return plane.intersect(pixel_ray(pixel, intrinsics), offset)


@dataclass(frozen=True, eq=False)
class MouthMeasurement:
    """One frame's mouth, before tracking."""

    pixel: Pixel
    position_in_camera: FloatArray
    method: MouthMethod
    measured_depth: float | None  # the depth image at the mouth pixel, None if unread
    plane: FacePlane | None
    calibrated: bool  # the plane was shifted by a calibrated offset (False: the raw plane)
    # A depth reading with no face plane to check it against could be the spoon itself.
    verified: bool = True


def measure_mouth(
    depth: NDArray[np.float32],
    intrinsics: Intrinsics,
    face: FaceBox,
    offset: float | None,
    params: MouthDepthParams | None = None,
    pixel: Pixel | None = None,
) -> MouthMeasurement | None:
    """The mouth of ``face`` in the optical frame, read from depth or, when occluded, from the plane.
    ``pixel``: the mouth in the image when known (the lips' centroid), else the face box's golden ratio.

    With no calibrated ``offset`` a reading within ``max_offset`` of the raw plane is taken as the mouth
    (and may calibrate the offset); otherwise the raw plane stands in. None when neither the mouth nor
    the plane can be read.
    """
    params = params or MouthDepthParams()
    pixel = mouth_pixel(face) if pixel is None else pixel
    ray = pixel_ray(pixel, intrinsics)
    measured = robust_depth(depth, pixel, _window_radius(face, params.mouth_window_fraction))
    plane = fit_face_plane(depth, intrinsics, face, params.plane)

    calibrated = offset is not None

    def from_depth(verified: bool) -> MouthMeasurement | None:
        if measured is None:
            return None
        return MouthMeasurement(
            pixel, ray * measured, MouthMethod.DEPTH, measured, plane, calibrated, verified
        )

    predicted = None if plane is None else plane.intersect(ray, offset if offset is not None else 0.0)
    if predicted is None:
        return from_depth(verified=False)
    tolerance = params.occlusion_margin if calibrated else params.max_offset
    if measured is not None and abs(measured - float(predicted[2])) <= tolerance:
        return from_depth(verified=True)
    return MouthMeasurement(pixel, predicted, MouthMethod.PLANE, measured, plane, calibrated)
