"""The fitted f2D and f3D of one food, as stored in feedd/data/portion_<food>.json (bench/fit_portion.py).

A file holds, per food and spoon camera, the two monotone calibrations (food area in px at the stop ->
grams, food volume in cm^3 at the stop -> grams), the scoop speed they were fitted at, the grams the
fit saw at most (what the spoon holds: a target above it is refused with that range), and how the fit
was made (seeds, scoops, the command). Loading checks every calibration again: a file edited into a
curve that falls is refused with the reason, like a fit would be.
"""

from __future__ import annotations

import functools
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from feedd.errors import BadInput, ConfigError
from feedd.vision.portion.calibration import (
    MonotoneCalibration,
    SpoonRange,
    calibration_from_knots,
    check_target,
    spoon_range,
)
from feedd.vision.portion.control import PortionMode

DATA_DIR = Path(__file__).resolve().parents[2] / "data"


def calibration_path(food: str, data_dir: Path = DATA_DIR) -> Path:
    return data_dir / f"portion_{food}.json"


@dataclass(frozen=True, eq=False)
class FoodPortion:
    """f2D and f3D of one food for one spoon camera, and what the spoon holds of it."""

    food: str
    area_grams: MonotoneCalibration  # f2D: px -> g
    volume_grams: MonotoneCalibration | None  # f3D: cm^3 -> g (None: no depth when it was fitted)
    speed_mps: float  # Eq. 3's V the scoops were fitted at
    capacity_grams: float  # the most the fit's scoops held: the top of a target's range
    camera: tuple[int, int]  # spoon camera width, height it was fitted on

    def calibration(self, mode: PortionMode) -> MonotoneCalibration:
        if mode is PortionMode.VOLUME_3D and self.volume_grams is not None:
            return self.volume_grams
        return self.area_grams

    def spoon_range(self, mode: PortionMode | None = None) -> SpoonRange:
        """The targets this spoon can scoop to: in ``mode``'s calibration, or (None) in both."""
        if mode is None:
            ranges = [
                self.spoon_range(m) for m in PortionMode if m is PortionMode.AREA_2D or self.volume_grams
            ]
            return SpoonRange(max(r.min_grams for r in ranges), min(r.max_grams for r in ranges))
        return spoon_range(self.calibration(mode), self.capacity_grams)

    def check_target(self, target_grams: float, mode: PortionMode | None = None) -> float:
        """``target_grams`` if the spoon holds it; else BadInput (``target_out_of_range``) with the range."""
        return check_target(target_grams, self.spoon_range(mode), self.food)


def parse_food_portion(document: dict[str, Any], source: str) -> FoodPortion:
    """A stored calibration, checked (ConfigError naming the file and the key)."""

    def need(key: str) -> Any:
        if key not in document:
            raise ConfigError(f"{source}: {key} is missing")
        return document[key]

    def curve(key: str, unit: str) -> MonotoneCalibration:
        raw = need(key)
        if not isinstance(raw, dict):
            raise ConfigError(f"{source}: {key} must be an object with x and grams")
        try:
            return calibration_from_knots(raw.get("x", []), raw.get("grams", []), unit)
        except BadInput as exc:
            raise ConfigError(f"{source}: {key}: {exc.message}") from None

    food = need("food")
    speed = need("speed_mps")
    capacity = need("capacity_grams")
    camera = need("camera")
    if not isinstance(food, str) or not food:
        raise ConfigError(f"{source}: food must be a name")
    for key, value in (("speed_mps", speed), ("capacity_grams", capacity)):
        if not isinstance(value, int | float) or not math.isfinite(value) or value <= 0:
            raise ConfigError(f"{source}: {key} must be a positive number")
    if not (isinstance(camera, list) and len(camera) == 2 and all(isinstance(v, int) for v in camera)):
        raise ConfigError(f"{source}: camera must be [width, height]")
    return FoodPortion(
        food=food,
        area_grams=curve("f2d", "px"),
        volume_grams=curve("f3d", "cm3") if document.get("f3d") is not None else None,
        speed_mps=float(speed),
        capacity_grams=float(capacity),
        camera=(camera[0], camera[1]),
    )


@functools.lru_cache(maxsize=16)
def _parse(path: Path, _mtime_ns: int) -> FoodPortion:
    """The file at ``path`` as it was at ``_mtime_ns`` (a refit file is read again)."""
    try:
        document = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as exc:
        raise ConfigError(f"{path}: cannot read the portion calibration ({exc})") from None
    if not isinstance(document, dict):
        raise ConfigError(f"{path}: a portion calibration is a JSON object")
    return parse_food_portion(document, str(path))


def load_food_portion(food: str, data_dir: Path = DATA_DIR) -> FoodPortion | None:
    """The stored f2D / f3D of ``food``, or None when none was fitted for it."""
    path = calibration_path(food, data_dir)
    try:
        mtime = path.stat().st_mtime_ns
    except FileNotFoundError:
        return None
    return _parse(path, mtime)
