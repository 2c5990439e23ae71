"""Calibration scenes with their ground truth: the feeding paper's ball, the wrist camera's hand-eye,
the speech paper's three points.

A scene is its own DIRECT PyBullet client (not the sim engine's): the Panda of sim/assets.py with its
spoon frame and wrist camera, the table, an orange ball fixed to the hand (kinematically: it is put
where the hand holds it after each pose) and an ArUco board lying on the table. The arm is put at
each calibration pose exactly (no physics: calibration is about geometry), the cameras are rendered
with sim/cameras.py, and the depth gets a depth camera's noise and 1 mm steps. What the calibration
sees: the frames and the arm's joint angles. What only the scene knows: the scene camera's pose in
the base frame and the wrist camera's pose in the tool frame.

``create_rig`` is what `feedd calibrate` finds by entry point (feedd.calibration_rigs: pybullet).
"""

from __future__ import annotations

import math
import tempfile
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pybullet as pb

from feedd.drivers.protocol import FloatArray, Frame
from feedd.motion.rotations import rpy_matrix
from feedd.vision.calibration import (
    CalibrationError,
    CalibrationRun,
    CameraExtrinsics,
    Mount,
    TargetBoard,
    ball_calibration,
    ball_in_base,
    ball_points,
    board_pose_in_camera,
    fit_sphere_ransac,
    hand_eye_calibration,
    pose_error,
    three_point_calibration,
)
from sim import world
from sim.assets import robot_urdf
from sim.cameras import CameraSpec, render
from sim.furniture import create_table, textured_quad
from sim.ik import UnreachablePose, solve_pose
from sim.kinematics import FINGER_MAX_OPENING, describe_arm, link_pose, shared_kinematics

BALL_RADIUS_M = 0.025
BALL_IN_TOOL = np.array([0.0, 0.0, 0.0])  # the ball is held where the spoon's bowl would be
BALL_RGBA = (1.0, 0.45, 0.05, 1.0)  # orange, as in the paper
BOARD = TargetBoard(columns=3, rows=3, marker_m=0.04, gap_m=0.01)
BOARD_CENTRE = np.array([0.52, 0.0, world.TABLE_TOP_Z + 0.001])
# A D435 at half a metre: about 1.5 mm of depth noise (it grows with the square of the distance),
# a few flying pixels at the ball's rim, and 1 mm steps (z16 in millimetres).
DEPTH_NOISE_AT_HALF_METRE_M = 0.0015
FLYING_PIXEL_SHARE = 0.03
SCENE_SPEC = CameraSpec("scene", 320, 240, 45.0, near=0.05, far=3.0, with_depth=True)
# The sim's spoon camera is 160x120, enough for the spoon check; a wrist camera calibrated on a board
# is a 640x480 one (at 320x240 the markers' corners gave 2 mm and 0.4 degrees on the design seeds 0-4,
# at 640x480 0.9 mm and 0.1 degrees).
WRIST_SPEC = CameraSpec("spoon", 640, 480, 60.0, near=0.01, far=1.5, with_depth=False)


@dataclass(frozen=True)
class BallView:
    q: FloatArray
    frame: Frame


