"""feedd's configuration: strict pydantic models, loaded from TOML, overridable by FEEDD_* variables.

Strict means an unknown or mistyped key is an error that names its path (``meal.max_rescoops``), and
values are not coerced from strings. Every safety-relevant field states its unit and why its default
is what it is. Environment overrides use double underscores for nesting:
``FEEDD_MEAL__AUTONOMY=auto`` or ``FEEDD_CONTROL__TICK_HZ=60``; the value is read as a TOML value
(``5``, ``true``, ``"auto"``, ``[0.1, 0.2]``) and, failing that, as a plain string.

One path validates every source: the file, then FEEDD_* variables, then the command line's flags are
merged as raw data and validated once (``load_config``), never a dumped model again (a dump masks
secrets). Beyond each key's own bounds it refuses non-finite numbers anywhere, inverted boxes, taught
poses outside the workspace, a fallback mouth the spoon would reach from beside or behind the face,
joint vectors that do not fit the driver's arm, the driver's own table when the driver's model refuses
it, network inputs that could clear an e-stop or listen off loopback unsigned, and short tokens on a
reachable API. Every error names the key as written in the file (``safety.workspace_max[2]``).
"""

from __future__ import annotations

import functools
import json
import math
import os
import stat
import tomllib
from collections.abc import Mapping, Sequence
from enum import StrEnum
from pathlib import Path
from typing import Any, TypeVar

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from feedd.config_problems import KeyProblems, is_loopback_host, raise_problems
from feedd.drivers.registry import DriverDeclaration, load_driver_declaration
from feedd.errors import ConfigError, FeeddError
from feedd.inputs.settings import InputsConfig

DEFAULT_CONFIG_PATH = Path(__file__).resolve().parent.parent / "config" / "default.toml"

Vec3 = tuple[float, float, float]
M = TypeVar("M", bound=BaseModel)
Quat = tuple[float, float, float, float]  # x, y, z, w

# FEEDD_* variables that the CLI and the tools read themselves: never config keys.
NOT_CONFIG_VARIABLES = frozenset({"FEEDD_CONFIG", "FEEDD_LOG_LEVEL", "FEEDD_SKIP_APT"})
MAX_CONFIG_BYTES = 1 << 20  # a config is a few kB; this refuses /dev/zero-like files before reading
MIN_REMOTE_TOKEN_CHARS = 16  # an API token on a reachable address (the UDP shared key's minimum too)
MAX_APPROACH_ANGLE_DEG = 60.0  # the spoon meets the face at most this far from the person's facing


class Strict(BaseModel):
    # allow_inf_nan=False: an infinite box is no limit and NaN fails every comparison open.
    model_config = ConfigDict(extra="forbid", strict=True, frozen=True, allow_inf_nan=False)


class Autonomy(StrEnum):
    STEP = "step"  # every robot motion waits for go (the drinking paper's seven go-gated sub-tasks)
    BITE = "bite"  # one go per bite
    AUTO = "auto"  # auto-continue timers


class SpoonTilt(StrEnum):
    NONE = "none"  # the spoon stays level at the mouth
    AFTER = "after"  # tilts after spoon_tilt_after_s at the mouth without a bite
    ON_GO = "on_go"  # tilts when the person says go at the mouth (a second go takes the spoon back)


class PortionControl(StrEnum):
    OFF = "off"  # the spoon check after the scoop decides (re-scoop when short)
    AREA_2D = "2d"  # stop the scoop at the target by the food's area on the spoon (the portion paper)
    VOLUME_3D = "3d"  # stop it by the food's volume from the spoon camera's depth
    AUTO = "auto"  # 2D or 3D by the scoop speed (Fig. 7's crossover) and whether the food is heaped


class MouthPixel(StrEnum):
    GOLDEN_RATIO = "golden_ratio"  # the drinking paper: 1/2 of the face box's width, 7/9 of its height
    LIPS = "lips"  # the speech paper: the centroid of the lip landmarks (dlib, the lips extra)


class ScoopPolicy(StrEnum):
    RANDOM = "random"  # uniform in the scoop rectangle (the feeding paper: more food per bite)
    FIXED = "fixed"


_COMPOSITE_PARTS = ("arm", "cameras")


def fold_composite_parts(driver: Mapping[str, Any]) -> dict[str, Any]:
    """``[driver] arm = "franka"``, ``cameras = "realsense"`` (the composite driver's parts named beside
    its name) moved into its ``[driver.settings]``, where the composite reads them. ValueError for a part
    named on another driver, or named twice with two values."""
    raw = dict(driver)
    parts = {key: raw.pop(key) for key in _COMPOSITE_PARTS if key in raw}
    if not parts:
        return raw
    if raw.get("name") != "composite":
        raise ValueError(
            f'{", ".join(sorted(parts))} name the parts of the composite driver; set name = "composite" '
            f"or remove them (name is {raw.get('name', 'pybullet')!r})"
        )
    settings = raw.get("settings", {})
    if not isinstance(settings, Mapping):
        return raw  # the model reports driver.settings
    merged = dict(settings)
    for key, value in parts.items():
        if key in merged and merged[key] != value:
            raise ValueError(f"{key} is {value!r} here and {merged[key]!r} in [driver.settings]: say it once")
        merged[key] = value
    raw["settings"] = merged
    return raw


