"""The sim's tools: their frames on the hand, the spoon as a body of its own, its holder, and the grasp.

Frames (``DriverInfo.tools``), each a fixed offset from the kinematic model's tool frame (the spoon
frame, sim/spoon.py) and given here in the Panda hand frame (z along the fingers, y their travel):

- SPOON: the spoon frame itself.
- GRASP: between the fingertip pads (the URDF's ``panda_grasptarget``, 10.5 cm down the hand's
  axis), oriented as the spoon frame: z up when the hand points down (a top grasp, carried upright).
- CUP_RIM: the near point of the rim of the cup held from the side at mid-height, its axis through
  the grasp point along the hand's -x: the rim point on the far side from the palm (where the lips
  touch), z up the cup's axis, x from the cup's axis toward that point. The cup's size is ``CUP_*``
  below: the one place the drink code and sim/cup.py take it from.

The grasp model (``Grasp``, physics process only): fingers that stop with both fingertips touching the
same movable body attach it to the hand with a fixed constraint; opening them detaches it. Tools
registered with a keyed grasp (the spoon's grip tab) snap to their nominal grasp when caught within a
few millimetres of it, as a tool changer's pins do; a released tool within reach of its dock (the
spoon holder) is pinned there in the same way.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pybullet as pb

from feedd.drivers.protocol import FloatArray, ToolFrame, ToolName
from feedd.motion.rotations import pose_from_rotation, yaw_matrix
from sim.spoon import HAND_TO_TOOL_POSITION, HAND_TO_TOOL_ROTATION, SPOON_BOXES, SPOON_MASS, SPOON_RGBA

# --- the cup (shared with sim/cup.py and the drink flow) -------------------------------------------
CUP_OUTER_RADIUS = 0.038  # m
CUP_HEIGHT = 0.10  # m
CUP_GRASP_HEIGHT = CUP_HEIGHT / 2  # the fingers hold it at mid-height, from the side
CUP_GRASP_WIDTH = 2 * CUP_OUTER_RADIUS

GRASP_DEPTH = 0.105  # m down the hand's axis: the middle of the fingertip pads

# --- the spoon holder: a stand on the table at the robot's left, out of every camera's working view --
# The spoon frame's pose when the spoon sits in it: level, bowl pointing +y (as at the spoon check),
# 5 cm over the table, on a platform under the bowl; the hand comes down on the grip tab 15.5 cm behind
# it. 19 cm to the side of the spoon camera's view at its calibration pose (0.35, 0.30, 0.10, looking
# +y: about 50 degrees off its axis, the half-width of its view is 37), far from the bowl (0.45, -0.2),
# the person (x > 0.7), the cup (sim/cup.py) and the workspace camera's objects at y < -0.3.
HOLDER_POSITION = np.array([0.16, 0.36, 0.05])
HOLDER_YAW = math.pi / 2
HOLDER_RGBA = (0.35, 0.35, 0.38, 1.0)
_HOLDER_PLATFORM_HALF = (0.025, 0.022, 0.004)  # under the bowl; its top 2.5 mm below the bowl's floor

# Within this distance of a keyed grasp (or of the dock), the pins take the tool to the nominal pose.
_PIN_REACH_M = 0.008
_PIN_REACH_RAD = math.radians(8.0)
_GRASP_MAX_FORCE = 500.0  # N: the constraint that holds a grasped body (generous: never slips)
_GRASP_ERP = 0.8  # how much of the constraint's error each substep corrects (stiff: no wobble)


HAND_TO_TOOL = pose_from_rotation(HAND_TO_TOOL_POSITION, HAND_TO_TOOL_ROTATION)
HAND_TO_GRASP = pose_from_rotation((0.0, 0.0, GRASP_DEPTH), HAND_TO_TOOL_ROTATION)
# The cup in its side grasp: axis up = hand -x, x toward the lips = hand +z, y = z x x = hand +y.
_HAND_TO_CUP_ROTATION = np.column_stack([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])
# The cup's base frame (the centre of its bottom, z up its axis: sim/cup.py) in the hand frame.
HAND_TO_CUP_BASE = pose_from_rotation((CUP_GRASP_HEIGHT, 0.0, GRASP_DEPTH), _HAND_TO_CUP_ROTATION)
# The rim point on the lips' side: up the axis by the height, out by the radius (in the cup's frame).
HAND_TO_CUP_RIM = HAND_TO_CUP_BASE @ pose_from_rotation((CUP_OUTER_RADIUS, 0.0, CUP_HEIGHT), np.eye(3))


def tool_frames() -> dict[ToolName, ToolFrame]:
    """The sim's tools, each as its offset in the spoon frame (``DriverInfo.tools``)."""
    to_spoon = np.linalg.inv(HAND_TO_TOOL)
    return {
        ToolName.SPOON: ToolFrame(ToolName.SPOON, np.eye(4)),
        ToolName.GRASP: ToolFrame(ToolName.GRASP, to_spoon @ HAND_TO_GRASP),
        ToolName.CUP_RIM: ToolFrame(ToolName.CUP_RIM, to_spoon @ HAND_TO_CUP_RIM),
    }