class CalibrationScene:
    def __init__(self, seed: int, ball_on_hand: bool = True) -> None:
        self.ball_on_hand = ball_on_hand
        self.rng = np.random.default_rng(seed)
        self.kinematics = shared_kinematics()
        self.client = pb.connect(pb.DIRECT)
        self.body = pb.loadURDF(
            str(robot_urdf()), basePosition=[0, 0, 0], useFixedBase=True, physicsClientId=self.client
        )
        self.layout = describe_arm(self.client, self.body)
        for joint in self.layout.finger_joints:
            pb.resetJointState(self.body, joint, FINGER_MAX_OPENING, physicsClientId=self.client)
        create_table(self.client)
        vertices, indices = _icosphere(BALL_RADIUS_M, 3)
        visual = pb.createVisualShape(
            pb.GEOM_MESH,
            vertices=vertices.tolist(),
            indices=indices,
            normals=(vertices / BALL_RADIUS_M).tolist(),
            rgbaColor=BALL_RGBA,
            physicsClientId=self.client,
        )
        self.ball = pb.createMultiBody(0, -1, visual, useMaximalCoordinates=True, physicsClientId=self.client)
        self._folder = tempfile.TemporaryDirectory(prefix="feedd-calibration-")
        self.board = self._create_board()
        self.scene_camera_pose = world.look_at_pose(world.SCENE_CAMERA_EYE, world.SCENE_CAMERA_TARGET)
        self.set_joints(world.IK_SEED)
        # The truth of the wrist camera: fixed to the hand, read from the scene once.
        self.wrist_in_tool = np.linalg.inv(self.tool_pose()) @ self.wrist_camera_pose()

    def _create_board(self) -> int:
        pixels, margin = 600, 30
        image = BOARD.image(pixels, margin)
        path = Path(self._folder.name) / "board.png"
        cv2.imwrite(str(path), image)
        # The image's margin is white paper around the board: the quad is the whole image.
        side = (BOARD.width_m) * pixels / (pixels - 2 * margin)
        half = side / 2
        # Board frame (OpenCV's): origin at the image's first marker corner, x right, y down the image.
        # Laid on the table with image right = base -y and image down = base -x (read from the arm).
        vertices = [[half, half, 0.0], [half, -half, 0.0], [-half, -half, 0.0], [-half, half, 0.0]]
        return textured_quad(self.client, vertices, [0.0, 0.0, 1.0], path, tuple(BOARD_CENTRE))

    # ------------------------------------------------------------------------------ the arm

    def set_joints(self, q: FloatArray) -> None:
        for joint, angle in zip(self.layout.arm_joints, q, strict=True):
            pb.resetJointState(self.body, joint, float(angle), physicsClientId=self.client)
        # The ball is taken off the hand for the hand-eye calibration: it would fill the wrist camera.
        on_hand = ball_in_base(self.tool_pose(), BALL_IN_TOOL)
        ball = on_hand if self.ball_on_hand else np.array([0.0, 0.0, -5.0])
        pb.resetBasePositionAndOrientation(
            self.ball, ball.tolist(), [0, 0, 0, 1], physicsClientId=self.client
        )

    def tool_pose(self) -> FloatArray:
        return link_pose(self.client, self.body, self.layout.tool_link)

    def wrist_camera_pose(self) -> FloatArray:
        return link_pose(self.client, self.body, self.layout.spoon_camera_link)

    def reach(self, tool_target: FloatArray, seed: FloatArray | None = None) -> FloatArray | None:
        try:
            return solve_pose(self.kinematics, tool_target, world.IK_SEED if seed is None else seed)
        except UnreachablePose:
            return None

    # -------------------------------------------------------------------------- the cameras

    def scene_frame(self, sequence: int) -> Frame:
        frame = render(self.client, SCENE_SPEC, self.scene_camera_pose, float(sequence), sequence)
        assert frame.depth is not None
        depth = frame.depth.astype(np.float64)
        seen = depth > 0
        sigma = DEPTH_NOISE_AT_HALF_METRE_M * (depth / 0.5) ** 2
        noisy = depth + self.rng.normal(size=depth.shape) * sigma
        flying = seen & (self.rng.random(depth.shape) < FLYING_PIXEL_SHARE)
        noisy[flying] += self.rng.uniform(0.01, 0.15, size=int(flying.sum()))
        noisy = np.where(seen, np.round(noisy, 3), 0.0)
        return Frame(
            frame.rgb, noisy.astype(np.float32), frame.stamp, frame.intrinsics, frame.camera_pose, sequence
        )

    def wrist_frame(self, sequence: int) -> Frame:
        return render(self.client, WRIST_SPEC, self.wrist_camera_pose(), float(sequence), sequence)

    # ------------------------------------------------------------------------- the poses

    def ball_poses(self, count: int, near: FloatArray | None = None) -> list[FloatArray]:
        """Arm poses that show the ball to the scene camera: ball centres drawn in the camera's view,
        0.35-0.6 m away, the hand level with a random heading; IK from ``near`` (default: the sim's
        seed) keeps them in that arm configuration's branch."""
        poses: list[FloatArray] = []
        camera = self.scene_camera_pose
        intrinsics = SCENE_SPEC.intrinsics
        for _ in range(count * 20):
            if len(poses) == count:
                break
            u = self.rng.uniform(0.2, 0.8) * intrinsics.width
            v = self.rng.uniform(0.2, 0.8) * intrinsics.height
            z = self.rng.uniform(0.35, 0.6)
            ray = np.array([(u - intrinsics.cx) / intrinsics.fx, (v - intrinsics.cy) / intrinsics.fy, 1.0])
            centre = camera[:3, :3] @ (ray * z) + camera[:3, 3]
            if centre[2] < world.TABLE_TOP_Z + 0.08:
                continue
            yaw = self.rng.uniform(-0.8, 0.8)
            target = np.eye(4)
            target[:3, :3] = np.array(
                [[math.cos(yaw), -math.sin(yaw), 0.0], [math.sin(yaw), math.cos(yaw), 0.0], [0.0, 0.0, 1.0]]
            )
            target[:3, 3] = centre - target[:3, :3] @ BALL_IN_TOOL
            q = self.reach(target, near)
            if q is not None:
                poses.append(q)
        if len(poses) < count:
            raise CalibrationError(f"only {len(poses)} of {count} ball poses are reachable in view")
        return poses

    def board_poses(self, count: int) -> list[FloatArray]:
        """Arm poses from which the wrist camera sees the board: the hand 10-17 cm above it, tilted by
        up to 15 degrees and turned by up to 30, placed so the camera's axis meets the board's centre."""
        poses: list[FloatArray] = []
        for _ in range(count * 20):
            if len(poses) == count:
                break
            yaw = self.rng.uniform(-0.5, 0.5)
            roll, pitch = self.rng.uniform(-0.26, 0.26, size=2)
            rotation = rpy_matrix(roll, pitch, yaw)
            height = self.rng.uniform(0.10, 0.17)
            target = np.eye(4)
            target[:3, :3] = rotation
            target[:3, 3] = [0.0, 0.0, BOARD_CENTRE[2] + height]
            camera = target @ self.wrist_in_tool
            direction = camera[:3, 2]
            if direction[2] > -0.2:
                continue
            hit = camera[:3, 3] - camera[:3, 3][2] / direction[2] * direction
            target[:2, 3] = BOARD_CENTRE[:2] - hit[:2] + self.rng.uniform(-0.01, 0.01, size=2)
            q = self.reach(target)
            if q is not None:
                poses.append(q)
        if len(poses) < count:
            raise CalibrationError(f"only {len(poses)} of {count} board poses are reachable")
        return poses

    def close(self) -> None:
        if pb.isConnected(self.client):
            pb.disconnect(self.client)
        self._folder.cleanup()


