"""The Franka driver's settings (``[driver.settings]``), validated strictly.

An unknown or invalid key is a ConfigError naming the key's path, e.g.
``driver.settings.max_joint_velocity[3]: ...``. This module imports neither franky nor the driver:
it is what ``feedd check-config`` loads (entry point ``feedd.driver_settings: franka``).
"""

from __future__ import annotations

import ipaddress
import re
from collections.abc import Mapping

import numpy as np
from feedd.drivers.protocol import FloatArray
from feedd.drivers.registry import DriverDeclaration, parse_driver_settings
from feedd.motion.rotations import rpy_matrix
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from feedd_franka.kinematics import (
    DOF,
    HARDWARE_LOWER,
    HARDWARE_MAX_VELOCITY,
    HARDWARE_UPPER,
    pose,
)

SETTINGS_PATH = "driver.settings"
_STRICT = ConfigDict(extra="forbid", frozen=True, strict=True, allow_inf_nan=False)
_HOSTNAME = re.compile(
    r"^(?=.{1,253}$)[A-Za-z0-9]([A-Za-z0-9-]{0,61}[A-Za-z0-9])?(\.[A-Za-z0-9]([A-Za-z0-9-]{0,61}[A-Za-z0-9])?)*$"
)
_MARGIN = 0.05  # rad inside the hardware limits: the default box, so a reflex never ends a motion
Vector7 = list[float]


class ToolOffset(BaseModel):
    """A frame fixed to the hand: position (m) and roll/pitch/yaw (rad, URDF order) in the hand frame
    (z out of the flange between the fingers, y along the finger travel)."""

    model_config = _STRICT

    xyz: tuple[float, float, float]
    rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)

    @field_validator("xyz")
    @classmethod
    def _near_the_hand(cls, value: tuple[float, float, float]) -> tuple[float, float, float]:
        if max(abs(v) for v in value) > 0.5:
            raise ValueError("a tool point more than 0.5 m from the hand is not a tool of this arm")
        return value

    def matrix(self) -> FloatArray:
        return pose(self.xyz, rpy_matrix(*self.rpy))


class FrankaSettings(BaseModel):
    """Defaults: a Panda with the spoon mount of feedd's sim (so taught poses carry over), joints at
    most 1 rad/s (the feeding motions plan well below), and a box 0.05 rad inside the hardware's."""

    model_config = _STRICT

    host: str = Field(description="the robot's FCI address (Desk > Settings > Network), e.g. 172.16.0.2")
    connect_timeout_s: float = Field(default=10.0, gt=0.0, le=120.0)
    control_rate_hz: float = Field(
        default=100.0, ge=20.0, le=500.0, description="the driver thread's velocity stream"
    )
    max_joint_velocity: Vector7 = Field(
        default=[1.0] * DOF, min_length=DOF, max_length=DOF, description="rad/s per joint"
    )
    joint_lower: Vector7 = Field(
        default=list(HARDWARE_LOWER + _MARGIN), min_length=DOF, max_length=DOF, description="rad"
    )
    joint_upper: Vector7 = Field(
        default=list(HARDWARE_UPPER - _MARGIN), min_length=DOF, max_length=DOF, description="rad"
    )
    acceleration_factor: float = Field(
        default=0.1, gt=0.0, le=1.0, description="of the robot's joint acceleration and jerk limits"
    )
    spoon_mount: ToolOffset = Field(
        default=ToolOffset(xyz=(0.155, 0.0, 0.135), rpy=(3.141592653589793, 0.0, 0.0)),
        description="the spoon frame (centre of the bowl) in the hand frame",
    )
    grasp_point: ToolOffset = Field(
        default=ToolOffset(xyz=(0.0, 0.0, 0.105), rpy=(3.141592653589793, 0.0, 0.0)),
        description="between the fingertip pads, in the hand frame",
    )
    gripper: bool = Field(default=True, description="a Franka Hand is mounted")
    gripper_speed: float = Field(default=0.05, gt=0.0, le=0.1, description="m/s")
    grasp_force: float = Field(default=20.0, gt=0.0, le=70.0, description="N, the default grasp force")

    @field_validator("host")
    @classmethod
    def _address(cls, value: str) -> str:
        try:
            ipaddress.ip_address(value)
        except ValueError:
            if not _HOSTNAME.match(value):
                raise ValueError(f"{value!r} is neither an IP address nor a host name") from None
        return value

    @field_validator("max_joint_velocity")
    @classmethod
    def _velocity(cls, value: Vector7) -> Vector7:
        for j, (v, top) in enumerate(zip(value, HARDWARE_MAX_VELOCITY, strict=True)):
            if not 0.0 < v <= top:
                raise ValueError(f"joint {j + 1}: {v} rad/s must be above 0 and at most the robot's {top}")
        return value

    @model_validator(mode="after")
    def _box(self) -> FrankaSettings:
        for j in range(DOF):
            lo, hi = self.joint_lower[j], self.joint_upper[j]
            if lo < HARDWARE_LOWER[j] or hi > HARDWARE_UPPER[j]:
                raise ValueError(
                    f"joint_lower/joint_upper[{j}]: [{lo}, {hi}] leaves the robot's range "
                    f"[{HARDWARE_LOWER[j]}, {HARDWARE_UPPER[j]}] rad"
                )
            if lo >= hi:
                raise ValueError(f"joint_lower[{j}] = {lo} must be below joint_upper[{j}] = {hi}")
        return self

    def lower(self) -> FloatArray:
        return np.array(self.joint_lower)

    def upper(self) -> FloatArray:
        return np.array(self.joint_upper)


def parse_settings(raw: Mapping[str, object]) -> FrankaSettings:
    """Validate ``raw``; a bad key raises ConfigError with the key's full path."""
    return parse_driver_settings(FrankaSettings, raw, SETTINGS_PATH)


DECLARATION = DriverDeclaration(settings_model=FrankaSettings, arm_dof=DOF)
