"""Rotations for the planner: quaternions (x, y, z, w), matrices, rotation vectors (axis * angle).

Rotation vectors between two orientations are expressed in the base frame (R_to = exp([w]) R_from),
which is the frame of the angular rows of the driver's Jacobian.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

# Below this angle (rad) a rotation is treated as the identity when extracting an axis.
_TINY_ANGLE = 1e-12


def quat_normalize(q: ArrayLike) -> FloatArray:
    quat = np.asarray(q, dtype=np.float64)
    if quat.shape != (4,):
        raise ValueError(f"a quaternion has 4 values (x, y, z, w), got {quat.shape}")
    norm = float(np.linalg.norm(quat))
    if not math.isfinite(norm) or norm < 1e-9:
        raise ValueError(f"not a rotation quaternion: {quat}")
    return quat / norm


def quat_to_matrix(q: ArrayLike) -> FloatArray:
    x, y, z, w = quat_normalize(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def matrix_to_quat(rotation: ArrayLike) -> FloatArray:
    """Unit quaternion of a rotation matrix, with w >= 0 (Shepperd's method: stable at every angle)."""
    m = np.asarray(rotation, dtype=np.float64)
    trace = m[0, 0] + m[1, 1] + m[2, 2]
    if trace > 0.0:
        s = 2.0 * math.sqrt(trace + 1.0)
        quat = np.array([(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s])
    elif m[0, 0] >= m[1, 1] and m[0, 0] >= m[2, 2]:
        s = 2.0 * math.sqrt(max(1.0 + m[0, 0] - m[1, 1] - m[2, 2], 0.0))
        quat = np.array([0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s])
    elif m[1, 1] >= m[2, 2]:
        s = 2.0 * math.sqrt(max(1.0 + m[1, 1] - m[0, 0] - m[2, 2], 0.0))
        quat = np.array([(m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s])
    else:
        s = 2.0 * math.sqrt(max(1.0 + m[2, 2] - m[0, 0] - m[1, 1], 0.0))
        quat = np.array([(m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s, (m[1, 0] - m[0, 1]) / s])
    if quat[3] < 0.0:
        quat = -quat
    return quat_normalize(quat)


def quat_multiply(a: ArrayLike, b: ArrayLike) -> FloatArray:
    """The rotation ``a`` after ``b`` (Hamilton product a * b)."""
    ax, ay, az, aw = np.asarray(a, dtype=np.float64)
    bx, by, bz, bw = np.asarray(b, dtype=np.float64)
    return np.array(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ]
    )


def quat_conjugate(q: ArrayLike) -> FloatArray:
    x, y, z, w = np.asarray(q, dtype=np.float64)
    return np.array([-x, -y, -z, w])


def rotation_vector_to_quat(rotvec: ArrayLike) -> FloatArray:
    v = np.asarray(rotvec, dtype=np.float64)
    angle = float(np.linalg.norm(v))
    # sin(a/2)/a tends to 1/2; the series keeps tiny rotations exact instead of dividing by ~0.
    half_sinc = 0.5 - angle * angle / 48.0 if angle < 1e-4 else math.sin(angle / 2.0) / angle
    return np.array([*(v * half_sinc), math.cos(angle / 2.0)])


def rotation_vector_to_matrix(rotvec: ArrayLike) -> FloatArray:
    return quat_to_matrix(rotation_vector_to_quat(rotvec))


def quat_to_rotation_vector(q: ArrayLike) -> FloatArray:
    """Axis * angle with the angle in [0, pi] (the shorter way round)."""
    quat = quat_normalize(q)
    if quat[3] < 0.0:
        quat = -quat
    sin_half = float(np.linalg.norm(quat[:3]))
    if sin_half < _TINY_ANGLE:
        return 2.0 * quat[:3]
    angle = 2.0 * math.atan2(sin_half, float(quat[3]))
    return quat[:3] * (angle / sin_half)


def matrix_to_rotation_vector(rotation: ArrayLike) -> FloatArray:
    return quat_to_rotation_vector(matrix_to_quat(rotation))


def rotation_between(r_from: ArrayLike, r_to: ArrayLike) -> FloatArray:
    """Base-frame rotation vector w with r_to = exp([w]) @ r_from: what the Jacobian's angular rows need."""
    return matrix_to_rotation_vector(np.asarray(r_to, dtype=np.float64) @ np.asarray(r_from).T)


def angle_between(r_a: ArrayLike, r_b: ArrayLike) -> float:
    """Angle (rad, 0..pi) of the rotation that takes orientation r_a to r_b."""
    return float(np.linalg.norm(rotation_between(r_a, r_b)))


def limit_norm(vector: ArrayLike, max_norm: float) -> FloatArray:
    """The vector shortened to at most ``max_norm``, direction kept."""
    v = np.asarray(vector, dtype=np.float64)
    norm = float(np.linalg.norm(v))
    if norm <= max_norm or norm == 0.0:
        return v.copy()
    return v * (max_norm / norm)


def limit_rotation(rotvec: ArrayLike, max_angle: float) -> FloatArray:
    """The rotation cut to at most ``max_angle`` about the same axis (the paper's rotationStepSize)."""
    return limit_norm(rotvec, max_angle)


def slerp(q0: ArrayLike, q1: ArrayLike, fraction: float) -> FloatArray:
    """Spherical interpolation from q0 (fraction 0) to q1 (fraction 1) the shorter way round."""
    a = quat_normalize(q0)
    b = quat_normalize(q1)
    dot = float(np.dot(a, b))
    if dot < 0.0:
        b, dot = -b, -dot
    if dot > 0.9995:
        # Nearly parallel: linear interpolation is exact to rounding and avoids sin(0) division.
        return quat_normalize(a + fraction * (b - a))
    theta = math.acos(dot)
    sin_theta = math.sin(theta)
    return (math.sin((1.0 - fraction) * theta) * a + math.sin(fraction * theta) * b) / sin_theta


def tilt_from_level(rotation: ArrayLike) -> float:
    """Angle (rad) between the tool z axis (spoon up normal) and base z: 0 when the spoon is level."""
    cos_tilt = float(np.asarray(rotation, dtype=np.float64)[2, 2])
    return math.acos(max(-1.0, min(1.0, cos_tilt)))


def yaw_matrix(yaw: float) -> FloatArray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def pitch_matrix(pitch: float) -> FloatArray:
    """Rotation by ``pitch`` about y: applied in a tool frame (x forward, z up), it tips the tip down."""
    c, s = math.cos(pitch), math.sin(pitch)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rpy_matrix(roll: float, pitch: float, yaw: float) -> FloatArray:
    """Roll, pitch, yaw (rad) as URDF writes them: R = Rz(yaw) Ry(pitch) Rx(roll)."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def yaw_quat(yaw: float) -> FloatArray:
    """Quaternion of a turn by ``yaw`` about z (exact: no rotation-vector series)."""
    return np.array([0.0, 0.0, math.sin(yaw / 2.0), math.cos(yaw / 2.0)])


def pose_from_rotation(position: ArrayLike, rotation: ArrayLike) -> FloatArray:
    """4x4 homogeneous pose of a position and a rotation matrix."""
    pose = np.eye(4)
    pose[:3, :3] = rotation
    pose[:3, 3] = position
    return pose


def pose_matrix(position: ArrayLike, quaternion: ArrayLike) -> FloatArray:
    """4x4 homogeneous pose of a position and a quaternion (x, y, z, w)."""
    return pose_from_rotation(position, quat_to_matrix(quaternion))


def level_orientation(heading: ArrayLike) -> FloatArray:
    """Level tool orientation (z up) whose x axis points along the horizontal part of ``heading``."""
    h = np.asarray(heading, dtype=np.float64)
    horizontal = math.hypot(float(h[0]), float(h[1]))
    if horizontal < 1e-9:
        raise ValueError(f"heading {h} has no horizontal direction")
    return yaw_matrix(math.atan2(float(h[1]), float(h[0])))
