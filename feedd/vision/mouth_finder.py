"""The mouth tracker the controller reads during an approach.

``update`` runs off the event loop (face detection takes tens of ms) and folds each frame's mouth into a
constant-velocity track (mouth_tracker.py); ``predicted`` is what the control loop calls every tick: the
track moved forward to that tick, with the age of its last measurement so no motion ever uses a stale
mouth. ``latest`` is the estimate as of its frame.
"""

from __future__ import annotations

import dataclasses
import logging
import threading
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from feedd.drivers.protocol import FloatArray, Frame
from feedd.errors import BadInput, FeeddError, SafetyFault
from feedd.vision.face import FaceBox, FaceDetectionParams, Pixel, detect_faces, mouth_pixel, plausible_faces
from feedd.vision.geometry import base_to_camera, camera_to_base, deproject, project
from feedd.vision.lips import LipLandmarks, lip_landmarks
from feedd.vision.mouth_depth import (
    MouthDepthParams,
    MouthMeasurement,
    MouthMethod,
    fit_face_plane,
    measure_mouth,
    mouth_offset,
)
from feedd.vision.mouth_tracker import MouthTracker, MouthTrackerParams

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class MouthFinderParams:
    face: FaceDetectionParams = field(default_factory=FaceDetectionParams)
    depth: MouthDepthParams = field(default_factory=MouthDepthParams)
    tracking: MouthTrackerParams = field(default_factory=MouthTrackerParams)
    # Older than this, ``latest`` answers None: at the 6 cm/s near the mouth, 0.5 s is 3 cm of travel
    # toward a mouth that may have moved.
    max_age: float = 0.5  # s
    # Without a given offset, the mean over this many unoccluded frames calibrates it.
    auto_calibrate_frames: int = 5
    # Confidence multipliers by how the depth was found (a ranking, not a probability).
    plane_confidence: float = 0.8
    uncalibrated_plane_confidence: float = 0.4
    unverified_depth_confidence: float = 0.6
    # A face found by this many agreeing detector windows counts as fully confident.
    confident_neighbours: int = 20
    # dlib's lip landmarks in each chosen face (feedd/vision/lips.py, the optional extra): for the
    # mouth-open input, and for the mouth pixel when ``mouth_from_lips``.
    lips: bool = False
    # The mouth pixel as the speech paper has it, the lips' centroid, instead of the drinking paper's
    # golden ratio of the face box (which it falls back to in a frame where the lips are not found).
    mouth_from_lips: bool = False


@dataclass(frozen=True, eq=False)
class MouthEstimate:
    position: FloatArray  # base frame, tracked (m): at ``stamp``, or at ``predicted_for`` when predicted
    measured_position: FloatArray  # base frame, this frame alone (m)
    velocity: FloatArray  # base frame (m/s), from the track
    pixel: Pixel  # in the frame it came from
    face: FaceBox
    stamp: float  # the frame's clock time
    method: MouthMethod
    confidence: float  # 0..1
    depth: float  # of the measured mouth along the optical axis (m)
    sequence: int = 0
    predicted_for: float | None = None  # clock time ``position`` was predicted to; None: the frame's
    position_std: float = 0.0  # per-axis std of ``position`` from the track (m)
    outlier: bool = False  # this frame's mouth was too far from the track: not folded in
    lips: LipLandmarks | None = None  # this frame's lips, when the finder measures them

    def as_event_data(self) -> dict[str, Any]:
        return {
            "position": [float(v) for v in self.position],
            "velocity": [float(v) for v in self.velocity],
            "pixel": [float(self.pixel[0]), float(self.pixel[1])],
            "face": self.face.as_event_data(),
            "stamp": self.stamp,
            "method": self.method.value,
            "confidence": self.confidence,
            "depth": self.depth,
            "predicted_for": self.predicted_for,
        }


