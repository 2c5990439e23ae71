"""The person across the table: a head with a photographed face, scripted head motion, the bite.

The head does not collide (the spoon's bowl has to reach the mouth point on the face, and a rigid
collision would stop it 2 cm short), but it senses: its skull has a collision shape that touches
nothing and is queried for how deep the tool or arm is in it, read as a soft-tissue force. Head motions
are seeded so runs repeat.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import pybullet as pb

from feedd.drivers.protocol import FloatArray
from feedd.motion.rotations import matrix_to_quat
from sim import world
from sim.assets import FaceTexture, face_texture
from sim.furniture import textured_quad
from sim.settings import HeadMotionKind, MouthSettings

# Head frame: origin at the head's centre (the pivot of its turns), x = the face's normal, z up.
FACE_FORWARD = 0.09  # the face quad's plane, in front of the centre
FACE_CENTRE_HEIGHT = 0.02
HEAD_SEMI_AXES = (0.085, 0.078, 0.11)
HAIR_RGBA = (0.45, 0.32, 0.18, 1.0)
TORSO_HALF_EXTENTS = (0.11, 0.20, 0.20)
TORSO_RGBA = (0.90, 0.45, 0.15, 1.0)
SKULL_CENTRE_HEIGHT = 0.03  # the skull ellipsoid's centre above the head frame's origin
# The face as a spring: force = stiffness x depth of the tool in the skull. 300 N/m (0.3 N/mm) is an
# assumed value in the range reported for indenting lips and cheeks; 1 N, ADA's limit at the mouth,
# is then 3.3 mm deep.
FACE_STIFFNESS_N_PER_M = 300.0


def mouth_in_head(face: FaceTexture) -> FloatArray:
    u, v = face.mouth_uv
    return np.array([FACE_FORWARD, (u - 0.5) * face.width_m, FACE_CENTRE_HEIGHT + (0.5 - v) * face.height_m])


def head_rotation(yaw: float, pitch: float) -> FloatArray:
    cy, sy, cp, sp = math.cos(yaw), math.sin(yaw), math.cos(pitch), math.sin(pitch)
    rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    return rz @ ry


@dataclass(frozen=True)
class HeadOffset:
    """The head's departure from its nominal pose: a translation of its centre and a turn and nod."""

    translation: FloatArray
    yaw: float = 0.0
    pitch: float = 0.0  # positive nods the face down


class HeadMotion(Protocol):
    def offset(self, t: float, spoon_position: FloatArray) -> HeadOffset: ...


class StillHead:
    def offset(self, t: float, spoon_position: FloatArray) -> HeadOffset:
        return HeadOffset(np.zeros(3))


class DriftingHead:
    """A slow sway of a few centimetres: two incommensurate sines per axis."""

    def __init__(self, rng: np.random.Generator) -> None:
        self._amplitudes = np.array([0.015, 0.025, 0.010])
        self._periods = rng.uniform(7.0, 14.0, size=(2, 3))
        self._phases = rng.uniform(0, 2 * math.pi, size=(2, 3))

    def offset(self, t: float, spoon_position: FloatArray) -> HeadOffset:
        waves = np.sin(2 * math.pi * t / self._periods + self._phases)
        return HeadOffset(self._amplitudes * waves.mean(axis=0) * 1.4)


class LookingAroundHead:
    """Turns the head left and right by up to about 18 degrees, with a little nodding."""

    def __init__(self, rng: np.random.Generator) -> None:
        self._yaw_amplitude = math.radians(rng.uniform(15.0, 20.0))
        self._yaw_period = rng.uniform(6.0, 10.0)
        self._pitch_period = rng.uniform(9.0, 13.0)
        self._phases = rng.uniform(0, 2 * math.pi, size=2)

    def offset(self, t: float, spoon_position: FloatArray) -> HeadOffset:
        yaw = self._yaw_amplitude * math.sin(2 * math.pi * t / self._yaw_period + self._phases[0])
        pitch = math.radians(5.0) * math.sin(2 * math.pi * t / self._pitch_period + self._phases[1])
        return HeadOffset(np.zeros(3), yaw=yaw, pitch=pitch)


