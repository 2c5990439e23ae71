"""feedd's configuration: strict pydantic models, loaded from TOML, overridable by FEEDD_* variables.

Strict means an unknown or mistyped key is an error that names its path (``meal.max_rescoops``), and
values are not coerced from strings. Every safety-relevant field states its unit and why its default
is what it is. Environment overrides use double underscores for nesting:
``FEEDD_MEAL__AUTONOMY=auto`` or ``FEEDD_CONTROL__TICK_HZ=60``; the value is read as a TOML value
(``5``, ``true``, ``"auto"``, ``[0.1, 0.2]``) and, failing that, as a plain string.
"""

from __future__ import annotations

import os
import tomllib
from collections.abc import Mapping
from enum import StrEnum
from pathlib import Path
from typing import Any, TypeVar

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from feedd.errors import ConfigError
from feedd.inputs.settings import InputsConfig

DEFAULT_CONFIG_PATH = Path(__file__).resolve().parent.parent / "config" / "default.toml"

Vec3 = tuple[float, float, float]
M = TypeVar("M", bound=BaseModel)
Quat = tuple[float, float, float, float]  # x, y, z, w


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, frozen=True)


class Autonomy(StrEnum):
    STEP = "step"  # every robot motion waits for go (the drinking paper's seven go-gated sub-tasks)
    BITE = "bite"  # one go per bite
    AUTO = "auto"  # auto-continue timers


class ScoopPolicy(StrEnum):
    RANDOM = "random"  # uniform in the scoop rectangle (the feeding paper: more food per bite)
    FIXED = "fixed"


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
        0.1,
        gt=0.0,
        le=1.0,
        description="s. The driver halts the arm when no joint command or heartbeat came this long "
        "(a frozen daemon must not leave a moving arm; ADA aborts after 0.5 s of silence).",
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
        ge=0.05,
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
    stall_s: float = Field(3.0, gt=0.0, le=60.0, description="No progress for this long = stalled motion, s.")


class PosesConfig(Strict):
    """Taught positions in the base frame (Obi's Teach button): where things are on this table.

    The defaults are the sim's table (``python -m sim.world`` prints them); a real table is taught anew.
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
        description="Taught mouth position, used when no face is seen at the start of a bite, m.",
    )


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


class VisionConfig(Strict):
    spoon: SpoonVisionConfig = SpoonVisionConfig()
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

    @property
    def data_dir(self) -> Path:
        return Path(os.path.expanduser(self.store.data_dir))


def _format_errors(err: ValidationError, origin: str) -> str:
    lines = []
    for e in err.errors():
        path = ".".join(str(p) for p in e["loc"]) or "(top level)"
        msg = "unknown key" if e["type"] == "extra_forbidden" else e["msg"]
        lines.append(f"{path}: {msg}")
    return f"invalid configuration ({origin}):\n  " + "\n  ".join(lines)


def _parse_env_value(raw: str) -> Any:
    try:
        return tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        return raw


def env_overrides(environ: Mapping[str, str]) -> dict[str, Any]:
    tree: dict[str, Any] = {}
    for key, raw in environ.items():
        if not key.startswith("FEEDD_") or key in ("FEEDD_CONFIG",):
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


def _validate(model: type[M], data: Mapping[str, Any], origin: str) -> M:
    import json

    try:
        # JSON mode: tuples accept lists (TOML has no tuples) while strictness still refuses "5" for 5.
        return model.model_validate_json(json.dumps(data))
    except ValidationError as err:
        raise ConfigError(_format_errors(err, origin)) from None
    except (TypeError, ValueError) as err:
        raise ConfigError(f"invalid configuration ({origin}): {err}") from None


def parse_config(data: Mapping[str, Any], origin: str = "config") -> Config:
    return _validate(Config, data, origin)


def parse_meal_settings(data: Mapping[str, Any], origin: str = "settings") -> MealSettings:
    """A profile's settings, validated like the config file (strict, errors name the key)."""
    return _validate(MealSettings, data, origin)


def load_config(path: Path | None = None, environ: Mapping[str, str] | None = None) -> Config:
    """Load ``path`` (default: config/default.toml) with FEEDD_* overrides applied on top."""
    environ = os.environ if environ is None else environ
    if path is None and environ.get("FEEDD_CONFIG"):
        path = Path(environ["FEEDD_CONFIG"])
    path = path or DEFAULT_CONFIG_PATH
    try:
        data = tomllib.loads(path.read_text()) if path.exists() or path != DEFAULT_CONFIG_PATH else {}
    except FileNotFoundError:
        raise ConfigError(f"config file not found: {path}") from None
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{path}: not valid TOML: {err}") from None
    return parse_config(_merge(data, env_overrides(environ)), origin=str(path))
