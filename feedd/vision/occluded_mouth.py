"""The mouth while the cup hides it (the drinking paper, Mouth Detection, eqs. 1-5).

One unoccluded frame calibrates the per-user offset u (the mouth's signed distance from the plane
through the forehead and both cheeks, feedd/vision/mouth_depth.py; MouthFinder.calibrate). Then, in
every frame, the plane is fitted again from those three points (they stay visible while the cup is
at the lips), shifted by u, and the mouth is where the camera ray through the golden-ratio mouth pixel
meets it. The depth image at the mouth itself is never read: it sees the cup.

When the face detector loses the face (the cup covers its lower half), the face box of the last
detection stands in for at most ``hold_box_s``: the head hardly moves while it drinks, and the three
points are still read from this frame's depth, so a head that does move moves the plane with it (and
one that moved far puts the points off the face: the plane turns, and is refused).

The robot's hand, tilting the cup, can hide the forehead or a cheek point too. So, as the paper's
"three points that can typically be observed", there are a few triples of face points (the paper's
forehead and cheeks first), each with its own offset u calibrated in the same unoccluded frame; each
frame uses the first triple whose plane is still turned as it was at calibration (a point on the hand
turns the plane away), and says which one it used.

The plane's normal (toward the camera, turned into the base frame) is also the face's normal: the
cup comes in along it.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass, field

import numpy as np

from feedd.drivers.protocol import FloatArray, Frame
from feedd.errors import BadInput
from feedd.vision.face import FaceBox, FaceDetectionParams, detect_faces, mouth_pixel
from feedd.vision.geometry import camera_to_base
from feedd.vision.mouth_depth import (
    FacePlaneParams,
    MouthDepthParams,
    fit_face_plane,
    measure_mouth,
    mouth_offset,
    mouth_on_plane,
)
from feedd.vision.mouth_finder import MouthFinder, MouthFinderParams

# Triples of face points (fractions of the face box: width, height), the paper's first. "Left" is the
# image's left. The others keep to one side and the forehead, for a hand that hides the other side.
PLANE_TRIPLES: tuple[FacePlaneParams, ...] = (
    FacePlaneParams(),
    FacePlaneParams(forehead=(0.5, 0.12), left_cheek=(0.62, 0.58), right_cheek=(0.8, 0.3)),
    FacePlaneParams(forehead=(0.5, 0.12), left_cheek=(0.2, 0.3), right_cheek=(0.38, 0.58)),
)


@dataclass(frozen=True)
class OccludedMouthParams:
    face: FaceDetectionParams = field(default_factory=FaceDetectionParams)
    triples: tuple[FacePlaneParams, ...] = PLANE_TRIPLES
    # s a lost face's last box stands in: long, as each frame's plane must still be turned as at the
    # calibration (a head that moved puts the box's points off the face, and the plane is refused)
    hold_box_s: float = 60.0
    max_turn_rad: float = 0.35  # a plane turned more than this from its calibration has a point off the face


@dataclass(frozen=True, eq=False)
class PlaneMouth:
    """One frame's mouth from the shifted face plane, in the base frame."""

    position: FloatArray  # m
    face_normal: FloatArray  # unit, out of the face (toward the camera's side)
    stamp: float
    face: FaceBox
    detected: bool  # the face was detected in this frame (False: the last box stood in)
    triple: int = 0  # which of the plane triples (0: the paper's forehead and cheeks)


def face_normal_in_base(normal_in_camera: FloatArray, camera_pose: FloatArray) -> FloatArray:
    n: FloatArray = camera_pose[:3, :3] @ np.asarray(normal_in_camera, dtype=np.float64)
    return n / float(np.linalg.norm(n))


