"""The sim driver's settings (``[driver.settings]`` in the config), validated strictly.

An unknown or invalid key is a ConfigError naming the key's path, e.g.
``driver.settings.scene_camera.fps: unknown setting``.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

from feedd.drivers.registry import DriverDeclaration, parse_driver_settings

SETTINGS_PATH = "driver.settings"
ARM_DOF = 7  # the Panda's arm joints (sim/kinematics.py ARM_JOINT_NAMES); the fingers are the gripper
# Strict like feedd's own config: no coercion of "5" to 5, no inf or NaN, unknown keys refused.
_STRICT = ConfigDict(extra="forbid", frozen=True, strict=True, allow_inf_nan=False)

HeadMotionKind = Literal["still", "drift", "look_around", "lean_in", "nod", "turn_away", "lunge"]
FoodKind = Literal["rice", "peanuts"]
# What stands on the table besides the feeding bowl (sim/objects.py); "none" for a bare table.
ObjectLayout = Literal["default", "none", "two_red_jars"]


class SceneCameraSettings(BaseModel):
    """320x240 takes about 16 ms per TinyRenderer frame (bench/bench_sim.py); 5 Hz is enough for a
    mouth tracker with a latency budget of a few hundred ms and costs 8 % of a core. At 45 degrees
    the face, 0.55 m away, is about 75 px wide: above the Haar detector's 40 px minimum."""

    model_config = _STRICT

    width: int = Field(default=320, gt=0, le=1920, description="pixels")
    height: int = Field(default=240, gt=0, le=1080, description="pixels")
    rate_hz: float = Field(
        default=5.0, ge=0.0, le=60.0, description="frames per second of sim time; 0 stops it"
    )
    vertical_fov_deg: float = Field(default=45.0, gt=5.0, lt=150.0, description="degrees")


class SpoonCameraSettings(SceneCameraSettings):
    """The spoon check needs one frame of a still spoon; 160x120 (about 12 ms a frame) shows the
    spoon's bowl about 40 px wide (1,500 pixels of spoon for its hue histogram), and 10 Hz keeps
    the check's wait short."""

    width: int = Field(default=160, gt=0, le=1920, description="pixels")
    height: int = Field(default=120, gt=0, le=1080, description="pixels")
    rate_hz: float = Field(
        default=10.0, ge=0.0, le=60.0, description="frames per second of sim time; 0 stops it"
    )
    vertical_fov_deg: float = Field(default=60.0, gt=5.0, lt=150.0, description="degrees")
    depth: bool = Field(
        default=True,
        description="render depth too (portion control's 3D volume); false: an RGB-only spoon camera",
    )


class WorkspaceCameraSettings(SceneCameraSettings):
    """The camera that looks down on the table's objects (sim/objects.py). Off by default: nothing
    watches the objects while feeding, and a 480x360 frame costs about as much as the scene camera's;
    the give flow turns it on (set_rate) when it needs the object table. At 45 degrees from 0.77 m a
    5 cm jar is about 30 px across."""

    width: int = Field(default=480, gt=0, le=1920, description="pixels")
    height: int = Field(default=360, gt=0, le=1080, description="pixels")
    rate_hz: float = Field(
        default=0.0, ge=0.0, le=60.0, description="frames per second of sim time; 0 stops it"
    )


MouthPattern = Literal["closed", "open", "at_spoon"]


class MouthSettings(BaseModel):
    """When the person opens the mouth (sim/person.py MouthScript): ``closed`` never by itself (only
    the named operation sim/operations.py set_mouth_open opens it), ``open`` from the start,
    ``at_spoon`` once the spoon has stayed within ``near_m`` of the mouth for ``open_after_s`` (a person
    opening for the bite, or holding it open as a go command), closing when the spoon comes within
    ``close_within_m`` (the lips close on it) or leaves, and not again until it has left."""

    model_config = _STRICT

    pattern: MouthPattern = "closed"
    near_m: float = Field(
        default=0.25, gt=0.0, le=1.0, description="m: the spoon this near the mouth counts as waiting there"
    )
    open_after_s: float = Field(
        default=1.0, ge=0.0, le=60.0, description="s the spoon must wait near the mouth before it opens"
    )
    close_within_m: float = Field(
        default=0.03,
        ge=0.0,
        le=0.2,
        description="m: the lips close on a spoon this near the mouth (0: only when it leaves)",
    )


class SimSettings(BaseModel):
    """Defaults chosen for cost on 2 cores: TinyRenderer is the sim's expense (DESIGN.md)."""

    model_config = _STRICT

    food: FoodKind = "rice"
    grain_count: int | None = Field(
        default=None, ge=0, le=2000, description="grains in the bowl; default: the food's profile"
    )
    freeze_far_grains: bool = Field(
        default=False,
        description="a still pile, and while the spoon is in a bowl the grains 1.5 cm or more from it, "
        "stand still as static bodies: a scoop about 1.2x faster, but it carries about 0.26 g more "
        "(sim/food.py; bench/bench_freeze.py); false: every grain simulated, as the fits were made",
    )
    head_motion: HeadMotionKind = "still"
    bite_reach: float = Field(
        default=0.035, gt=0.0, le=0.2, description="m: spoon tool point within this of the true mouth"
    )
    bite_dwell: float = Field(
        default=0.6, ge=0.0, le=30.0, description="s the spoon must stay near the mouth and nearly still"
    )
    bite_still_speed: float = Field(
        default=0.02, gt=0.0, le=1.0, description="m/s: the spoon counts as nearly still below this"
    )
    scene_camera: SceneCameraSettings = SceneCameraSettings()
    spoon_camera: SpoonCameraSettings = SpoonCameraSettings()
    objects: ObjectLayout = "default"
    cup: bool = Field(default=True, description="the drinking cup on the table (sim/cup.py)")
    drink_ml: int = Field(default=200, ge=0, le=300, description="ml in the cup, one 1 ml particle each")
    lips_on_rim: bool = Field(
        default=True,
        description="a drinking person keeps their lips on the rim: the head's own motion pauses while "
        "the cup's rim is at the lips (off: the head sways on, through the cup)",
    )
    workspace_camera: WorkspaceCameraSettings = WorkspaceCameraSettings()
    mouth: MouthSettings = MouthSettings()
    start_joints: list[float] | None = Field(
        default=None,
        min_length=ARM_DOF,
        max_length=ARM_DOF,
        description="rad; default: the home configuration",
    )


def parse_settings(raw: Mapping[str, object]) -> SimSettings:
    """Validate ``raw``; a bad key raises ConfigError with the key's full path."""
    return parse_driver_settings(SimSettings, raw, SETTINGS_PATH)


# Registered as ``feedd.driver_settings: pybullet = sim.settings:DECLARATION``: feedd's config check
# validates [driver.settings] and the joint vectors with it, without importing PyBullet.
DECLARATION = DriverDeclaration(settings_model=SimSettings, arm_dof=ARM_DOF)