def _icosphere(radius: float, subdivisions: int) -> tuple[FloatArray, list[int]]:
    """A finely faceted sphere: PyBullet's GEOM_SPHERE renders as a dozen facets, whose flat faces sit
    up to a millimetre inside the sphere a fit assumes."""
    t = (1 + math.sqrt(5)) / 2
    points = [[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0], [0, -1, t], [0, 1, t]]
    points += [[0, -1, -t], [0, 1, -t], [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]]
    faces = [(0, 11, 5), (0, 5, 1), (0, 1, 7), (0, 7, 10), (0, 10, 11), (1, 5, 9), (5, 11, 4)]
    faces += [(11, 10, 2), (10, 7, 6), (7, 1, 8), (3, 9, 4), (3, 4, 2), (3, 2, 6), (3, 6, 8)]
    faces += [(3, 8, 9), (4, 9, 5), (2, 4, 11), (6, 2, 10), (8, 6, 7), (9, 8, 1)]
    vertices = [np.array(p, dtype=float) / np.linalg.norm(p) for p in points]
    middle: dict[tuple[int, int], int] = {}

    def between(a: int, b: int) -> int:
        key = (min(a, b), max(a, b))
        if key not in middle:
            point = vertices[a] + vertices[b]
            vertices.append(point / np.linalg.norm(point))
            middle[key] = len(vertices) - 1
        return middle[key]

    for _ in range(subdivisions):
        middle.clear()
        finer = []
        for a, b, c in faces:
            ab, bc, ca = between(a, b), between(b, c), between(c, a)
            finer += [(a, ab, ca), (b, bc, ab), (c, ca, bc), (ab, bc, ca)]
        faces = finer
    return radius * np.array(vertices), [i for face in faces for i in face]