def spoon_holder_pose() -> FloatArray:
    """The spoon frame's pose (base frame) when the spoon sits in its holder (``DriverInfo.spoon_holder``)."""
    return pose_from_rotation(HOLDER_POSITION, yaw_matrix(HOLDER_YAW))


# --- bodies ------------------------------------------------------------------------------------------


def _quaternion(rotation: FloatArray) -> list[float]:
    m = np.asarray(rotation, dtype=float)
    # Shepperd's method, robust for every rotation.
    trace = m[0, 0] + m[1, 1] + m[2, 2]
    if trace > 0:
        s = 2.0 * math.sqrt(trace + 1.0)
        q = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s]
    else:
        i = int(np.argmax([m[0, 0], m[1, 1], m[2, 2]]))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * math.sqrt(1.0 + m[i, i] - m[j, j] - m[k, k])
        q = [0.0, 0.0, 0.0, (m[k, j] - m[j, k]) / s]
        q[i] = 0.25 * s
        q[j] = (m[j, i] + m[i, j]) / s
        q[k] = (m[k, i] + m[i, k]) / s
    return q


def body_pose(client: int, body: int) -> FloatArray:
    position, orientation = pb.getBasePositionAndOrientation(body, physicsClientId=client)
    return pose_from_rotation(position, np.reshape(pb.getMatrixFromQuaternion(orientation), (3, 3)))


def _compound(
    client: int,
    boxes: list[tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...]]],
    rgba: tuple[float, ...],
) -> tuple[int, int]:
    """One collision and one visual shape of boxes (half extents, position, rpy) in a body's frame."""
    halves = [list(h) for h, _, _ in boxes]
    positions = [list(p) for _, p, _ in boxes]
    orientations = [list(pb.getQuaternionFromEuler(r)) for _, _, r in boxes]
    collision = pb.createCollisionShapeArray(
        [pb.GEOM_BOX] * len(boxes),
        halfExtents=halves,
        collisionFramePositions=positions,
        collisionFrameOrientations=orientations,
        physicsClientId=client,
    )
    visual = pb.createVisualShapeArray(
        [pb.GEOM_BOX] * len(boxes),
        halfExtents=halves,
        rgbaColors=[list(rgba)] * len(boxes),
        visualFramePositions=positions,
        visualFrameOrientations=orientations,
        physicsClientId=client,
    )
    return collision, visual


def create_spoon(client: int, pose: FloatArray) -> int:
    """The spoon as a body of its own, its base frame the spoon frame, at ``pose`` in the world."""
    collision, visual = _compound(
        client, [(b.half_extents, b.position, b.rpy) for b in SPOON_BOXES], SPOON_RGBA
    )
    body = pb.createMultiBody(
        baseMass=SPOON_MASS,
        baseCollisionShapeIndex=collision,
        baseVisualShapeIndex=visual,
        basePosition=pose[:3, 3].tolist(),
        baseOrientation=_quaternion(pose[:3, :3]),
        baseInertialFramePosition=[0.0, 0.0, 0.0],
        physicsClientId=client,
    )
    pb.changeDynamics(body, -1, localInertiaDiagonal=[2e-5, 2e-5, 2e-5], physicsClientId=client)
    return body


