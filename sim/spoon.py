"""The spoon held in the Panda's fingers, and the little camera on the hand that looks at its bowl.

Everything is given in the TOOL frame: origin at the centre of the spoon bowl's floor, z = the
spoon's up normal, x = along the spoon's axis (the handle's direction in the bowl's plane) pointing
away from the hand. The handle rises 30 degrees from the bowl's plane, like a bent feeding spoon:
a straight handle lying flat would hit the rim of a 4.5 cm deep bowl before the spoon is level.

Mounting. The Panda cannot hold its hand horizontal low over a table (joint 6 runs out), so the
spoon is held at right angles to the hand: with the spoon level, the hand points straight down,
the Panda's most dexterous posture. The fingers hold a grip tab at the handle's end (a keyed grasp,
like a tool changer's pins: sim/tools.py); level, the fingertips are 2 cm above the spoon's plane and
15 cm behind its bowl, clear of the food. The spoon is a body of its own (sim/tools.py creates it),
put down in its holder when the hand needs to be free; the tool frame and the spoon camera stay
fixed to the hand (sim/assets.py), where the held spoon's bowl is.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from feedd.drivers.protocol import FloatArray


@dataclass(frozen=True)
class SpoonBox:
    half_extents: tuple[float, float, float]
    position: tuple[float, float, float]
    rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)


_WALL_TILT = math.radians(45.0)
_LIP_TILT = math.radians(30.0)  # lower than the walls so the tip slides under the grains
_BACK_TILT = math.radians(50.0)
HANDLE_BEND = math.radians(30.0)
_HANDLE_HALF_LENGTH = 0.055
_HANDLE_START = (-0.023, 0.004)  # (x, z) where the handle leaves the back wall
_HANDLE_CENTRE = (
    _HANDLE_START[0] - _HANDLE_HALF_LENGTH * math.cos(HANDLE_BEND),
    _HANDLE_START[1] + _HANDLE_HALF_LENGTH * math.sin(HANDLE_BEND),
)

# The grip tab, held between the fingertips: 2 cm across the fingers' travel, its centre 9.8 cm down
# the hand's axis (the pads span 9.4-11.2 cm), clear of the palm (which ends at 6.6 cm).
_GRIP_HALF_WIDTH = 0.010
_GRIP_CENTRE = (-0.155, 0.037)  # (x, z) in the tool frame = hand (0, 0, 0.098)
SPOON_GRIP_WIDTH = 2 * _GRIP_HALF_WIDTH

# A shallow bowl about 4 cm x 3 cm: a floor, two sloped side walls, a low front lip, a back wall,
# then the handle and the bracket that holds it to the side of the hand.
SPOON_BOXES: tuple[SpoonBox, ...] = (
    SpoonBox((0.015, 0.010, 0.001), (0.0, 0.0, -0.001)),
    SpoonBox(
        (0.018, 0.005, 0.001),
        (0.0, 0.010 + 0.005 * math.cos(_WALL_TILT), 0.005 * math.sin(_WALL_TILT)),
        (_WALL_TILT, 0.0, 0.0),
    ),
    SpoonBox(
        (0.018, 0.005, 0.001),
        (0.0, -0.010 - 0.005 * math.cos(_WALL_TILT), 0.005 * math.sin(_WALL_TILT)),
        (-_WALL_TILT, 0.0, 0.0),
    ),
    SpoonBox(
        (0.004, 0.014, 0.001),
        (0.015 + 0.004 * math.cos(_LIP_TILT), 0.0, 0.004 * math.sin(_LIP_TILT)),
        (0.0, -_LIP_TILT, 0.0),
    ),
    SpoonBox(
        (0.005, 0.014, 0.001),
        (-0.015 - 0.005 * math.cos(_BACK_TILT), 0.0, 0.005 * math.sin(_BACK_TILT)),
        (0.0, _BACK_TILT, 0.0),
    ),
    SpoonBox(
        (_HANDLE_HALF_LENGTH, 0.005, 0.0015),
        (_HANDLE_CENTRE[0], 0.0, _HANDLE_CENTRE[1]),
        (0.0, HANDLE_BEND, 0.0),
    ),
    # A short neck down from the handle's end to the grip tab the fingers hold (see GRIP_* below).
    SpoonBox((0.0165, 0.004, 0.003), (-0.1305, 0.0, 0.048), (0.0, -math.atan2(0.022, 0.025), 0.0)),
    SpoonBox(
        (0.012, _GRIP_HALF_WIDTH, 0.010),
        (_GRIP_CENTRE[0], 0.0, _GRIP_CENTRE[1]),
    ),
)
SPOON_RGBA = (0.15, 0.35, 0.85, 1.0)  # blue plastic: contrasts with the cloth (Otsu) and the food (hue)
SPOON_MASS = 0.03  # kg

# Where grains count as "on the spoon" (tool frame): over the floor and inside the walls.
BOWL_REGION_LOWER = np.array([-0.021, -0.017, -0.002])
BOWL_REGION_UPPER = np.array([0.023, 0.017, 0.030])

# The tool frame in the Panda hand frame (hand z = approach axis along the fingers, y = the fingers'
# travel, x across the palm): handle along hand +x, spoon up normal = hand -z.
HAND_TO_TOOL_POSITION = (0.155, 0.0, 0.135)
HAND_TO_TOOL_ROTATION = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])

# Spoon camera: above and behind the bowl, looking down at it at about 55 degrees; steep enough
# that, held level over the table, everything around the spoon in its view is cloth.
SPOON_CAMERA_EYE = np.array([-0.045, 0.0, 0.075])
SPOON_CAMERA_TARGET = np.array([0.004, 0.0, 0.0])


def spoon_camera_rotation() -> FloatArray:
    """Rotation of the spoon camera's OpenCV optical frame in the tool frame (x right, y down, z forward)."""
    forward = SPOON_CAMERA_TARGET - SPOON_CAMERA_EYE
    forward = forward / np.linalg.norm(forward)
    right = np.array([0.0, -1.0, 0.0])  # looking along +x with z up, image right is tool -y
    down = np.cross(forward, right)
    return np.column_stack([right, down, forward])


def rotation_rpy(rotation: FloatArray) -> tuple[float, float, float]:
    """URDF roll-pitch-yaw (fixed axes X, Y, Z; R = Rz @ Ry @ Rx) of a rotation matrix."""
    m = np.asarray(rotation, dtype=float)
    pitch = math.asin(-max(-1.0, min(1.0, m[2, 0])))
    if abs(math.cos(pitch)) > 1e-9:
        roll = math.atan2(m[2, 1], m[2, 2])
        yaw = math.atan2(m[1, 0], m[0, 0])
    else:  # gimbal lock: put everything into yaw
        roll = 0.0
        yaw = math.atan2(-m[0, 1], m[1, 1])
    return roll, pitch, yaw