class LeaningInHead:
    """Now and then leans a few centimetres toward the spoon (or forward, when it is far), then back."""

    _RAMP = 0.8  # s
    _HOLD = 1.5  # s
    _NEAR = 0.35  # m: a spoon closer than this is leaned toward

    def __init__(self, rng: np.random.Generator) -> None:
        self._rng = rng
        self._start = float(rng.uniform(2.0, 5.0))
        self._distance = float(rng.uniform(0.03, 0.05))
        self._direction: FloatArray | None = None

    def offset(self, t: float, spoon_position: FloatArray) -> HeadOffset:
        elapsed = t - self._start
        length = 2 * self._RAMP + self._HOLD
        if elapsed < 0:
            return HeadOffset(np.zeros(3))
        if elapsed > length:
            self._start = t + float(self._rng.uniform(4.0, 9.0))
            self._distance = float(self._rng.uniform(0.03, 0.05))
            self._direction = None
            return HeadOffset(np.zeros(3))
        if self._direction is None:
            toward = np.asarray(spoon_position, dtype=float) - world.MOUTH_NOMINAL
            norm = float(np.linalg.norm(toward))
            self._direction = toward / norm if 1e-6 < norm < self._NEAR else np.array([-1.0, 0.0, 0.0])
        ramp = min(elapsed, length - elapsed, self._RAMP) / self._RAMP
        smooth = 0.5 - 0.5 * math.cos(math.pi * min(ramp, 1.0))
        return HeadOffset(self._direction * self._distance * smooth, pitch=math.radians(6.0) * smooth)


def _bump(elapsed: float, ramp: float, hold: float) -> float:
    """0 -> 1 over ``ramp`` s (half-cosine, no jerk at the ends), 1 for ``hold`` s, back to 0 over ``ramp``;
    0 outside."""
    length = 2 * ramp + hold
    if not 0.0 <= elapsed <= length:
        return 0.0
    up = min(elapsed, length - elapsed, ramp) / ramp
    return 0.5 - 0.5 * math.cos(math.pi * up)


class NoddingHead:
    """Now and then nods: two or three nods down and up (the face tips down 12-18 degrees), then still."""

    def __init__(self, rng: np.random.Generator) -> None:
        self._rng = rng
        self._start = float(rng.uniform(1.0, 4.0))
        self._new_burst()

    def _new_burst(self) -> None:
        self._nods = int(self._rng.integers(2, 4))
        self._period = float(self._rng.uniform(1.0, 1.6))  # s per nod
        self._amplitude = math.radians(float(self._rng.uniform(12.0, 18.0)))

    def offset(self, t: float, spoon_position: FloatArray) -> HeadOffset:
        elapsed = t - self._start
        if elapsed > self._nods * self._period:
            self._start = t + float(self._rng.uniform(3.0, 6.0))
            self._new_burst()
            return HeadOffset(np.zeros(3))
        if elapsed < 0:
            return HeadOffset(np.zeros(3))
        down = 0.5 - 0.5 * math.cos(2 * math.pi * elapsed / self._period)  # 0 -> 1 -> 0 each nod
        return HeadOffset(np.zeros(3), pitch=self._amplitude * down)


class TurningAwayHead:
    """Now and then turns away (50-70 degrees, to one side: the face leaves the camera's view), stays
    turned for a moment, and turns back."""

    _RAMP = 0.8  # s

    def __init__(self, rng: np.random.Generator) -> None:
        self._rng = rng
        self._start = float(rng.uniform(2.0, 5.0))
        self._new_turn()

    def _new_turn(self) -> None:
        self._hold = float(self._rng.uniform(1.0, 2.0))
        side = 1.0 if self._rng.random() < 0.5 else -1.0
        self._yaw = side * math.radians(float(self._rng.uniform(50.0, 70.0)))

    def offset(self, t: float, spoon_position: FloatArray) -> HeadOffset:
        elapsed = t - self._start
        if elapsed > 2 * self._RAMP + self._hold:
            self._start = t + float(self._rng.uniform(4.0, 8.0))
            self._new_turn()
            return HeadOffset(np.zeros(3))
        return HeadOffset(np.zeros(3), yaw=self._yaw * _bump(elapsed, self._RAMP, self._hold))


