"""The RealSense cameras' settings, validated strictly: a bad key is a ConfigError naming its path."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from feedd.drivers.protocol import FloatArray
from feedd.drivers.registry import parse_driver_settings
from feedd.errors import ConfigError
from pydantic import BaseModel, ConfigDict, Field

_STRICT = ConfigDict(extra="forbid", frozen=True, strict=True, allow_inf_nan=False)


class CameraSettings(BaseModel):
    """One D4xx camera. The D435 streams colour and depth at 424x240 to 1280x720 (colour to 1920x1080)
    at 6-90 fps; the device says which combinations it has, and a wrong one is refused at start."""

    model_config = _STRICT

    serial: str | None = Field(default=None, description="the camera's serial number; None: the only one")
    width: int = Field(default=640, gt=0, le=1920, description="pixels, colour and aligned depth")
    height: int = Field(default=480, gt=0, le=1080, description="pixels")
    fps: int = Field(default=30, gt=0, le=90, description="the device's stream rate")
    depth: bool = Field(default=True, description="stream depth, aligned to colour")
    frame_timeout_s: float = Field(
        default=1.0, gt=0.0, le=10.0, description="no frame for this long: unplugged; reconnect"
    )
    # The optical frame in the robot base frame (OpenCV axes); calibration replaces this.
    pose: list[list[float]] = Field(
        default=[[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]],
        min_length=4,
        max_length=4,
    )

    def pose_matrix(self) -> FloatArray:
        return np.array(self.pose, dtype=float)


class RealSenseSettings(BaseModel):
    model_config = _STRICT

    cameras: dict[str, CameraSettings] = Field(min_length=1, description="by feedd's name: scene, spoon")


def parse_settings(raw: Mapping[str, object]) -> RealSenseSettings:
    settings = parse_driver_settings(RealSenseSettings, raw)
    for name, camera in settings.cameras.items():
        pose = camera.pose_matrix()
        rotation = pose[:3, :3]
        if pose.shape != (4, 4) or not np.allclose(rotation @ rotation.T, np.eye(3), atol=1e-6):
            raise ConfigError(f"driver.settings.cameras.{name}.pose: not a rigid 4x4 transform")
    return settings
