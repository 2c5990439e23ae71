"""The gradient planner (vision-augmented robot feeding, Eq. 4): one greedy, re-planned step per tick.

Each tick it aims at an intermediate pose at most ``translation_step`` and ``rotation_step`` from the
current tool pose toward the goal, and solves J Θ = Δ by damped least squares,
Θ = Jᵀ(JJᵀ + λ²I)⁻¹Δ. The arm is redundant (the Panda has 7 joints for a 6-D task), so a null-space
term pulls toward a preferred posture; without it the extra degree of freedom drifts from tick to tick.
Joints that would leave their limits are frozen at the limit and the task re-solved with the others;
the whole step is then scaled (not clipped per joint) to respect joint speeds, so the tool still moves
along the line it was aiming at.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from feedd.drivers.protocol import KinematicModel
from feedd.errors import ConfigError
from feedd.motion.limits import Workspace
from feedd.motion.rotations import limit_norm, limit_rotation, quat_to_matrix, rotation_between

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class PlannerParams:
    # λ of the damped least squares, in the task units (m and rad): bounds the joint step near a
    # singularity at the price of a slightly short step, which the next tick makes up.
    damping: float = 0.02
    posture_gain: float = 1.0  # 1/s: rate at which the null-space term closes the gap to the posture
    joint_margin: float = 0.05  # rad kept clear of every joint limit
    # Fraction of each joint's rated speed the planner may use: a person sits next to this arm.
    velocity_fraction: float = 0.8

    def __post_init__(self) -> None:
        if self.damping <= 0.0 or self.posture_gain < 0.0 or self.joint_margin < 0.0:
            raise ConfigError("planner: damping must be > 0, posture_gain and joint_margin >= 0")
        if not 0.0 < self.velocity_fraction <= 1.0:
            raise ConfigError("planner.velocity_fraction must be in (0, 1]")


@dataclass(frozen=True)
class Tolerance:
    position: float = 0.005  # m between the tool point and the goal point
    rotation: float = 0.035  # rad (2 degrees) between the tool and goal orientations


@dataclass(frozen=True, eq=False)
class PlanStep:
    q_next: FloatArray  # joint target for the next tick (rad)
    tool_position: FloatArray  # where the tool point is at q (m)
    tool_rotation: FloatArray  # 3x3 tool orientation at q
    target_position: FloatArray  # the intermediate target actually aimed at (m)
    position_error: float  # m from the tool point to the goal, at q
    rotation_error: float  # rad from the tool orientation to the goal, at q
    reached: bool  # both errors within tolerance at q
    velocity_scale: float  # 1 when joint speed limits did not shorten the step, < 1 when they did
    joints_at_limit: tuple[int, ...]  # joints frozen at a position limit this tick


class GradientPlanner:
    """Pure: holds the model and parameters, no state between ticks (so any goal can change any tick)."""

    def __init__(
        self,
        model: KinematicModel,
        params: PlannerParams | None = None,
        *,
        preferred_posture: ArrayLike | None = None,
        workspace: Workspace | None = None,
    ) -> None:
        self.model = model
        self.params = params or PlannerParams()
        self.workspace = workspace
        limits = model.limits
        self._lower = np.asarray(limits.lower, dtype=np.float64) + self.params.joint_margin
        self._upper = np.asarray(limits.upper, dtype=np.float64) - self.params.joint_margin
        self._max_velocity = np.asarray(limits.max_velocity, dtype=np.float64) * self.params.velocity_fraction
        if preferred_posture is None:
            # Mid-range keeps every joint as far from its limits as it can be.
            self.preferred_posture = (self._lower + self._upper) / 2.0
        else:
            self.preferred_posture = np.asarray(preferred_posture, dtype=np.float64)
            if self.preferred_posture.shape != (model.dof,):
                raise ConfigError(
                    f"preferred posture has {self.preferred_posture.shape} values, need {model.dof}"
                )

    def step(
        self,
        q: ArrayLike,
        goal_position: ArrayLike,
        goal_quaternion: ArrayLike,
        *,
        translation_step: float,
        rotation_step: float,
        dt: float,
        tolerance: Tolerance | None = None,
    ) -> PlanStep:
        """One tick toward the goal pose. ``translation_step`` (m) and ``rotation_step`` (rad) bound the
        intermediate target; ``dt`` (s) is the tick, which bounds joint steps by the speed limits."""
        tol = tolerance or Tolerance()
        q = np.asarray(q, dtype=np.float64)
        pose = self.model.tool_pose(q)
        position = pose[:3, 3].copy()
        rotation = pose[:3, :3].copy()
        goal_p = np.asarray(goal_position, dtype=np.float64)
        to_goal = goal_p - position
        rot_to_goal = rotation_between(rotation, quat_to_matrix(goal_quaternion))
        position_error = float(np.linalg.norm(to_goal))
        rotation_error = float(np.linalg.norm(rot_to_goal))

        target = position + limit_norm(to_goal, translation_step)
        if self.workspace is not None:
            target = self.workspace.safe_target(target, position)
        task = np.concatenate([target - position, limit_rotation(rot_to_goal, rotation_step)])

        theta, frozen = self._solve(q, self.model.jacobian(q), task, dt)
        # Uniform scaling keeps the direction of the step, so the spoon does not swing off its line.
        speed = np.abs(theta) / np.maximum(self._max_velocity * dt, 1e-12)
        worst = float(np.max(speed)) if speed.size else 0.0
        scale = 1.0 if worst <= 1.0 else 1.0 / worst
        q_next = q + theta * scale
        q_next = np.clip(q_next, np.minimum(q, self._lower), np.maximum(q, self._upper))
        return PlanStep(
            q_next=q_next,
            tool_position=position,
            tool_rotation=rotation,
            target_position=target,
            position_error=position_error,
            rotation_error=rotation_error,
            reached=position_error <= tol.position and rotation_error <= tol.rotation,
            velocity_scale=scale,
            joints_at_limit=frozen,
        )

    def _solve(
        self, q: FloatArray, jacobian: FloatArray, task: FloatArray, dt: float
    ) -> tuple[FloatArray, tuple[int, ...]]:
        """Joint step for the task: damped least squares plus the null-space posture term, with joints
        that would cross a limit frozen at it (their motion taken out of the task) and the rest re-solved."""
        dof = q.shape[0]
        # A joint already past its margin may come back in but not go further out.
        step_low = np.minimum(0.0, self._lower - q)
        step_high = np.maximum(0.0, self._upper - q)
        posture_step = self.params.posture_gain * dt * (self.preferred_posture - q)
        damping_sq = self.params.damping**2 * np.eye(jacobian.shape[0])
        free = np.ones(dof, dtype=bool)
        theta = np.zeros(dof)
        frozen: list[int] = []
        for _ in range(dof):
            jac_free = jacobian[:, free]
            residual = task - jacobian[:, ~free] @ theta[~free]
            null_free = posture_step[free]
            # θ = θ0 + J⁺(Δ - Jθ0): the posture step θ0 survives only where it does not disturb the task.
            correction = jac_free.T @ np.linalg.solve(
                jac_free @ jac_free.T + damping_sq, residual - jac_free @ null_free
            )
            theta[free] = null_free + correction
            over = np.where(free, np.maximum(theta - step_high, step_low - theta), 0.0)
            worst = int(np.argmax(over))
            if over[worst] <= 1e-12:
                break
            theta[worst] = np.clip(theta[worst], step_low[worst], step_high[worst])
            free[worst] = False
            frozen.append(worst)
            if not free.any():
                break
        return np.clip(theta, step_low, step_high), tuple(sorted(frozen))