class LungingHead:
    """A spasm toward the spoon: when it comes within ``_TRIGGER`` of the mouth, the head jerks 6-8 cm
    at it in 0.3 s, holds for a moment and goes back; at most once every ``_REFRACTORY`` s. A person
    with cerebral palsy may move like this; the robot must not push into the face when they do."""

    _RAMP = 0.3  # s
    _HOLD = 0.8  # s
    _TRIGGER = 0.06  # m, spoon to nominal mouth
    _REFRACTORY = 10.0  # s

    def __init__(self, rng: np.random.Generator) -> None:
        self._rng = rng
        self._start: float | None = None
        self._direction = np.array([-1.0, 0.0, 0.0])
        self._distance = 0.0

    def offset(self, t: float, spoon_position: FloatArray) -> HeadOffset:
        toward = np.asarray(spoon_position, dtype=float) - world.MOUTH_NOMINAL
        norm = float(np.linalg.norm(toward))
        idle = self._start is None or t - self._start > self._REFRACTORY
        if idle and 1e-6 < norm < self._TRIGGER:
            self._start = t
            self._direction = toward / norm
            self._distance = float(self._rng.uniform(0.06, 0.08))
        if self._start is None:
            return HeadOffset(np.zeros(3))
        return HeadOffset(self._direction * self._distance * _bump(t - self._start, self._RAMP, self._HOLD))


def head_motion(kind: HeadMotionKind, rng: np.random.Generator) -> HeadMotion:
    if kind == "drift":
        return DriftingHead(rng)
    if kind == "look_around":
        return LookingAroundHead(rng)
    if kind == "lean_in":
        return LeaningInHead(rng)
    if kind == "nod":
        return NoddingHead(rng)
    if kind == "turn_away":
        return TurningAwayHead(rng)
    if kind == "lunge":
        return LungingHead(rng)
    return StillHead()


class MouthScript:
    """Whether the mouth is open at each moment, from where the spoon is (MouthSettings' patterns)."""

    def __init__(self, settings: MouthSettings) -> None:
        self.settings = settings
        self._near_since: float | None = None
        self._spent = False  # opened (or closed on the spoon) this visit: wait for the spoon to leave

    def update(self, t: float, spoon_to_mouth_m: float) -> bool:
        s = self.settings
        if s.pattern != "at_spoon":
            return s.pattern == "open"
        if spoon_to_mouth_m > s.near_m:
            self._near_since, self._spent = None, False
            return False
        if spoon_to_mouth_m <= s.close_within_m:
            self._spent = True
        if self._spent:
            return False
        if self._near_since is None:
            self._near_since = t
        return t - self._near_since >= s.open_after_s


class BiteWatcher:
    """Decides when the person takes the bite: spoon at the mouth and nearly still for a while.

    After a bite it waits for the spoon to leave before the next one, so one visit is one bite.
    """

    def __init__(self, reach: float, dwell: float, still_speed: float) -> None:
        self.reach = reach
        self.dwell = dwell
        self.still_speed = still_speed
        self._last: tuple[float, FloatArray] | None = None
        self._held = 0.0
        self._bitten = False

    def update(self, now: float, spoon: FloatArray, mouth: FloatArray) -> bool:
        spoon = np.asarray(spoon, dtype=float)
        last, self._last = self._last, (now, spoon.copy())
        if last is None or now <= last[0]:
            return False
        distance = float(np.linalg.norm(spoon - mouth))
        if self._bitten:
            if distance > 1.5 * self.reach:
                self._bitten = False
            return False
        speed = float(np.linalg.norm(spoon - last[1])) / (now - last[0])
        if distance <= self.reach and speed <= self.still_speed:
            self._held += now - last[0]
        else:
            self._held = 0.0
        if self._held >= self.dwell:
            self._held = 0.0
            self._bitten = True
            return True
        return False


