"""Where the spoon may go and how fast: the workspace box, the keep-away column around the robot base,
and the speed profile that slows the spoon near the face."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from feedd.errors import ConfigError, SafetyFault

FloatArray = NDArray[np.float64]

# A ceiling above ADA's user range (2-15 cm/s) that no profile may exceed, whatever the settings:
# the scoop replay may need a little more than the transit speed, a person never needs more than this.
MAX_TOOL_SPEED = 0.25  # m/s

_AXES = ("x", "y", "z")


@dataclass(frozen=True)
class Workspace:
    """The box the tool point must stay in, and a vertical keep-away cylinder around the base z axis.

    Defaults suit a table-top arm at the origin with the table top at z = 0; the deployment's config
    sets them from the taught layout.
    """

    lower: tuple[float, float, float] = (-0.20, -0.70, 0.0)  # m; z = 0 keeps the spoon above the table
    upper: tuple[float, float, float] = (0.95, 0.70, 0.90)  # m; beyond the arm's reach is no use
    # The greedy planner falls into joint-limit minima when the spoon passes near the base (the paper);
    # 0.20 m also clears the Panda's shoulder and base link.
    base_keepout_radius: float = 0.20  # m
    base_keepout_height: float = math.inf  # m above the base the column reaches; inf = all heights

    def __post_init__(self) -> None:
        for axis, lo, hi in zip(_AXES, self.lower, self.upper, strict=True):
            if not lo < hi:
                raise ConfigError(
                    f"workspace.lower.{axis} ({lo} m) must be below workspace.upper.{axis} ({hi} m)"
                )
        if self.base_keepout_radius < 0.0:
            raise ConfigError("workspace.base_keepout_radius must be >= 0 m")

    def violation(self, position: ArrayLike, what: str = "goal") -> str | None:
        """Why ``position`` is not allowed, in words for a person, or None when it is."""
        p = np.asarray(position, dtype=np.float64)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            return f"{what} position {p.tolist()} is not a finite 3-vector"
        for i, axis in enumerate(_AXES):
            if p[i] < self.lower[i]:
                return f"{what} {axis} = {p[i]:.3f} m is below the workspace limit {self.lower[i]:.3f} m"
            if p[i] > self.upper[i]:
                return f"{what} {axis} = {p[i]:.3f} m is above the workspace limit {self.upper[i]:.3f} m"
        radial = math.hypot(float(p[0]), float(p[1]))
        if radial < self.base_keepout_radius and p[2] <= self.base_keepout_height:
            return (
                f"{what} is {radial:.3f} m from the robot base axis, inside the "
                f"{self.base_keepout_radius:.3f} m keep-away cylinder"
            )
        return None

    def contains(self, position: ArrayLike) -> bool:
        return self.violation(position) is None

    def check_goal(self, position: ArrayLike, what: str = "goal") -> None:
        """Raise SafetyFault naming the violation when ``position`` is outside what is allowed."""
        reason = self.violation(position, what)
        if reason is not None:
            raise SafetyFault(reason)

    def safe_target(self, target: ArrayLike, current: ArrayLike) -> FloatArray:
        """An intermediate target moved radially out of the keep-away cylinder, then into the box.

        Pushing radially makes a straight line that would cut through the column slide round it.
        """
        t = np.asarray(target, dtype=np.float64).copy()
        radial = math.hypot(float(t[0]), float(t[1]))
        if radial < self.base_keepout_radius and t[2] <= self.base_keepout_height:
            if radial > 1e-9:
                direction = t[:2] / radial
            else:
                c = np.asarray(current, dtype=np.float64)
                c_radial = math.hypot(float(c[0]), float(c[1]))
                direction = c[:2] / c_radial if c_radial > 1e-9 else np.array([1.0, 0.0])
            t[:2] = direction * self.base_keepout_radius
        return np.clip(t, np.asarray(self.lower), np.asarray(self.upper))


@dataclass(frozen=True)
class SpeedProfile:
    """Tool speed as a smooth function of the distance from the tool point to the face.

    Defaults are ADA's: 0.15 m/s far from the face, 0.06 m/s at the mouth.
    """

    far_speed: float = 0.15  # m/s, beyond far_distance from the face
    near_speed: float = 0.06  # m/s, within near_distance of the face
    near_distance: float = 0.05  # m
    far_distance: float = 0.30  # m; the drinking paper's stand-off (0.20 m) is in the slowing band
    angular_speed: float = 0.6  # rad/s: the rotationStepSize per second
    # Ramps the speed up from rest and down into the goal, so no tick asks for a jump in speed.
    max_acceleration: float = 0.5  # m/s^2
    max_angular_acceleration: float = 3.0  # rad/s^2

    def __post_init__(self) -> None:
        if not 0.0 < self.near_speed <= self.far_speed <= MAX_TOOL_SPEED:
            raise ConfigError(
                f"speed: need 0 < near_speed ({self.near_speed} m/s) <= far_speed ({self.far_speed} m/s)"
                f" <= {MAX_TOOL_SPEED} m/s"
            )
        if not 0.0 <= self.near_distance < self.far_distance:
            raise ConfigError(
                f"speed: need 0 <= near_distance ({self.near_distance} m)"
                f" < far_distance ({self.far_distance} m)"
            )
        if min(self.angular_speed, self.max_acceleration, self.max_angular_acceleration) <= 0.0:
            raise ConfigError("speed: angular_speed and the accelerations must be > 0")

    def speed_at(self, distance_to_face: float | None) -> float:
        """Allowed tool speed (m/s); None (no face to measure from) means far from any face."""
        if distance_to_face is None:
            return self.far_speed
        s = (distance_to_face - self.near_distance) / (self.far_distance - self.near_distance)
        s = min(1.0, max(0.0, s))
        blend = s * s * (3.0 - 2.0 * s)  # smoothstep: no kink in speed at either end of the band
        return self.near_speed + (self.far_speed - self.near_speed) * blend

    def braking_speed(self, distance_to_goal: float) -> float:
        """Fastest speed (m/s) from which the tool can still stop within ``distance_to_goal``."""
        return math.sqrt(2.0 * self.max_acceleration * max(distance_to_goal, 0.0))