class DriverConfig(Strict):
    name: str = Field("pybullet", description="Entry-point name in the group feedd.drivers.")
    realtime: bool = Field(
        True,
        description="Run the sim at wall-clock speed (for a person watching); false = as fast as possible.",
    )
    seed: int = Field(1, description="Seed of everything random in the driver and the scoop location.")
    settings: dict[str, Any] = Field(
        default_factory=dict, description="The driver's own table, validated strictly by the driver."
    )

    @model_validator(mode="before")
    @classmethod
    def _composite_parts(cls, data: Any) -> Any:
        """The composite's ``arm`` and ``cameras`` may stand beside its name (fold_composite_parts)."""
        return fold_composite_parts(data) if isinstance(data, Mapping) else data


class ControlConfig(Strict):
    tick_hz: float = Field(
        60.0,
        ge=20.0,
        le=500.0,
        description="Control ticks per second (Hz). 60 Hz is ADA's heartbeat rate; each tick moves the "
        "spoon at most speed/tick_hz, so a halt stops within one tick.",
    )
    motion_event_every: int = Field(
        6, ge=1, le=1000, description="Publish motion progress every N ticks (telemetry, 10 Hz at 60 Hz)."
    )
    watchdog_s: float = Field(
        0.25,
        gt=0.0,
        le=1.0,
        description="s. The driver halts the arm when no joint command or heartbeat came this long "
        "(a frozen daemon must not leave a moving arm; ADA aborts after 0.5 s of silence). 0.1 s tripped "
        "on a loaded 2-core machine with the sim in the daemon's process (table segmentation, the drink's "
        "particles); 0.25 s is 1.5 cm of travel at the near-face speed.",
    )


class MealSettings(Strict):
    """The caregiver's settings of a profile (changeable only while the robot is not moving)."""

    autonomy: Autonomy = Field(Autonomy.BITE, description="step, bite or auto.")
    auto_continue_s: float = Field(
        3.0,
        ge=0.0,
        le=99.0,
        description="Seconds before an automatic go in auto mode (ADA: 3 s; Mealtime Partner 0-99 s).",
    )
    max_rescoops: int = Field(
        3,
        ge=0,
        le=10,
        description="Re-scoops while the spoon check says the scoop is short, before delivering anyway.",
    )
    spoon_threshold: float = Field(
        0.939,
        ge=0.05,
        le=0.99,
        description="Histogram correlation below which the scoop counts as enough food. The paper's 0.5 "
        "needs 63 % of the spoon covered, which no scoop reaches on this spoon camera; 0.939 is where "
        "the fitted regression gives 4.0 g (the paper: 3.2 g a bite without feedback, 4.8 g with).",
    )
    distance_to_mouth_m: float = Field(
        0.02, ge=0.01, le=0.10, description="Where the spoon stops in front of the mouth, m (ADA 1-10 cm)."
    )
    stand_off_m: float = Field(
        0.20,
        ge=0.10,
        le=0.35,
        description="Stand-off pose in front of the mouth, m (the drinking paper: 20 cm).",
    )
    speed_far_mps: float = Field(
        0.15, ge=0.02, le=0.25, description="Spoon speed away from the face, m/s (ADA: 0.15 m/s)."
    )
    speed_near_mps: float = Field(
        0.06,
        ge=0.02,
        le=0.15,
        description="Spoon speed at the face, m/s (ADA: 0.06 m/s; settable 2-15 cm/s).",
    )
    near_face_m: float = Field(
        0.25,
        gt=0.05,  # the slowing band starts farther out than the 5 cm where the speed is speed_near
        le=0.5,
        description="Distance from the mouth inside which the spoon slows toward speed_near, m.",
    )
    scoop_policy: ScoopPolicy = Field(ScoopPolicy.RANDOM, description="random or fixed scoop location.")
    scoop_speed_factor: float = Field(
        0.2, ge=0.05, le=1.0, description="Replay speed of the demonstrated scoop (the feeding paper: 1/5)."
    )
    bite_timeout_s: float = Field(
        20.0, ge=2.0, le=300.0, description="Seconds at the mouth without a bite before the spoon goes back."
    )
    portion: PortionControl = Field(
        PortionControl.OFF,
        description="Portion control: off, 2d, 3d or auto. On, the scoop stops while it is being made "
        "when the spoon camera's estimate reaches bite_grams (the portion-control paper's Eq. 3).",
    )
    bite_grams: float = Field(
        5.0,
        gt=0.0,
        le=50.0,
        description="The bite size portion control scoops to, g (the feeding paper's rice bite is about "
        "4.8 g). A target outside what the spoon holds of the food (its fitted range) is refused.",
    )
    portion_speed_mps: float = Field(
        0.015,
        ge=0.005,
        le=0.05,
        description="Eq. 3's constant scoop speed V with portion control on, m/s (the paper: 10-30 mm/s; "
        "2D is steadier above its 12.6 mm/s crossover, 3D below). The calibration was fitted at 15 mm/s.",
    )
    spoon_tilt: SpoonTilt = Field(
        SpoonTilt.NONE,
        description="Tilt the spoon about its tip at the mouth, for people who cannot take food off a level "
        "spoon: none, after (spoon_tilt_after_s at the mouth) or on_go.",
    )
    spoon_tilt_after_s: float = Field(
        4.0, ge=0.5, le=60.0, description="Seconds at the mouth before the spoon tilts (spoon_tilt = after)."
    )
    spoon_tilt_deg: float = Field(
        25.0, ge=5.0, le=45.0, description="How far the spoon tilts about its tip, degrees (slowly)."
    )
    drink_tilt_step_deg: float = Field(
        10.0, ge=2.0, le=30.0, description="How far one go tilts the cup at the lips, degrees."
    )
    drink_tilt_max_deg: float = Field(
        70.0,
        ge=10.0,
        le=110.0,
        description="The cup never tilts past this, degrees from upright (a go at the maximum is refused).",
    )

    @model_validator(mode="after")
    def _near_not_faster(self) -> MealSettings:
        if self.speed_near_mps > self.speed_far_mps:
            raise ValueError("speed_near_mps must not exceed speed_far_mps (the spoon slows near the face)")
        return self