def _ellipsoid_mesh(
    semi_axes: tuple[float, float, float], segments: int = 12, rings: int = 8
) -> tuple[list[list[float]], list[int], list[list[float]]]:
    vertices: list[list[float]] = []
    normals: list[list[float]] = []
    for i in range(rings + 1):
        polar = math.pi * i / rings
        for j in range(segments + 1):
            azimuth = 2 * math.pi * j / segments
            unit = [math.sin(polar) * math.cos(azimuth), math.sin(polar) * math.sin(azimuth), math.cos(polar)]
            vertices.append([unit[k] * semi_axes[k] for k in range(3)])
            normals.append(unit)
    indices: list[int] = []
    for i in range(rings):
        for j in range(segments):
            a, b = i * (segments + 1) + j, i * (segments + 1) + j + 1
            c, d = b + segments + 1, a + segments + 1
            indices.extend([a, d, b, b, d, c])
    return vertices, indices, normals


class Person:
    """The head and torso bodies; moves the head each substep. Physics thread only."""

    def __init__(self, client: int, motion: HeadMotion, mouth: MouthScript | None = None) -> None:
        self._client = client
        self._motion = motion
        self._mouth_script = mouth
        self._mouth_open = False
        self._scripted_open = False  # the script's last answer: it acts on a change only
        self._textures: dict[bool, int] = {}  # loaded at the first change: mouth open or not -> id
        self.face = face_texture()
        self.mouth_local = mouth_in_head(self.face)
        nominal_rotation = head_rotation(world.HEAD_YAW_NOMINAL, 0.0)
        self._nominal_centre = world.MOUTH_NOMINAL - nominal_rotation @ self.mouth_local
        self._pose = np.eye(4)
        # The head motions run on a clock that stops while the lips are held on a cup's rim (see update)
        self._paused_s = 0.0
        self._last_t: float | None = None
        self._face = self._create_face()
        self._skull = self._create_skull()
        self._create_torso()
        self.update(0.0, world.HOME_TOOL_POSITION)

    @property
    def mouth_open(self) -> bool:
        return self._mouth_open

    def set_mouth_open(self, mouth_open: bool) -> None:
        """Show the face with the mouth open (the same photograph with the lips apart, sim/assets.py)
        or closed, from the next render on."""
        mouth_open = bool(mouth_open)
        if mouth_open == self._mouth_open:
            return
        texture = self._textures.get(mouth_open)
        if texture is None:
            path = self.face.open_mouth_path if mouth_open else self.face.path
            texture = pb.loadTexture(str(path), physicsClientId=self._client)
            self._textures[mouth_open] = texture
        pb.changeVisualShape(
            self._face, -1, textureUniqueId=texture, rgbaColor=[1, 1, 1, 1], physicsClientId=self._client
        )
        self._mouth_open = mouth_open

    def _create_face(self) -> int:
        w, h = self.face.width_m, self.face.height_m
        x, zc = FACE_FORWARD, FACE_CENTRE_HEIGHT
        # Seen from the front, image right is the person's left (+y); texture v runs down the image.
        vertices = [
            [x, -w / 2, zc + h / 2],
            [x, w / 2, zc + h / 2],
            [x, w / 2, zc - h / 2],
            [x, -w / 2, zc - h / 2],
        ]
        return textured_quad(self._client, vertices, [1.0, 0.0, 0.0], self.face.path)

    def _create_skull(self) -> int:
        vertices, indices, normals = _ellipsoid_mesh(HEAD_SEMI_AXES)
        visual = pb.createVisualShape(
            pb.GEOM_MESH,
            vertices=vertices,
            indices=indices,
            normals=normals,
            rgbaColor=HAIR_RGBA,
            visualFramePosition=[0.0, 0.0, SKULL_CENTRE_HEIGHT],
            physicsClientId=self._client,
        )
        sensor = pb.createCollisionShape(
            pb.GEOM_MESH,
            vertices=vertices,
            collisionFramePosition=[0.0, 0.0, SKULL_CENTRE_HEIGHT],
            physicsClientId=self._client,
        )
        skull = pb.createMultiBody(
            0, sensor, visual, useMaximalCoordinates=True, physicsClientId=self._client
        )
        # It collides with nothing; getClosestPoints still measures it (it ignores the filter).
        pb.setCollisionFilterGroupMask(skull, -1, 0, 0, physicsClientId=self._client)
        return skull

    def contact_depth(self, bodies: tuple[int, ...]) -> float:
        """How deep (m) the deepest of ``bodies`` is in the skull now; 0 when none touches it."""
        deepest = 0.0
        for body in bodies:
            for point in pb.getClosestPoints(self._skull, body, 0.0, physicsClientId=self._client):
                deepest = max(deepest, -float(point[8]))
        return deepest

    def contact_force(self, bodies: tuple[int, ...]) -> float:
        """The face's push-back (N) on the deepest of ``bodies``: the skull as a soft-tissue spring."""
        return FACE_STIFFNESS_N_PER_M * self.contact_depth(bodies)

    def _create_torso(self) -> None:
        visual = pb.createVisualShape(
            pb.GEOM_BOX, halfExtents=TORSO_HALF_EXTENTS, rgbaColor=TORSO_RGBA, physicsClientId=self._client
        )
        rotation = head_rotation(world.HEAD_YAW_NOMINAL, 0.0)
        centre = self._nominal_centre + rotation @ np.array([-0.05, 0.0, -0.13 - TORSO_HALF_EXTENTS[2]])
        pb.createMultiBody(
            0,
            -1,
            visual,
            basePosition=centre.tolist(),
            baseOrientation=pb.getQuaternionFromEuler([0, 0, world.HEAD_YAW_NOMINAL]),
            useMaximalCoordinates=True,
            physicsClientId=self._client,
        )

    def update(self, t: float, spoon_position: FloatArray, lips_on_rim: bool = False) -> None:
        """Move the head to its motion's pose at ``t``. A person drinking keeps their lips on the rim:
        while ``lips_on_rim`` the motion's clock stops (the head holds still), and it goes on from there
        when the cup leaves. The head has no collision shape: without this it would sway through the cup
        and the drink would run down the chin."""
        if lips_on_rim and self._last_t is not None and t > self._last_t:
            self._paused_s += t - self._last_t
        self._last_t = t
        offset = self._motion.offset(t - self._paused_s, spoon_position)
        rotation = head_rotation(world.HEAD_YAW_NOMINAL + offset.yaw, offset.pitch)
        self._pose[:3, :3] = rotation
        self._pose[:3, 3] = self._nominal_centre + offset.translation
        quaternion = matrix_to_quat(rotation).tolist()
        for body in (self._face, self._skull):
            pb.resetBasePositionAndOrientation(
                body, self._pose[:3, 3].tolist(), quaternion, physicsClientId=self._client
            )
        if self._mouth_script is not None:
            spoon_to_mouth = float(np.linalg.norm(np.asarray(spoon_position) - self.mouth_position()))
            scripted = self._mouth_script.update(t, spoon_to_mouth)
            # Only a change of the script's answer moves the mouth: set_mouth_open (a named operation)
            # holds until the script next changes its mind ("closed" never does).
            if scripted != self._scripted_open:
                self._scripted_open = scripted
                self.set_mouth_open(scripted)

    def head_pose(self) -> FloatArray:
        return self._pose.copy()

    def mouth_position(self) -> FloatArray:
        return self._pose[:3, :3] @ self.mouth_local + self._pose[:3, 3]
