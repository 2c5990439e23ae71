"""Inverse kinematics by damped least squares on any KinematicModel (pure numpy over its calls).

Used by the sim's own scripts and tests (taught poses, the scoop demonstration and its replay); the
controller has its own planner in feedd.motion. Minimum-norm steps from the seed keep the solution
in the seed's branch, which is what a trajectory follower needs.
"""

from __future__ import annotations

import math

import numpy as np

from feedd.drivers.protocol import FloatArray, KinematicModel


class UnreachablePose(ValueError):
    """IK did not converge to the requested tool pose."""


def rotation_error(target: FloatArray, current: FloatArray) -> FloatArray:
    """Rotation vector (rad) that turns ``current`` into ``target`` (both 3x3), in the base frame."""
    delta = target @ current.T
    cos_angle = max(-1.0, min(1.0, (np.trace(delta) - 1.0) / 2.0))
    angle = math.acos(cos_angle)
    axis = np.array([delta[2, 1] - delta[1, 2], delta[0, 2] - delta[2, 0], delta[1, 0] - delta[0, 1]])
    norm = np.linalg.norm(axis)
    if angle < 1e-9:
        return 0.5 * axis
    if norm < 1e-9:  # angle near pi: axis from the symmetric part
        axis = np.sqrt(np.maximum((np.diag(delta) + 1.0) / 2.0, 0.0))
        return axis * angle
    return axis / norm * angle


def solve_pose(
    kinematics: KinematicModel,
    target: FloatArray,
    seed: FloatArray,
    *,
    max_iterations: int = 200,
    position_tolerance: float = 1e-5,
    orientation_tolerance: float = 1e-4,
    strict: bool = True,
) -> FloatArray:
    """Joint angles that put the tool frame at ``target`` (4x4), starting from ``seed``.

    With ``strict`` an unconverged solve raises UnreachablePose; otherwise the best angles found are
    returned (a trajectory follower prefers the closest reachable pose to a stop).
    """
    limits = kinematics.limits
    margin = 1e-3
    lower, upper = limits.lower + margin, limits.upper - margin
    q = np.clip(np.asarray(seed, dtype=float), lower, upper)
    best_q, best_error = q.copy(), math.inf
    damping = 1e-2
    for _ in range(max_iterations):
        pose = kinematics.tool_pose(q)
        position_error = target[:3, 3] - pose[:3, 3]
        turn = rotation_error(target[:3, :3], pose[:3, :3])
        p_err, r_err = float(np.linalg.norm(position_error)), float(np.linalg.norm(turn))
        score = p_err + 0.1 * r_err
        if score < best_error:
            best_q, best_error = q.copy(), score
        if p_err < position_tolerance and r_err < orientation_tolerance:
            return q
        jac = kinematics.jacobian(q)
        error = np.concatenate([position_error, turn])
        step = jac.T @ np.linalg.solve(jac @ jac.T + damping**2 * np.eye(6), error)
        largest = float(np.max(np.abs(step)))
        if largest > 0.2:  # keep each step inside the region where the linearisation holds
            step *= 0.2 / largest
        q = np.clip(q + step, lower, upper)
    if strict:
        raise UnreachablePose(f"IK did not converge (residual score {best_error:.2e})")
    return best_q


def solve_pose_from(kinematics: KinematicModel, target: FloatArray, seeds: list[FloatArray]) -> FloatArray:
    """``solve_pose`` from each seed in turn, for a target far from the first (a half-turn of the
    wrist, say, where the rotation error's direction is ill-defined); the first that converges wins."""
    for seed in seeds[:-1]:
        try:
            return solve_pose(kinematics, target, seed)
        except UnreachablePose:
            continue
    return solve_pose(kinematics, target, seeds[-1])