class SafetyConfig(Strict):
    workspace_min: Vec3 = Field(
        (-0.10, -0.60, 0.005),
        description="Lower corner of the box the spoon must stay in, m, base frame (z: the table top is 0; "
        "the spoon dips into the bowl, whose floor is 6 mm up).",
    )
    workspace_max: Vec3 = Field(
        (0.95, 0.60, 0.80), description="Upper corner of the spoon's box, m, base frame."
    )
    base_keep_away_m: float = Field(
        0.22,
        ge=0.0,
        le=0.5,
        description="Radius around the base's z axis the spoon is kept out of, m "
        "(the feeding paper: near the base the greedy planner falls into joint-limit minima).",
    )
    mouth_max_age_s: float = Field(
        0.6, gt=0.0, le=5.0, description="A mouth estimate older than this is stale: the approach holds, s."
    )
    face_lost_retreat_s: float = Field(
        5.0,
        gt=0.0,
        le=60.0,
        description="Without a fresh mouth estimate this long, the approach retreats, s.",
    )
    motion_timeout_s: float = Field(
        30.0, gt=0.0, le=300.0, description="A single motion that takes longer than this faults, s."
    )
    contact_limit_mouth_n: float = Field(
        1.0,
        gt=0.0,
        le=10.0,
        description="N. Contact force on the person above this, with the tool near the mouth, stops the "
        "arm and backs it off (ADA's limit at the mouth). Applies only where the driver can measure it.",
    )
    contact_limit_free_n: float = Field(
        4.0,
        gt=0.0,
        le=20.0,
        description="N. The same limit away from the mouth (ADA's free-space limit).",
    )
    contact_mouth_zone_m: float = Field(
        0.10,
        gt=0.0,
        le=0.5,
        description="m. Within this distance of the mouth estimate the mouth's contact limit applies.",
    )
    stall_s: float = Field(3.0, gt=0.0, le=60.0, description="No progress for this long = stalled motion, s.")

    @model_validator(mode="after")
    def _box_not_inverted(self) -> SafetyConfig:
        raise_problems(
            [
                (
                    f"workspace_min[{axis}]",
                    f"{low} must be below workspace_max[{axis}] ({high}): the box would be empty",
                )
                for axis, (low, high) in enumerate(zip(self.workspace_min, self.workspace_max, strict=True))
                if not low < high
            ]
        )
        return self

    def outside(self, point: Sequence[float]) -> str | None:
        """Why ``point`` (m, base frame) is not where the spoon may be, or None when it may."""
        for axis, (value, low, high) in enumerate(
            zip(point, self.workspace_min, self.workspace_max, strict=True)
        ):
            if not low <= value <= high:
                return (
                    f"{_vec(point)} is outside the workspace on axis {'xyz'[axis]} "
                    f"(safety.workspace_min[{axis}] {low} to safety.workspace_max[{axis}] {high})"
                )
        radial = math.hypot(point[0], point[1])
        if radial < self.base_keep_away_m:
            return (
                f"{_vec(point)} is {radial:.3f} m from the base axis, inside "
                f"safety.base_keep_away_m ({self.base_keep_away_m} m)"
            )
        return None


class BowlPoses(Strict):
    """Another bowl on the table that the spoon scoops from ("feed me the peas"), taught as the feeding
    bowl is. Its place is the taught pose, not the workspace camera's estimate: a scoop needs the food's
    surface to a few millimetres, which a bowl's segmentation centroid does not give."""

    name: str = Field(
        min_length=1, max_length=40, description='What the object table calls it: "bowl of peas".'
    )
    food: str = Field(
        min_length=1, max_length=40, pattern=r"^[a-z][a-z ]*$", description='The food in it, as said: "peas".'
    )
    scoop_center: Vec3 = Field(description="Centre of the scoop area, m (for peas: 4 mm under the top peas).")
    scoop_rectangle_m: tuple[float, float] = Field(
        (0.016, 0.01), description="Scoop area, long side by short side, m, along the spoon's heading."
    )
    food_depth_m: float = Field(
        0.008,
        ge=0.0,
        le=0.05,
        description="How far the scoop may follow the food down as the bowl empties, m.",
    )
    spoon_threshold: float | None = Field(
        None,
        gt=0.0,
        lt=1.0,
        description="The spoon check's enough-food correlation for this food (meal.spoon_threshold is "
        "fitted for rice and peanuts); more/less move it as they move the meal's. None: the meal's.",
    )
    grams_line: tuple[float, float] | None = Field(
        None,
        description="The spoon check's correlation -> grams line for this food (intercept g, slope g per "
        "unit); None: vision.spoon's (rice and peanuts).",
    )
    above: Vec3 = Field(description="Spoon position above the bowl, m.")
    above_quaternion: Quat = Field(
        description="Level, at this bowl's scoop heading: the demonstrated scoop is turned by the yaw "
        "between it and poses.above_bowl_quaternion (the heading it was recorded at)."
    )

    @model_validator(mode="after")
    def _shapes(self) -> BowlPoses:
        problems = [
            (f"scoop_rectangle_m[{i}]", f"{side} must be a positive length (m)")
            for i, side in enumerate(self.scoop_rectangle_m)
            if side <= 0.0
        ]
        norm = math.sqrt(sum(c * c for c in self.above_quaternion))
        if abs(norm - 1.0) > 1e-3:
            problems.append(
                ("above_quaternion", f"must be a unit quaternion (x, y, z, w); its norm is {norm:.4g}")
            )
        raise_problems(problems)
        return self