def create_spoon_holder(client: int) -> int:
    """A static stand: a platform under the spoon's bowl on a post, at ``spoon_holder_pose()``."""
    holder = spoon_holder_pose()
    half = _HOLDER_PLATFORM_HALF
    top = holder[2, 3] - 0.0025
    post_half = (0.008, 0.008, (top - 2 * half[2]) / 2)
    flat = (0.0, 0.0, 0.0)
    collision, visual = _compound(
        client,
        [(half, (0.0, 0.0, top - half[2]), flat), (post_half, (0.0, 0.0, post_half[2]), flat)],
        HOLDER_RGBA,
    )
    return pb.createMultiBody(
        0,
        collision,
        visual,
        basePosition=[float(holder[0, 3]), float(holder[1, 3]), 0.0],
        baseOrientation=_quaternion(holder[:3, :3]),
        physicsClientId=client,
    )


# --- the grasp model ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class KeyedTool:
    """A tool with a known grasp: its name, its pose in the hand when held, and its dock (if any)."""

    name: ToolName
    in_hand: FloatArray  # body pose in the hand's frame (URDF link frame) when held
    dock: FloatArray | None = None  # body pose in the world when it sits in its dock
    # The arm's links but the fingers never touch it (the spoon: its handle runs along the hand).
    arm_passes_through: bool = False


def _within(a: FloatArray, b: FloatArray) -> bool:
    distance = float(np.linalg.norm(a[:3, 3] - b[:3, 3]))
    cos = (np.trace(a[:3, :3].T @ b[:3, :3]) - 1.0) / 2.0
    angle = math.acos(max(-1.0, min(1.0, cos)))
    return distance <= _PIN_REACH_M and angle <= _PIN_REACH_RAD