# ------------------------------------------------------------------------------- the procedures


def _ball_centres(
    scene: CalibrationScene, poses: list[FloatArray]
) -> tuple[list[FloatArray], list[FloatArray]]:
    """The ball's fitted centre in the camera and its centre from the kinematics, pose by pose;
    a pose whose ball is too hidden is left out."""
    seen, known = [], []
    for k, q in enumerate(poses):
        scene.set_joints(q)
        frame = scene.scene_frame(k + 1)
        try:
            fit = fit_sphere_ransac(ball_points(frame), BALL_RADIUS_M, scene.rng)
        except CalibrationError:
            continue
        seen.append(fit.centre)
        known.append(ball_in_base(scene.kinematics.tool_pose(q), BALL_IN_TOOL))
    return seen, known


def run_ball(seed: int, poses: int = 10) -> CalibrationRun:
    scene = CalibrationScene(seed)
    try:
        seen, known = _ball_centres(scene, scene.ball_poses(poses))
        fit = ball_calibration(seen, known)
        truth = pose_error(fit.base_from_camera, scene.scene_camera_pose)
    finally:
        scene.close()
    extrinsics = CameraExtrinsics(Mount.TABLE, fit.base_from_camera, "ball", fit.rms, len(seen))
    return CalibrationRun("scene", extrinsics, truth, f"{len(seen)} of {poses} poses saw the ball")


def run_three_point(seed: int) -> CalibrationRun:
    """The speech paper's three points, marked by the ball: three arm positions far apart."""
    scene = CalibrationScene(seed)
    try:
        for _ in range(10):
            poses = scene.ball_poses(3)
            seen, known = _ball_centres(scene, poses)
            if len(seen) == 3:
                try:
                    fit = three_point_calibration(seen, known)
                    break
                except CalibrationError:
                    continue  # the three happened to be nearly on a line: draw three others
        else:
            raise CalibrationError("no three well-spread points in view in ten draws")
        truth = pose_error(fit.base_from_camera, scene.scene_camera_pose)
    finally:
        scene.close()
    extrinsics = CameraExtrinsics(Mount.TABLE, fit.base_from_camera, "three-point", fit.rms, 3)
    return CalibrationRun(
        "scene", extrinsics, truth, f"three points {fit.spread * 1000:.0f} mm apart at least"
    )


def run_hand_eye(seed: int, poses: int = 10) -> CalibrationRun:
    scene = CalibrationScene(seed, ball_on_hand=False)
    try:
        tools, targets = [], []
        for k, q in enumerate(scene.board_poses(poses)):
            scene.set_joints(q)
            try:
                targets.append(
                    board_pose_in_camera(scene.wrist_frame(k + 1).rgb, WRIST_SPEC.intrinsics, BOARD)
                )
            except CalibrationError:
                continue
            tools.append(scene.kinematics.tool_pose(q))
        fit = hand_eye_calibration(tools, targets)
        truth = pose_error(fit.tool_from_camera, scene.wrist_in_tool)
    finally:
        scene.close()
    extrinsics = CameraExtrinsics(Mount.WRIST, fit.tool_from_camera, "hand-eye", fit.rms, len(tools))
    return CalibrationRun("spoon", extrinsics, truth, f"{len(tools)} of {poses} poses saw the board")


def create_rig(method: str, poses: int, seed: int) -> CalibrationRun:
    """`feedd calibrate METHOD` on the sim: the scene for ``seed``, run and measured against its truth."""
    if method == "ball":
        return run_ball(seed, poses)
    if method == "hand-eye":
        return run_hand_eye(seed, poses)
    if method == "three-point":
        return run_three_point(seed)
    raise CalibrationError(f"no calibration called {method!r} (ball, hand-eye, three-point)")