# The sim's second bowl (python -m sim.taught_poses prints it).
SIM_SECOND_BOWL = BowlPoses(
    name="bowl of peas",
    food="peas",
    scoop_center=(0.14, -0.29, 0.03132),
    scoop_rectangle_m=(0.016, 0.01),
    food_depth_m=0.008,
    spoon_threshold=0.985,
    grams_line=(24.291, -23.612),
    above=(0.14, -0.29, 0.15),
    above_quaternion=(0.0, 0.0, 0.5, 0.86603),
)


class PosesConfig(Strict):
    """Taught positions in the base frame (Obi's Teach button): where things are on this table.

    The defaults are the sim's table (``python -m sim.taught_poses`` prints them); a real table is taught
    anew.
    """

    home_joints: tuple[float, ...] = Field(
        (0.06064, -0.63548, 0.07653, -2.6588, 0.05051, 2.02421, 0.88553),
        description="Resting joint angles, rad: spoon level above the table, clear of bowl and person.",
    )
    bowl_scoop_center: Vec3 = Field(
        (0.45, -0.20, 0.01636), description="Centre of the scoop area on the food surface, m."
    )
    scoop_rectangle_m: tuple[float, float] = Field(
        (0.06, 0.03), description="Scoop area, long side by short side, m (the feeding paper: 6 cm x 3 cm)."
    )
    scoop_rectangle_yaw_rad: float = Field(
        -1.5708,
        description="Direction of the scoop area's long side from base x, rad: along the scoop's drag.",
    )
    food_depth_m: float = Field(
        0.005,
        ge=0.0,
        le=0.05,
        description="How far the scoop may follow the food surface down as the bowl empties, m: rice "
        "does not fill the holes scoops leave. 5 mm keeps the spoon off the sim bowl's floor.",
    )
    scoop_deeper_m: float = Field(
        0.0025, ge=0.0, le=0.01, description="Each short scoop lowers the next scoop point by this much, m."
    )
    above_bowl: Vec3 = Field((0.45, -0.20, 0.15), description="Spoon position above the bowl, m.")
    above_bowl_quaternion: Quat = Field(
        (0.0, 0.0, -0.70711, 0.70711),
        description="Spoon orientation above the bowl: level, at the scoop's yaw.",
    )
    spoon_calibration: Vec3 = Field(
        (0.35, 0.30, 0.10),
        description="Spoon position over the light table for the empty-spoon calibration, m.",
    )
    spoon_calibration_quaternion: Quat = Field(
        (0.0, 0.0, 0.70711, 0.70711),
        description="Level, pointing +y: the spoon camera then sees only the table behind the spoon.",
    )
    delivery_fallback: Vec3 = Field(
        (0.72, 0.10, 0.40),
        description="Taught mouth position, used when no face is seen at the start of a bite, m. The "
        "spoon comes to it from the robot's side, so it must be in the workspace with its stand-off and "
        "approach poses, and in front of the person (inputs.speech.person_facing) toward the robot.",
    )
    bowls: tuple[BowlPoses, ...] = Field(
        (SIM_SECOND_BOWL,),
        max_length=8,
        description="The other bowls the spoon scoops from, each with its food and taught poses; the "
        "feeding bowl above (bowl_scoop_center, above_bowl) stays the one a meal scoops from by default.",
    )

    @model_validator(mode="after")
    def _shapes(self) -> PosesConfig:
        problems = [
            (f"scoop_rectangle_m[{i}]", f"{side} must be a positive length (m)")
            for i, side in enumerate(self.scoop_rectangle_m)
            if side <= 0.0
        ]
        for name in ("above_bowl_quaternion", "spoon_calibration_quaternion"):
            norm = math.sqrt(sum(c * c for c in getattr(self, name)))
            if abs(norm - 1.0) > 1e-3:
                problems.append((name, f"must be a unit quaternion (x, y, z, w); its norm is {norm:.4g}"))
        foods = [bowl.food for bowl in self.bowls]
        for i, food in enumerate(foods):
            if food in foods[:i]:
                problems.append((f"bowls[{i}].food", f"{food!r} is in two bowls: say which bowl is which"))
        raise_problems(problems)
        return self


class SpoonVisionConfig(Strict):
    """The spoon check, fitted on 432 rendered sim images (bench/fit_spoon.py prints the fit)."""

    hist_bins: int = Field(
        30,
        ge=2,
        le=180,
        description="H-channel histogram bins. 30, not 180: the blue spoon's hue sits on a 180-bin edge, "
        "and shading alone then moved the empty spoon's correlation from 1.0 down to 0.52.",
    )
    grams_intercept: float = Field(
        55.274, description="Linear regression correlation -> grams: intercept, g."
    )
    grams_slope: float = Field(
        -54.610, description="Linear regression correlation -> grams: slope, g per unit."
    )
    empty_logit_intercept: float = Field(
        -542.094, description="Logistic 'spoon is empty' on the correlation."
    )
    empty_logit_slope: float = Field(
        543.769, description="Logistic slope; empty when p > 0.5 (corr > 0.9969)."
    )
    check_frames: int = Field(3, ge=1, le=20, description="Spoon frames whose median decides one check.")


