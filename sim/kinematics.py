"""Kinematics of the Panda with its spoon frame, on a private kinematics-only PyBullet client.

The model loads the same URDF as the simulated world (sim/assets.py), so the tool pose it computes
is the world arm's to numerical precision. Calls are serialised by a lock: PyBullet clients are not
thread-safe, and a call holds the GIL for only microseconds.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np
import pybullet as pb

from feedd.drivers.protocol import FloatArray, JointLimits
from sim.assets import SPOON_CAMERA_LINK, TOOL_LINK, robot_urdf

ARM_JOINT_NAMES = tuple(f"panda_joint{i}" for i in range(1, 8))
FINGER_JOINT_NAMES = ("panda_finger_joint1", "panda_finger_joint2")
HAND_LINK = "panda_hand"
FINGER_MAX_OPENING = 0.04  # per finger, m
FINGER_MAX_SPEED = 0.2  # per finger, m/s (URDF limit)


@dataclass(frozen=True)
class ArmLayout:
    """Indices of the Panda's joints and links in a PyBullet body, and the arm's limits."""

    arm_joints: tuple[int, ...]
    finger_joints: tuple[int, ...]
    movable_joints: tuple[int, ...]  # every non-fixed joint, in PyBullet's order (9 on the Panda)
    tool_link: int
    spoon_camera_link: int
    hand_link: int
    finger_links: tuple[int, ...]  # the fingers' links (a joint's child link has the joint's index)
    limits: JointLimits
    max_effort: FloatArray  # N m

    def movable_positions(self, q: FloatArray, finger_opening: float) -> list[float]:
        """All movable joint positions for PyBullet calls that need them (Jacobian, IK)."""
        by_joint = dict(zip(self.arm_joints, q, strict=True))
        for joint in self.finger_joints:
            by_joint[joint] = finger_opening
        return [float(by_joint[j]) for j in self.movable_joints]


def describe_arm(client: int, body: int) -> ArmLayout:
    joints: dict[str, int] = {}
    links: dict[str, int] = {}
    movable: list[int] = []
    info_by_index = {}
    for index in range(pb.getNumJoints(body, physicsClientId=client)):
        info = pb.getJointInfo(body, index, physicsClientId=client)
        joints[info[1].decode()] = index
        links[info[12].decode()] = index
        info_by_index[index] = info
        if info[2] != pb.JOINT_FIXED:
            movable.append(index)
    arm = tuple(joints[name] for name in ARM_JOINT_NAMES)
    limits = JointLimits(
        lower=np.array([info_by_index[j][8] for j in arm]),
        upper=np.array([info_by_index[j][9] for j in arm]),
        max_velocity=np.array([info_by_index[j][11] for j in arm]),
    )
    return ArmLayout(
        arm_joints=arm,
        finger_joints=tuple(joints[name] for name in FINGER_JOINT_NAMES),
        movable_joints=tuple(movable),
        tool_link=links[TOOL_LINK],
        spoon_camera_link=links[SPOON_CAMERA_LINK],
        hand_link=links[HAND_LINK],
        finger_links=tuple(joints[name] for name in FINGER_JOINT_NAMES),
        limits=limits,
        max_effort=np.array([info_by_index[j][10] for j in arm]),
    )


def link_pose(client: int, body: int, link: int) -> FloatArray:
    """4x4 pose of a link in the world frame, for links whose inertial frame is their URDF frame.

    It reads the centre-of-mass pose: PyBullet returns that in double precision but the URDF link
    frame (worldLinkFramePosition) in single precision, too coarse for finite differences. The
    tool and camera links are built with an identity inertial frame so the two coincide.
    """
    state = pb.getLinkState(body, link, computeForwardKinematics=True, physicsClientId=client)
    pose = np.eye(4)
    pose[:3, :3] = np.reshape(pb.getMatrixFromQuaternion(state[1]), (3, 3))
    pose[:3, 3] = state[0]
    return pose


def _checked(q: FloatArray, dof: int) -> FloatArray:
    arr = np.asarray(q, dtype=float)
    if arr.shape != (dof,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"expected {dof} finite joint angles, got {arr!r}")
    return arr


class PandaKinematics:
    """KinematicModel of the Panda + spoon: tool pose and 6x7 geometric Jacobian of the tool point."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._client = pb.connect(pb.DIRECT)
        self._body = pb.loadURDF(str(robot_urdf()), useFixedBase=True, physicsClientId=self._client)
        self.layout = describe_arm(self._client, self._body)

    @property
    def dof(self) -> int:
        return len(self.layout.arm_joints)

    @property
    def limits(self) -> JointLimits:
        return self.layout.limits

    def _set(self, q: FloatArray) -> list[float]:
        positions = self.layout.movable_positions(q, FINGER_MAX_OPENING)
        for joint, angle in zip(self.layout.movable_joints, positions, strict=True):
            pb.resetJointState(self._body, joint, angle, physicsClientId=self._client)
        return positions

    def tool_pose(self, q: FloatArray) -> FloatArray:
        arr = _checked(q, self.dof)
        with self._lock:
            self._set(arr)
            return link_pose(self._client, self._body, self.layout.tool_link)

    def jacobian(self, q: FloatArray) -> FloatArray:
        arr = _checked(q, self.dof)
        with self._lock:
            positions = self._set(arr)
            zeros = [0.0] * len(positions)
            linear, angular = pb.calculateJacobian(
                self._body,
                self.layout.tool_link,
                [0.0, 0.0, 0.0],
                positions,
                zeros,
                zeros,
                physicsClientId=self._client,
            )
        columns = [self.layout.movable_joints.index(j) for j in self.layout.arm_joints]
        full = np.vstack([np.asarray(linear), np.asarray(angular)])
        return full[:, columns]

    def close(self) -> None:
        with self._lock:
            if pb.isConnected(self._client):
                pb.disconnect(self._client)


_shared: PandaKinematics | None = None
_shared_lock = threading.Lock()


def shared_kinematics() -> PandaKinematics:
    """One kinematics model per process: it is pure, so every driver and script can share it."""
    global _shared
    with _shared_lock:
        if _shared is None:
            _shared = PandaKinematics()
        return _shared