class Grasp:
    """What the hand holds, and the constraints that hold it. Physics thread only."""

    def __init__(self, client: int, arm: int, hand_link: int, finger_links: tuple[int, ...]) -> None:
        self._client = client
        self._arm = arm
        self._hand = hand_link
        self._fingers = finger_links
        self.keyed: dict[int, KeyedTool] = {}
        self.held: int | None = None
        self._hold: int | None = None  # constraint id
        self._docked: dict[int, int] = {}  # body -> its dock constraint
        # The caught pose of the last grasp: relative to a keyed tool's nominal grasp (before the pins
        # took it there), else in the hand. For tests and the report of the re-grasp error.
        self.last_grasp_error = np.eye(4)

    def register(self, body: int, tool: KeyedTool) -> None:
        """A tool with a keyed grasp (and optionally a dock). The cup: ``KeyedTool(ToolName.CUP_RIM,
        HAND_TO_CUP_BASE)``, and a grasp that catches it in that grasp reports it held as CUP_RIM."""
        self.keyed[body] = tool
        if tool.arm_passes_through:
            links = range(-1, pb.getNumJoints(self._arm, physicsClientId=self._client))
            self._collide(body, [link for link in links if link not in self._fingers], False)

    def _collide(self, body: int, links: list[int] | tuple[int, ...], enabled: bool) -> None:
        for link in links:
            pb.setCollisionFilterPair(self._arm, body, link, -1, int(enabled), physicsClientId=self._client)

    def restore_fingers(self, body: int) -> None:
        """The fingers, now open, collide with a released body again (they may close on it anew)."""
        self._collide(body, self._fingers, True)
        keyed = self.keyed.get(body)
        if keyed is None or not keyed.arm_passes_through:
            self._collide(body, (self._hand,), True)

    def hand_pose(self) -> FloatArray:
        """The hand's URDF frame in the world, from its centre-of-mass frame (double precision)."""
        state = pb.getLinkState(
            self._arm, self._hand, computeForwardKinematics=True, physicsClientId=self._client
        )
        com = pose_from_rotation(state[0], np.reshape(pb.getMatrixFromQuaternion(state[1]), (3, 3)))
        inertial = pose_from_rotation(state[2], np.reshape(pb.getMatrixFromQuaternion(state[3]), (3, 3)))
        result: FloatArray = com @ np.linalg.inv(inertial)
        return result

    def touched_by_both(self) -> int | None:
        """A movable body that both fingertips touch now (after a physics step), else None."""
        touched: list[set[int]] = []
        for finger in self._fingers:
            contacts = pb.getContactPoints(bodyA=self._arm, linkIndexA=finger, physicsClientId=self._client)
            touched.append({c[2] for c in contacts if c[2] != self._arm})
        common = set.intersection(*touched) if touched else set()
        movable = [
            b for b in sorted(common) if pb.getDynamicsInfo(b, -1, physicsClientId=self._client)[0] > 0
        ]
        return movable[0] if movable else None

    def _hold_in_hand(self, body: int, in_hand: FloatArray) -> int:
        """A fixed constraint holding ``body`` (its base frame) at ``in_hand`` in the hand's URDF frame."""
        state = pb.getLinkState(self._arm, self._hand, physicsClientId=self._client)
        # Constraint frames are given in the parent's centre-of-mass frame.
        inertial = pose_from_rotation(state[2], np.reshape(pb.getMatrixFromQuaternion(state[3]), (3, 3)))
        in_com = np.linalg.inv(inertial) @ in_hand
        return self._fixed(
            (self._arm, self._hand, body, -1),
            parent_frame=in_com,
            child_frame=np.eye(4),
        )

    def _fixed(
        self, bodies: tuple[int, int, int, int], parent_frame: FloatArray, child_frame: FloatArray
    ) -> int:
        constraint = pb.createConstraint(
            *bodies,
            pb.JOINT_FIXED,
            [0.0, 0.0, 0.0],
            parentFramePosition=parent_frame[:3, 3].tolist(),
            childFramePosition=child_frame[:3, 3].tolist(),
            parentFrameOrientation=_quaternion(parent_frame[:3, :3]),
            childFrameOrientation=_quaternion(child_frame[:3, :3]),
            physicsClientId=self._client,
        )
        pb.changeConstraint(
            constraint, maxForce=_GRASP_MAX_FORCE, erp=_GRASP_ERP, physicsClientId=self._client
        )
        return constraint

    def attach(self, body: int) -> ToolName | None:
        """Hold ``body`` where it is in the hand (a keyed tool near its grasp: at its nominal grasp).
        Returns the tool it is when it is a keyed tool in its grasp."""
        if self.held is not None and self.held != body:
            previous = self.detach()
            if previous is not None:
                self.restore_fingers(previous)
        elif self._hold is not None:
            pb.removeConstraint(self._hold, physicsClientId=self._client)
        if body in self._docked:
            pb.removeConstraint(self._docked.pop(body), physicsClientId=self._client)
        in_hand = np.linalg.inv(self.hand_pose()) @ body_pose(self._client, body)
        keyed = self.keyed.get(body)
        pinned = keyed is not None and _within(in_hand, keyed.in_hand)
        self.last_grasp_error = in_hand if keyed is None else np.linalg.inv(keyed.in_hand) @ in_hand
        self._hold = self._hold_in_hand(body, keyed.in_hand if keyed is not None and pinned else in_hand)
        self.held = body
        # Held, the body is the hand's: the fingers rest on it instead of fighting the constraint (the
        # fingers' soft contacts let a squeeze sink into a small part), and the palm does not push it.
        self._collide(body, (*self._fingers, self._hand), False)
        return keyed.name if keyed is not None and pinned else None

    def detach(self) -> int | None:
        """Let go of what the hand holds (returned); a keyed tool released near its dock is pinned there.
        The fingers collide with it again once they are open (``restore_fingers``)."""
        if self._hold is not None:
            pb.removeConstraint(self._hold, physicsClientId=self._client)
        body, self._hold, self.held = self.held, None, None
        if body is None:
            return None
        keyed = self.keyed.get(body)
        if (
            keyed is not None
            and keyed.dock is not None
            and _within(body_pose(self._client, body), keyed.dock)
        ):
            self._docked[body] = self._fixed(
                (body, -1, -1, -1), parent_frame=np.eye(4), child_frame=keyed.dock
            )
        return body

    def docked(self, body: int) -> bool:
        return body in self._docked

    def place_in_hand(self, body: int) -> ToolName | None:
        """Start with a keyed tool held in its nominal grasp (the spoon at home)."""
        pose = self.hand_pose() @ self.keyed[body].in_hand
        pb.resetBasePositionAndOrientation(
            body, pose[:3, 3].tolist(), _quaternion(pose[:3, :3]), physicsClientId=self._client
        )
        return self.attach(body)