class MouthTrackerConfig(Strict):
    """The mouth track (feedd.vision.mouth_tracker): a constant-velocity Kalman filter of the scene
    camera's mouth, predicted forward to each control tick so the spoon aims where the mouth is."""

    measurement_std_m: float = Field(
        0.004,
        gt=0.0,
        le=0.05,
        description="Per-axis std of one mouth measurement, m (pixel and depth jitter).",
    )
    acceleration_std_mps2: float = Field(
        0.3,
        gt=0.0,
        le=20.0,
        description="Per-axis std of the head's acceleration, m/s^2: larger follows a lean sooner, "
        "smaller smooths more (a lean toward the spoon peaks near 0.4 m/s^2; 0.3 had the smallest worst "
        "error at arrival of 0.1-3 on sim seeds 1-2: bench/bench_tracking.py --try).",
    )
    gate_sigma: float = Field(
        4.0,
        ge=2.0,
        le=20.0,
        description="A mouth farther than this many std from the prediction is an outlier and does not "
        "move the spoon (4: 0.1 % of good measurements).",
    )
    gate_min_m: float = Field(
        0.03, ge=0.0, le=0.2, description="An outlier is also at least this far from the prediction, m."
    )
    gate_max_m: float = Field(
        0.06,
        ge=0.0,
        le=0.5,
        description="A mouth farther than this from the prediction is always an outlier, m: a jump that "
        "large is taken only when a second frame agrees with it.",
    )
    max_extrapolation_s: float = Field(
        0.35,
        ge=0.0,
        le=1.0,
        description="The mouth is moved along its velocity for at most this long past its last frame, s: "
        "with the face lost it holds instead of sailing on.",
    )
    lead_s: float = Field(
        0.0,
        ge=0.0,
        le=0.5,
        description="The approach aims where the mouth will be this long after the tick, s (0: at the "
        "tick; the motion reaches a moving goal within the tick it is computed for).",
    )


class PortionVisionConfig(Strict):
    """Portion control's spoon geometry and rates (the calibrations per food: feedd/data/portion_*.json)."""

    rate_hz: float = Field(
        30.0,
        gt=0.0,
        le=60.0,
        description="Spoon camera rate while a portion-controlled scoop is made, Hz (the paper: 2D at "
        "60 Hz, 3D at 10 Hz; each frame is also a render in the sim).",
    )
    max_frame_age_s: float = Field(
        0.3,
        gt=0.0,
        le=2.0,
        description="With no new spoon frame for this long the scoop stops where it is, s: it must not "
        "go on scooping blind past the target.",
    )
    cylinder_center_in_tool: Vec3 = Field(
        (0.001, 0.0, 0.008),
        description="Eq. 6's cylinder around the spoon head: its centre in the tool frame, m.",
    )
    cylinder_radius_m: float = Field(0.024, gt=0.0, le=0.2, description="Eq. 6's cylinder radius, m.")
    cylinder_height_m: float = Field(0.024, gt=0.0, le=0.2, description="Eq. 6's cylinder height, m.")
    heaped_relief_m: float = Field(
        0.015,
        gt=0.0,
        le=0.2,
        description="auto: food whose relief around the scoop point (scene depth) exceeds this is a heap "
        "and goes to 3D, m (the spoon's bowl is about 1 cm deep).",
    )
    crossover_speed_mps: float = Field(
        0.0126, gt=0.0, le=0.1, description="auto: 2D above this scoop speed, 3D below (the paper's Fig. 7)."
    )


class VisionConfig(Strict):
    spoon: SpoonVisionConfig = SpoonVisionConfig()
    portion: PortionVisionConfig = PortionVisionConfig()
    mouth_tracker: MouthTrackerConfig = MouthTrackerConfig()
    mouth_pixel: MouthPixel = Field(
        MouthPixel.GOLDEN_RATIO,
        description="Where the mouth is in the face: golden_ratio (the drinking paper: 1/2 of the face box's "
        "width, 7/9 of its height) or lips (the speech paper: the centroid of dlib's lip landmarks; needs "
        "pip install 'feedd[lips]', and the daemon refuses to start without it).",
    )
    scene_rate_hz: float = Field(
        5.0, ge=0.0, le=60.0, description="Scene camera rate while tracking the mouth, Hz."
    )
    spoon_rate_hz: float = Field(10.0, ge=0.0, le=60.0, description="Spoon camera rate while checking, Hz.")


class StoreConfig(Strict):
    data_dir: str = Field("~/.local/share/feedd", description="Where the meal log (SQLite) lives.")


class ApiConfig(Strict):
    host: str = Field("127.0.0.1", description="Bind address; a non-loopback bind needs tokens.")
    port: int = Field(8000, ge=0, le=65535)
    viewer_tokens: tuple[str, ...] = ()
    operator_tokens: tuple[str, ...] = ()
    cors_origins: tuple[str, ...] = ()
    allowed_origins: tuple[str, ...] = Field(
        (),
        description="Origins (scheme://host:port) besides the dashboard's own that may command the API; "
        "a browser page of any other origin is refused, so a web page cannot move the arm.",
    )
    allowed_hosts: tuple[str, ...] = Field(
        (),
        description="Host header values besides the bind address and localhost that the API answers "
        "(e.g. the name of a reverse proxy); any other is refused, against DNS rebinding.",
    )

    @model_validator(mode="after")
    def _long_tokens_off_loopback(self) -> ApiConfig:
        if is_loopback_host(self.host):
            return self
        raise_problems(
            [
                (
                    f"{kind}[{i}]",
                    f"a token of {len(token)} characters is guessable; api.host {self.host!r} is "
                    f"reachable from other machines, so tokens need at least {MIN_REMOTE_TOKEN_CHARS}",
                )
                for kind in ("operator_tokens", "viewer_tokens")
                for i, token in enumerate(getattr(self, kind))
                if len(token) < MIN_REMOTE_TOKEN_CHARS
            ]
        )
        return self


