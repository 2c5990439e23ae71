"""The feeding paper's head tracker: a head model registered to each new depth frame, the mouth a point
on it (Eq. 1-2), so the mouth is known while a spoon or a cup covers it.

Each frame registers the model from the previous frame's pose, on the scene's depth points around it
(``scene_cloud``); a registration that does not converge starts again from the face landmarks of this
frame (the paper's Eq. 2 initial translation, R = I), and when that fails too the frame has no mouth and
the previous pose is kept for the next one. ICP and Discriminative Optimization plug in as a
``Register``: ``icp_register`` with a model of the person's own head, built from one unoccluded frame
(``HeadTracker.from_frame``), or ``do_registrar`` with the model its maps were learned on.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from feedd.drivers.protocol import FloatArray, Frame
from feedd.errors import BadInput
from feedd.vision.face import FaceDetectionParams, detect_faces
from feedd.vision.geometry import camera_to_base
from feedd.vision.head_model import HeadModel, HeadModelParams, build_head_model, face_landmarks, scene_cloud
from feedd.vision.head_registration import (
    DoMaps,
    IcpParams,
    Registration,
    do_register,
    icp,
    landmark_translation,
)

# (model, scene points, start rotation, start translation) -> the registration
Register = Callable[[HeadModel, FloatArray, FloatArray, FloatArray], Registration]
Pose = tuple[FloatArray, FloatArray]  # (R, t): p_camera = R @ p_model + t

SCENE_MARGIN = 0.05  # m beyond the model's radius: the head moves between frames


def scene_stride(width: int) -> int:
    """Every n-th pixel of the scene crop: about 4 mm on a face at arm's length at any frame width
    (2 at 320 px, 4 at 640), under the 8 mm scene voxel."""
    return max(1, round(2 * width / 320))


def head_scene(model: HeadModel, frame: Frame, centre: FloatArray) -> FloatArray:
    """The frame's depth points within the head's reach of ``centre`` (optical frame: where the head is
    thought to be), at ``scene_stride``. BadInput without depth or with the sphere behind the camera."""
    if frame.depth is None:
        raise BadInput("registering the head needs a depth frame")
    return scene_cloud(
        frame.depth,
        frame.intrinsics,
        centre,
        model.radius + SCENE_MARGIN,
        scene_stride(frame.intrinsics.width),
    )


def icp_register(params: IcpParams | None = None) -> Register:
    def register(model: HeadModel, scene: FloatArray, r: FloatArray, t: FloatArray) -> Registration:
        return icp(model.points, scene, r, t, params)

    return register


def do_registrar(maps: DoMaps) -> Register:
    """DO with ``maps`` (its own model: the ``model`` argument must be ``maps.model``)."""
    feature = maps.feature()  # holds the model's search tree: built once, not per frame

    def register(model: HeadModel, scene: FloatArray, r: FloatArray, t: FloatArray) -> Registration:
        if model is not maps.model:  # a programming error, not bad input: no frame can fix it
            raise ValueError("DO's maps register only the model they were learned on")
        return do_register(maps, scene, r, t, feature=feature)

    return register


@dataclass(frozen=True, eq=False)
class HeadFix:
    """The registered head in one frame."""

    mouth: FloatArray  # (3,) base frame, m
    pose: Pose
    registration: Registration
    restarted: bool  # from this frame's landmarks, not from the previous pose


class HeadTracker:
    """One person's head, frame to frame. Not thread-safe: one caller feeds it frames in order."""

    def __init__(
        self,
        model: HeadModel,
        register: Register,
        pose: Pose | None = None,
        face_params: FaceDetectionParams | None = None,
    ) -> None:
        self.model = model
        self._register = register
        self.pose = pose  # None: the next frame starts from its landmarks
        self._face_params = face_params
        # Frames after the first whose start pose did not converge (or there was none): a restart from
        # the landmarks was tried, found or not.
        self.restarts = 0
        self._updates = 0

    @classmethod
    def from_frame(
        cls,
        frame: Frame,
        register: Register | None = None,
        params: HeadModelParams | None = None,
        face_params: FaceDetectionParams | None = None,
    ) -> HeadTracker:
        """A tracker of the person's own head, modelled from this (unoccluded) frame, posed where it is
        in it. Raises BadInput when the frame has no depth, no face, or too little of the head."""
        if frame.depth is None:
            raise BadInput("a head model needs a depth frame")
        faces = detect_faces(frame.rgb, face_params)
        if not faces:
            raise BadInput("no face in the frame to model the head from")
        model = build_head_model(frame.depth, frame.intrinsics, faces[0], params)
        return cls(model, register or icp_register(), (np.eye(3), model.centroid.copy()), face_params)

    def update(self, frame: Frame) -> HeadFix | None:
        """Register the head in ``frame``; None when neither the previous pose nor this frame's landmarks
        give a converged registration (the pose is then kept for the next frame)."""
        if frame.depth is None:
            return None
        self._updates += 1
        registered = self._from(frame, self.pose) if self.pose is not None else None
        restarted = False
        if registered is None or not registered.converged:
            self.restarts += self.pose is not None or self._updates > 1
            start = self._landmark_pose(frame)
            if start is not None:
                registered = self._from(frame, start)
                restarted = True
        if registered is None or not registered.converged:
            return None
        self.pose = (registered.rotation, registered.translation)
        mouth = camera_to_base(self.model.mouth_at(*self.pose), frame.camera_pose)
        return HeadFix(mouth, self.pose, registered, restarted)

    def _from(self, frame: Frame, start: Pose) -> Registration | None:
        try:
            return self._register(self.model, head_scene(self.model, frame, start[1]), *start)
        except BadInput:  # nothing of the head there (too few points), or a start behind the camera
            return None

    def _landmark_pose(self, frame: Frame) -> Pose | None:
        """The paper's Eq. 2 start: no rotation, the landmarks' mean on the model's. Needs the face's
        depth at the mouth too, so it fails while the mouth is covered."""
        assert frame.depth is not None
        faces = detect_faces(frame.rgb, self._face_params)
        if not faces:
            return None
        found = face_landmarks(frame.depth, frame.intrinsics, faces[0])
        if found is None:
            return None
        return np.eye(3), landmark_translation(self.model, found)