class MouthFinder:
    """Tracks one person's mouth through a stream of RGB-D frames.

    Thread-safe: ``update`` may run in a worker thread while the event loop calls ``latest``.
    """

    def __init__(self, params: MouthFinderParams | None = None, *, mouth_offset: float | None = None) -> None:
        self.params = params or MouthFinderParams()
        self._lock = threading.Lock()
        self._track = MouthTracker(self.params.tracking)
        self._latest: MouthEstimate | None = None
        self._offset = mouth_offset
        self._offset_fixed = mouth_offset is not None
        self._offset_samples: list[float] = []
        self._lips_failed = False  # logged once

    @property
    def mouth_offset(self) -> float | None:
        """The per-user offset u (m) of the mouth from the forehead-cheek plane, once known."""
        with self._lock:
            return self._offset

    def reset(self, *, forget_offset: bool = False) -> None:
        """Forget the track (a new approach); ``forget_offset`` also for a new person."""
        with self._lock:
            self._track.reset()
            self._latest = None
            if forget_offset:
                self._offset = None
                self._offset_fixed = False
                self._offset_samples.clear()

    def calibrate(self, frame: Frame) -> float:
        """Calibrate the offset from one frame where the mouth is in clear view; returns it (m)."""
        depth = self._require_depth(frame)
        faces = plausible_faces(detect_faces(frame.rgb, self.params.face), depth, frame.intrinsics)
        if not faces:
            raise BadInput("no face in the calibration frame")
        face = self._choose(faces, frame)
        plane = fit_face_plane(depth, frame.intrinsics, face, self.params.depth.plane)
        if plane is None:
            raise BadInput("the forehead and cheeks have no depth in the calibration frame")
        measurement = measure_mouth(depth, frame.intrinsics, face, None, self.params.depth)
        if measurement is None or measurement.method is not MouthMethod.DEPTH:
            if measurement is None or measurement.measured_depth is None:
                seen = "no depth reading"
            else:
                off = plane.signed_distance(
                    deproject(measurement.pixel, measurement.measured_depth, frame.intrinsics)
                )
                seen = f"a depth reading {100 * off:+.0f} cm off the face"
            raise BadInput(f"the mouth is not in clear view in the calibration frame ({seen} at the mouth)")
        offset = mouth_offset(plane, measurement.position_in_camera)
        with self._lock:
            self._offset = offset
            self._offset_fixed = True
            self._offset_samples.clear()
        return offset

    def update(self, frame: Frame) -> MouthEstimate | None:
        """Find the mouth in ``frame``; None (and the previous estimate kept, ageing) if there is no face.
        A mouth the track gated out as an outlier comes back with ``outlier`` set, the track's own
        position and no confidence, and does not replace the estimate ``latest`` and ``predicted`` give."""
        depth = self._require_depth(frame)
        faces = detect_faces(frame.rgb, self.params.face)
        if not faces:
            return None
        face = self._choose(faces, frame)
        offset = self.mouth_offset
        lips = self._lips(frame, face) if self.params.lips or self.params.mouth_from_lips else None
        pixel = lips.centroid if lips is not None and self.params.mouth_from_lips else None
        measurement = measure_mouth(depth, frame.intrinsics, face, offset, self.params.depth, pixel)
        if measurement is None or self._looks_like_an_occluder(measurement, frame):
            return None
        self._learn_offset(measurement)
        measured = camera_to_base(measurement.position_in_camera, frame.camera_pose)
        with self._lock:
            update = self._track.update(measured, frame.stamp)
            estimate = MouthEstimate(
                position=update.position,
                measured_position=measured,
                velocity=update.velocity,
                pixel=measurement.pixel,
                face=face,
                stamp=frame.stamp,
                method=measurement.method,
                confidence=self._confidence(face, measurement) if update.accepted else 0.0,
                depth=float(measurement.position_in_camera[2]),
                sequence=frame.sequence,
                outlier=not update.accepted,
                lips=lips,
            )
            # An outlier is reported but never becomes the estimate the spoon follows: the track holds
            # (and ages) until a frame agrees with it or with the track.
            if update.accepted and (self._latest is None or estimate.stamp >= self._latest.stamp):
                self._latest = estimate
        return estimate

    def _lips(self, frame: Frame, face: FaceBox) -> LipLandmarks | None:
        """The lips in ``face``; None, logged once, when dlib fails on a frame: the optional lips must
        never cost the mouth itself (it falls back to the face box's golden ratio)."""
        try:
            return lip_landmarks(frame.rgb, face)
        except (FeeddError, RuntimeError) as err:
            if not self._lips_failed:
                log.error("lip landmarks failed, the mouth is found from the face box: %s", err)
                self._lips_failed = True
            return None

    def latest(self, now: float, max_age: float | None = None) -> tuple[MouthEstimate, float] | None:
        """The newest estimate and its age (s) at clock time ``now``; None if none or older than max_age."""
        limit = self.params.max_age if max_age is None else max_age
        with self._lock:
            estimate = self._latest
        if estimate is None:
            return None
        age = max(0.0, now - estimate.stamp)
        if age > limit:
            return None
        return estimate, age

    def predicted(
        self, now: float, max_age: float | None = None, lead: float = 0.0
    ) -> tuple[MouthEstimate, float] | None:
        """The newest estimate moved along the track to clock time ``now + lead`` (where the mouth is
        then, not where it was in its frame), and the age (s) of its frame at ``now``; its confidence
        falls with that age. None if there is none, or it is older than ``max_age``."""
        limit = self.params.max_age if max_age is None else max_age
        with self._lock:
            estimate = self._latest
            prediction = self._track.predict(now, lead) if estimate is not None else None
        if estimate is None or prediction is None:
            return None
        age = max(0.0, now - estimate.stamp)
        if age > limit:
            return None
        moved = dataclasses.replace(
            estimate,
            position=prediction.position,
            velocity=prediction.velocity,
            confidence=estimate.confidence * prediction.confidence,
            predicted_for=now + lead,
            position_std=prediction.position_std_m,
        )
        return moved, age

    def fresh(self, now: float, max_age: float | None = None) -> MouthEstimate:
        """The newest estimate, or SafetyFault if there is none young enough to move on."""
        found = self.latest(now, max_age)
        if found is None:
            with self._lock:
                previous = self._latest
            if previous is None:
                detail = "no mouth seen yet"
            else:
                detail = f"last seen {now - previous.stamp:.2f} s ago"
            raise SafetyFault(f"no fresh mouth estimate: {detail}", code="stale_mouth_estimate")
        return found[0]

    @staticmethod
    def _require_depth(frame: Frame) -> NDArray[np.float32]:
        if frame.depth is None:
            raise BadInput("the mouth finder needs a depth camera; this frame has no depth")
        return frame.depth

    def _choose(self, faces: list[FaceBox], frame: Frame) -> FaceBox:
        """The face nearest the tracked mouth (projected into this frame), else the largest one."""
        with self._lock:
            previous = self._latest if self._track.initialised else None
        if previous is None or len(faces) == 1:
            return faces[0]
        in_camera = base_to_camera(previous.position, frame.camera_pose)
        if in_camera[2] <= 0.0:
            return faces[0]
        target = project(in_camera, frame.intrinsics)

        def distance(face: FaceBox) -> float:
            u, v = mouth_pixel(face)
            return float(np.hypot(u - target[0], v - target[1]))

        return min(faces, key=distance)

    def _looks_like_an_occluder(self, measurement: MouthMeasurement, frame: Frame) -> bool:
        """An unverified depth reading (no face plane to check it) clearly nearer than the tracked mouth
        is the spoon or the arm: better no estimate this frame than one on the spoon."""
        if measurement.verified:
            return False
        with self._lock:
            previous = self._latest if self._track.initialised else None
        if previous is None or frame.stamp - previous.stamp > self.params.tracking.reset_after_s:
            return False
        tracked_depth = float(base_to_camera(previous.position, frame.camera_pose)[2])
        return float(measurement.position_in_camera[2]) < tracked_depth - self.params.depth.occlusion_margin

    def _learn_offset(self, measurement: MouthMeasurement) -> None:
        if measurement.method is not MouthMethod.DEPTH or measurement.plane is None:
            return
        with self._lock:
            if self._offset_fixed:
                return
            self._offset_samples.append(mouth_offset(measurement.plane, measurement.position_in_camera))
            self._offset = float(np.mean(self._offset_samples))
            if len(self._offset_samples) >= self.params.auto_calibrate_frames:
                self._offset_fixed = True

    def _confidence(self, face: FaceBox, measurement: MouthMeasurement) -> float:
        detection = min(1.0, face.neighbours / max(1, self.params.confident_neighbours))
        if measurement.method is MouthMethod.DEPTH:
            factor = 1.0 if measurement.verified else self.params.unverified_depth_confidence
        elif measurement.calibrated:
            factor = self.params.plane_confidence
        else:
            factor = self.params.uncalibrated_plane_confidence
        return detection * factor