class DrinkConfig(Strict):
    """The drink flow's geometry (the drinking paper)."""

    standoff_m: float = Field(
        0.20, ge=0.10, le=0.35, description="The cup waits this far in front of the mouth before the lips, m."
    )
    waypoint_spacing_m: float = Field(
        0.02, ge=0.005, le=0.05, description="Upright-carry waypoints every this far, m (the paper: 2 cm)."
    )
    tilt_speed_dps: float = Field(
        8.0, ge=1.0, le=30.0, description="How fast the cup tilts on its orbit about the rim, degrees/s."
    )
    grasp_width_tolerance_m: float = Field(
        0.004,
        ge=0.0005,
        le=0.03,
        description="A grasp is square when the fingers close to the cup's diameter (from its rim tool "
        "frame) within this, m; narrower or wider, the cup is let go and taken again. 4 mm fits the "
        "sim's rigid straight cup; widen it for a tapered or soft cup.",
    )
    hand_turned: bool = Field(
        False,
        description="Hold the cup with the hand turned half a turn about its approach axis, taking it "
        "coming in 90 degrees further round (near the face's heading). On the Panda the tilt then runs "
        "on the wrist and joint 7 stays inside its range through 70 degrees; with the driver's CUP_RIM "
        "grasp (false) and rim_azimuth_deg 0 joint 7 meets its limit at 45-50 degrees and the shoulder "
        "swings to hold the rim (rim_azimuth_deg 45, the default, avoids it without turning the hand). "
        "Off by default: in the sim's table layout the turned hand sweeps the bottle.",
    )
    rim_azimuth_deg: float = Field(
        45.0,
        ge=-90.0,
        le=90.0,
        description="Which point of the rim goes to the lips, degrees round the cup from the point "
        "opposite the palm (the driver's CUP_RIM), counter-clockwise seen from above. The grasp is the "
        "same; at the face the hand is turned this much to the side. On the Panda at 0 the tilt turns "
        "joint 7 into its limit at 45-50 degrees; at 40-70 about half the arm's postures at the lips "
        "tilt 70 degrees with the shoulder and elbow still (bench/bench_tilt_reach.py), none at 0. "
        "With hand_turned, which was measured at 0, set this to 0.",
    )
    ready_posture: tuple[float, ...] = Field(
        (-0.40, -0.58, 0.07, -2.87, 2.17, 2.11, -1.66),
        description="Joint angles, rad, the arm's null space leans to on its way to the drink's ready "
        "pose when hand_turned: it picks the wrist posture that the grasp, the carry and the tilt all "
        "stay in (from home the arm otherwise takes one whose joint 6 meets its limit at the face). "
        "One angle per joint of the arm.",
    )


class GiveConfig(Strict):
    """The give flow's hand-over (the speech paper: 300 mm down, then forward to 250 mm from the body)."""

    handover_down_m: float = Field(0.30, ge=0.0, le=0.5, description="Down from the lift pose, m.")
    handover_from_body_m: float = Field(
        0.25, ge=0.15, le=0.5, description="The object is held this far in front of the body, m."
    )
    lift_m: float = Field(0.12, ge=0.03, le=0.3, description="Lift above the table after the grasp, m.")


class Config(Strict):
    driver: DriverConfig = DriverConfig()
    control: ControlConfig = ControlConfig()
    meal: MealSettings = MealSettings()
    safety: SafetyConfig = SafetyConfig()
    poses: PosesConfig = PosesConfig()
    vision: VisionConfig = VisionConfig()
    store: StoreConfig = StoreConfig()
    api: ApiConfig = ApiConfig()
    inputs: InputsConfig = InputsConfig()
    drink: DrinkConfig = DrinkConfig()
    give: GiveConfig = GiveConfig()

    @property
    def data_dir(self) -> Path:
        return Path(os.path.expanduser(self.store.data_dir))

    @model_validator(mode="after")
    def _taught_poses_reachable(self) -> Config:
        problems: list[tuple[str, str]] = []
        for name in ("delivery_fallback", "above_bowl", "spoon_calibration", "bowl_scoop_center"):
            why = self.safety.outside(getattr(self.poses, name))
            if why is not None:
                problems.append((f"poses.{name}", why))
        for i, bowl in enumerate(self.poses.bowls):
            for name in ("above", "scoop_center"):
                why = self.safety.outside(getattr(bowl, name))
                if why is not None:
                    problems.append((f"poses.bowls[{i}].{name}", why))
        if not any(path == "poses.delivery_fallback" for path, _ in problems):
            problems += _fallback_delivery_problems(self)
        problems += _bite_size_problems(self)
        raise_problems(problems)
        return self


def _bite_size_problems(config: Config) -> list[tuple[str, str]]:
    """With portion control on, the bite size must be one the spoon holds of the sim's food (its fitted
    range). A driver that names no food is checked when the meal starts, against the food it reports."""
    if config.meal.portion is PortionControl.OFF:
        return []
    from feedd.vision.portion.stored import load_food_portion  # vision is not config's business otherwise

    food = config.driver.settings.get("food", "rice" if config.driver.name == "pybullet" else None)
    if not isinstance(food, str):
        return []
    try:
        stored = load_food_portion(food)
    except ConfigError as err:
        return [("meal.portion", err.message)]
    if stored is None:
        return [("meal.portion", f"no portion calibration for {food}: fit one with bench/fit_portion.py")]
    try:
        stored.check_target(config.meal.bite_grams, portion_mode_of(config.meal.portion))
    except FeeddError as err:
        return [("meal.bite_grams", err.message)]
    return []