class OccludedMouth:
    """The plane-and-offset mouth of one person. ``estimate`` runs off the event loop; thread-safe."""

    def __init__(self, params: OccludedMouthParams | None = None, *, offset: float | None = None) -> None:
        self.params = params or OccludedMouthParams()
        self._lock = threading.Lock()
        self._offset = offset
        # Per triple: (u, the plane's normal in the camera frame at calibration); None: not fitted then.
        self._triples: list[tuple[float, FloatArray | None] | None] = []
        self._box: tuple[FaceBox, float] | None = None  # last detected box and its frame stamp
        self._latest: PlaneMouth | None = None

    @property
    def offset(self) -> float | None:
        """u (m), once calibrated."""
        with self._lock:
            return self._offset

    def calibrate(self, frame: Frame) -> float:
        """u from one frame with the mouth in clear view (BadInput saying why when it is not); returns
        the paper's triple's u (each other triple gets its own from the same frame)."""
        finder = MouthFinder(
            MouthFinderParams(face=self.params.face, depth=MouthDepthParams(plane=self.params.triples[0]))
        )
        offset = finder.calibrate(frame)
        assert frame.depth is not None  # calibrate refuses a frame without depth
        faces = detect_faces(frame.rgb, self.params.face)
        measured = measure_mouth(frame.depth, frame.intrinsics, faces[0], offset) if faces else None
        triples: list[tuple[float, FloatArray | None] | None] = []
        for triple in self.params.triples:
            plane = fit_face_plane(frame.depth, frame.intrinsics, faces[0], triple) if faces else None
            if plane is None or measured is None:
                triples.append(None)
                continue
            triples.append((mouth_offset(plane, measured.position_in_camera), plane.normal.copy()))
        with self._lock:
            self._offset = offset
            self._triples = triples
            self._box = (faces[0], frame.stamp) if faces else None
        return offset

    def _face(self, frame: Frame) -> tuple[FaceBox, bool] | None:
        faces = detect_faces(frame.rgb, self.params.face)
        with self._lock:
            if faces:
                self._box = (faces[0], frame.stamp)
                return faces[0], True
            if self._box is not None and frame.stamp - self._box[1] <= self.params.hold_box_s:
                return self._box[0], False
        return None

    def estimate(self, frame: Frame) -> PlaneMouth | None:
        """The mouth in ``frame`` from the shifted plane; None without u, a face or the three points."""
        offset = self.offset
        if offset is None:
            raise BadInput("the mouth offset is not calibrated: one unoccluded frame first")
        if frame.depth is None:
            raise BadInput("the plane needs a depth camera; this frame has no depth")
        found = self._face(frame)
        if found is None:
            return None
        face, detected = found
        with self._lock:
            triples = list(self._triples) if self._triples else [(offset, None)]
        for index, calibrated in enumerate(triples):
            if calibrated is None or index >= len(self.params.triples):
                continue
            u, normal = calibrated
            plane = fit_face_plane(frame.depth, frame.intrinsics, face, self.params.triples[index])
            if plane is None:
                continue
            if normal is not None and math.acos(float(np.clip(np.dot(plane.normal, normal), -1.0, 1.0))) > (
                self.params.max_turn_rad
            ):
                continue  # a point of this triple is on the hand or the cup
            in_camera = mouth_on_plane(plane, mouth_pixel(face), frame.intrinsics, u)
            if in_camera is not None:
                break
        else:
            return None
        estimate = PlaneMouth(
            position=camera_to_base(in_camera, frame.camera_pose),
            face_normal=face_normal_in_base(plane.normal, frame.camera_pose),
            stamp=frame.stamp,
            face=face,
            detected=detected,
            triple=index,
        )
        with self._lock:
            if self._latest is None or estimate.stamp >= self._latest.stamp:
                self._latest = estimate
        return estimate

    def latest(self, now: float, max_age: float) -> PlaneMouth | None:
        """The newest estimate if it is at most ``max_age`` s old at clock time ``now``."""
        with self._lock:
            latest = self._latest
        if latest is None or now - latest.stamp > max_age:
            return None
        return latest