def portion_mode_of(portion: PortionControl) -> Any:
    """The estimator a setting asks for (a ``PortionMode``), or None for auto (either may run)."""
    from feedd.vision.portion.control import PortionMode

    return {
        PortionControl.AREA_2D: PortionMode.AREA_2D,
        PortionControl.VOLUME_3D: PortionMode.VOLUME_3D,
    }.get(portion)


def _vec(point: Sequence[float]) -> str:
    return "(" + ", ".join(f"{v:.3f}" for v in point) + ")"


def _fallback_delivery_problems(config: Config) -> list[tuple[str, str]]:
    """The spoon reaches the fallback mouth as it reaches a seen one (feedd.motion.delivery): along the
    horizontal line from the mouth toward the robot base, stopping at the stand-off, then at
    distance_to_mouth. Those poses must be in the workspace, and the line must come from in front of
    the person's face: a mouth taught where the robot would arrive from the side or from behind the
    head puts the face between the spoon and its goal."""
    mouth = config.poses.delivery_fallback
    toward_base = (-mouth[0], -mouth[1])
    norm = math.hypot(*toward_base)
    key = "poses.delivery_fallback"
    if norm < 1e-6:
        return [(key, f"{_vec(mouth)} is above the robot base: there is no approach direction")]
    direction = (toward_base[0] / norm, toward_base[1] / norm)
    problems = []
    facing = config.inputs.speech.person_facing  # horizontal unit vector (its validator makes it so)
    cos_angle = max(-1.0, min(1.0, direction[0] * facing[0] + direction[1] * facing[1]))
    angle = math.degrees(math.acos(cos_angle))
    if angle > MAX_APPROACH_ANGLE_DEG:
        problems.append(
            (
                key,
                f"the spoon would come to this mouth at {angle:.0f} degrees from the way the person faces "
                f"(inputs.speech.person_facing {_vec(facing)}), i.e. from "
                f"{'behind' if angle > 90.0 else 'beside'} the face; a fallback must be in front of the "
                f"person, toward the robot (at most {MAX_APPROACH_ANGLE_DEG:.0f} degrees)",
            )
        )
    for setting in ("stand_off_m", "distance_to_mouth_m"):
        distance = getattr(config.meal, setting)
        pose = (mouth[0] + distance * direction[0], mouth[1] + distance * direction[1], mouth[2])
        why = config.safety.outside(pose)
        if why is not None:
            problems.append((key, f"its delivery pose at meal.{setting} ({distance} m) {why}"))
    return problems


def _key_path(loc: Sequence[int | str]) -> str:
    """``('safety', 'workspace_max', 2)`` -> ``safety.workspace_max[2]``: the key as the file writes it."""
    path = ""
    for part in loc:
        path += f"[{part}]" if isinstance(part, int) else (f".{part}" if path else str(part))
    return path


def _join(prefix: str, relative: str) -> str:
    if not prefix:
        return relative
    return prefix + relative if relative.startswith("[") else f"{prefix}.{relative}"


def _leaf_paths(tree: Mapping[str, Any], prefix: str = "") -> list[str]:
    paths = []
    for key, value in tree.items():
        path = _join(prefix, str(key))
        if isinstance(value, Mapping) and value:
            paths += _leaf_paths(value, path)
        else:
            paths.append(path)
    return paths


class _Sources:
    """Which layer set a key, so an error from an override says where to look (the file is default)."""

    def __init__(self, environ: Mapping[str, str] | None, cli: Mapping[str, Any] | None) -> None:
        self._labels: dict[str, str] = {}
        for key in environ or {}:
            if key.startswith("FEEDD_") and key not in NOT_CONFIG_VARIABLES:
                self._labels[".".join(key[len("FEEDD_") :].lower().split("__"))] = key
        for path in _leaf_paths(cli or {}):
            self._labels[path] = "the command line"

    def of(self, path: str) -> str | None:
        found = None
        for leaf, label in self._labels.items():
            if path == leaf or path.startswith((leaf + ".", leaf + "[")):
                found = label  # the command line was added last: it wins as it does when merging
        return found


def _error_lines(err: ValidationError, prefix: str = "") -> list[tuple[str, str]]:
    lines = []
    for e in err.errors():
        where = _join(prefix, _key_path(e["loc"]))
        problems = e.get("ctx", {}).get("error")
        if isinstance(problems, KeyProblems):
            lines += [(_join(where, path), message) for path, message in problems.problems]
            continue
        msg = "unknown key" if e["type"] == "extra_forbidden" else e["msg"]
        lines.append((where or "(top level)", msg.removeprefix("Value error, ")))
    return lines


def _format_errors(lines: list[tuple[str, str]], origin: str, sources: _Sources | None = None) -> str:
    shown = []
    for path, msg in lines:
        source = sources.of(path) if sources else None
        shown.append(f"{path}: {msg}" + (f" (from {source})" if source else ""))
    return f"invalid configuration ({origin}):\n  " + "\n  ".join(shown)


def _parse_env_value(raw: str) -> Any:
    try:
        return tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        return raw


def env_overrides(environ: Mapping[str, str]) -> dict[str, Any]:
    tree: dict[str, Any] = {}
    for key, raw in environ.items():
        if not key.startswith("FEEDD_") or key in NOT_CONFIG_VARIABLES:
            continue
        path = key[len("FEEDD_") :].lower().split("__")
        node = tree
        for part in path[:-1]:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise ConfigError(f"environment override {key} conflicts with another override")
        node[path[-1]] = _parse_env_value(raw)
    return tree


def _merge(base: dict[str, Any], over: Mapping[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in over.items():
        if isinstance(v, Mapping) and isinstance(out.get(k), dict):
            out[k] = _merge(out[k], v)
        else:
            out[k] = v
    return out


def _validate_lines(model: type[M], data: Mapping[str, Any]) -> tuple[M | None, list[tuple[str, str]]]:
    try:
        # JSON mode: tuples accept lists (TOML has no tuples) while strictness still refuses "5" for 5.
        return model.model_validate_json(json.dumps(data)), []
    except ValidationError as err:
        return None, _error_lines(err)
    except (TypeError, ValueError) as err:  # not representable at all (a TOML date, a circular value)
        return None, [("(top level)", str(err))]


def _validate(model: type[M], data: Mapping[str, Any], origin: str) -> M:
    value, lines = _validate_lines(model, data)
    if value is None:
        raise ConfigError(_format_errors(lines, origin))
    return value


@functools.lru_cache(maxsize=8)
def _declaration(name: str) -> DriverDeclaration:
    return load_driver_declaration(name)  # entry points do not change while the process runs


def _driver_problems(data: Mapping[str, Any]) -> list[tuple[str, str]]:
    """The driver's own checks: its [driver.settings] model and its number of arm joints.

    Run on the raw data, so they are reported together with the model's own errors."""
    driver = data.get("driver", {})
    driver = driver if isinstance(driver, Mapping) else {}
    name = driver.get("name", DriverConfig.model_fields["name"].default)
    if not isinstance(name, str):
        return []  # the model reports driver.name
    try:
        declaration = _declaration(name)
    except ConfigError as err:
        path, _, message = err.message.partition(": ")
        return [(path, message)]
    problems: list[tuple[str, str]] = []
    try:
        driver = fold_composite_parts(driver)
    except ValueError:
        return []  # the model reports it, at driver
    settings = driver.get("settings", {})
    arm_dof = declaration.arm_dof
    if isinstance(settings, Mapping):
        _, lines = _validate_lines(declaration.settings_model, settings)
        problems += [(_join("driver.settings", path), msg) for path, msg in lines]
        if declaration.check_parts is not None:  # a composite: each part's table by its own model
            report = declaration.check_parts(settings)
            problems += [(_join("driver.settings", path), msg) for path, msg in report.problems]
            arm_dof = report.arm_dof
    poses = data.get("poses", {})
    home = poses.get("home_joints") if isinstance(poses, Mapping) else None
    if home is None:
        home = PosesConfig.model_fields["home_joints"].default
    if arm_dof is not None and isinstance(home, list | tuple) and len(home) != arm_dof:
        problems.append(
            ("poses.home_joints", f"{len(home)} joint angles, but the {name} arm has {arm_dof} joints")
        )
    return problems


def parse_config(
    data: Mapping[str, Any], origin: str = "config", *, sources: _Sources | None = None
) -> Config:
    """Validate raw config data (as read from TOML, overrides merged in): the one validation path."""
    config, lines = _validate_lines(Config, data)
    lines += _driver_problems(data)
    if config is None or lines:
        raise ConfigError(_format_errors(lines, origin, sources))
    return config


def parse_meal_settings(data: Mapping[str, Any], origin: str = "settings") -> MealSettings:
    """A profile's settings, validated like the config file (strict, errors name the key)."""
    return _validate(MealSettings, data, origin)


def read_config_file(path: Path) -> dict[str, Any]:
    """The TOML table in ``path``; ConfigError with one clear line for anything that is not one."""
    try:
        info = path.stat()
        if not stat.S_ISREG(info.st_mode):
            kind = "a directory" if stat.S_ISDIR(info.st_mode) else "not a regular file"
            raise ConfigError(f"{path}: not a config file ({kind})")
        if info.st_size > MAX_CONFIG_BYTES:
            raise ConfigError(f"{path}: not a config file ({info.st_size} bytes; at most {MAX_CONFIG_BYTES})")
        raw = path.read_bytes()
    except FileNotFoundError:
        raise ConfigError(f"config file not found: {path}") from None
    except OSError as err:
        raise ConfigError(f"{path}: cannot read the config file: {err.strerror or err}") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as err:
        raise ConfigError(
            f"{path}: not a text file (not UTF-8 at byte {err.start}); a config is TOML"
        ) from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{path}: not valid TOML: {err}") from None


def load_config(
    path: Path | None = None,
    environ: Mapping[str, str] | None = None,
    overrides: Mapping[str, Any] | None = None,
) -> Config:
    """Load ``path`` (default: $FEEDD_CONFIG, else config/default.toml), merge the FEEDD_* variables of
    ``environ`` and then ``overrides`` (the command line's flags, as raw config data) on top, and
    validate the result once."""
    environ = os.environ if environ is None else environ
    if path is None and environ.get("FEEDD_CONFIG"):
        path = Path(environ["FEEDD_CONFIG"])
    path = path or DEFAULT_CONFIG_PATH
    # An installed wheel has no config/ folder: the models' defaults are the same values.
    data = {} if path == DEFAULT_CONFIG_PATH and not path.exists() else read_config_file(path)
    merged = _merge(_merge(data, env_overrides(environ)), overrides or {})
    return parse_config(merged, origin=str(path), sources=_Sources(environ, overrides))
