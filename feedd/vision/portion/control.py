"""Scooping to a target: which estimator to trust, the estimate per frame, and Eq. 3's stop.

The paper (Fig. 7) finds 2D better above about 12.6 mm/s (the 3D estimate runs at 10 Hz and stops
late) and 3D better below; and on a heap (the "mountain" experiment) 2D overshoots badly (150 g for
60 g) because an area does not see height, so a heaped food goes to 3D at any speed. 3D needs a depth
frame: without one the estimate falls back to 2D and says so.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum

import numpy as np
from numpy.typing import ArrayLike, NDArray

from feedd.drivers.protocol import FloatArray, Intrinsics
from feedd.errors import BadInput
from feedd.vision.portion.area import SpoonHeadMask, food_area
from feedd.vision.portion.calibration import MonotoneCalibration, SpoonRange, check_target, spoon_range
from feedd.vision.portion.volume import EmptySpoonCloud, food_volume


class PortionMode(StrEnum):
    AREA_2D = "2d"
    VOLUME_3D = "3d"


@dataclass(frozen=True)
class PortionParams:
    """Settings of portion control (flat, to map from config)."""

    # The paper's crossover of Fig. 7: above it 2D has the lower spread, below it 3D.
    crossover_speed_mps: float = 0.0126
    # The food's relief around the scoop point (scene depth) above which it is a heap: 3D. A spoon's
    # bowl is about 1 cm deep, so relief beyond 1.5 cm puts more food above the spoon than its area says.
    heaped_relief_m: float = 0.015
    # Relief is measured between these percentiles of the food surface's height, robust to a stray grain.
    relief_percentiles: tuple[float, float] = (5.0, 95.0)


@dataclass(frozen=True)
class ModeChoice:
    mode: PortionMode
    reason: str


def choose_mode(scoop_speed_mps: float, heaped: bool, params: PortionParams | None = None) -> ModeChoice:
    """2D or 3D by the paper's findings: 3D for a heap at any speed, else by the speed crossover."""
    params = params or PortionParams()
    if not (math.isfinite(scoop_speed_mps) and scoop_speed_mps > 0.0):
        raise BadInput(f"scoop speed must be a positive number of m/s, got {scoop_speed_mps!r}")
    crossover_mm = 1000.0 * params.crossover_speed_mps
    speed_mm = 1000.0 * scoop_speed_mps
    if heaped:
        return ModeChoice(
            PortionMode.VOLUME_3D, "the food is heaped: an area does not see its height (the mountain case)"
        )
    if scoop_speed_mps > params.crossover_speed_mps:
        return ModeChoice(
            PortionMode.AREA_2D, f"scoop at {speed_mm:.1f} mm/s, above the {crossover_mm:.1f} mm/s crossover"
        )
    return ModeChoice(
        PortionMode.VOLUME_3D,
        f"scoop at {speed_mm:.1f} mm/s, at or below the {crossover_mm:.1f} mm/s crossover",
    )


def food_is_heaped(surface_heights_m: ArrayLike, params: PortionParams | None = None) -> bool:
    """Whether the food around the scoop point is a heap: its relief (from the scene camera's depth,
    heights above the table in m, NaN where not food) exceeds ``heaped_relief_m``."""
    params = params or PortionParams()
    heights = np.asarray(surface_heights_m, dtype=np.float64).reshape(-1)
    heights = heights[np.isfinite(heights)]
    if heights.size == 0:
        return False
    low, high = np.percentile(heights, params.relief_percentiles)
    return bool(high - low > params.heaped_relief_m)


def scoop_speed(estimate: float, threshold: float, cruise_speed_mps: float) -> float:
    """Eq. 3: the constant speed V while the estimate is below the threshold, then 0 (stop and lift).

    Stops at estimate >= threshold, as Eq. 5 and 7 state the stop condition."""
    return 0.0 if estimate >= threshold else cruise_speed_mps


@dataclass(frozen=True)
class PortionEstimate:
    requested: PortionMode
    mode: PortionMode  # the estimator that gave this estimate
    reason: str  # why that one (the choice, or the fallback)
    measure: float  # food area (px) in 2D, food volume (cm^3) in 3D
    grams: float


def portion_reached(estimate: PortionEstimate, target_grams: float) -> bool:
    """Eq. 5 / Eq. 7 in grams: f(A_t) >= m_d is A_t >= A_d = f^-1(m_d) for a strictly increasing f and
    a target inside its range; in grams the test holds across a 2D fallback in the middle of a scoop."""
    return estimate.grams >= target_grams


@dataclass(frozen=True, eq=False)
class PortionEstimator:
    """Both estimators of one spoon, food and camera, calibrated; ``volume`` is None without depth."""

    area: SpoonHeadMask
    area_grams: MonotoneCalibration  # f2D
    volume: EmptySpoonCloud | None = None
    volume_grams: MonotoneCalibration | None = None  # f3D

    def estimate(
        self, rgb: NDArray[np.uint8], depth: NDArray[np.float32] | None, choice: ModeChoice
    ) -> PortionEstimate:
        """The food on the spoon in this frame, by the chosen mode, or by 2D when 3D cannot run.

        3D falls back to 2D, and says why, when the frame has no depth, when this spoon has no
        empty-spoon cloud or f3D, or when the depth has too few points in the spoon cylinder.
        """
        if choice.mode is PortionMode.VOLUME_3D:
            fallback = self._why_no_3d(depth)
            if fallback is None:
                assert depth is not None and self.volume is not None and self.volume_grams is not None
                try:
                    volume = food_volume(depth, self.volume)
                except BadInput as exc:
                    fallback = f"3D could not measure this frame ({exc.message}): fell back to 2D"
                else:
                    return PortionEstimate(
                        choice.mode, choice.mode, choice.reason, volume, self.volume_grams.grams(volume)
                    )
            area = float(food_area(rgb, self.area))
            return PortionEstimate(
                choice.mode, PortionMode.AREA_2D, fallback, area, self.area_grams.grams(area)
            )
        area = float(food_area(rgb, self.area))
        return PortionEstimate(choice.mode, choice.mode, choice.reason, area, self.area_grams.grams(area))

    def _why_no_3d(self, depth: NDArray[np.float32] | None) -> str | None:
        if depth is None:
            return "no depth frame from the spoon camera: fell back to 2D"
        if self.volume is None or self.volume_grams is None:
            return "no empty-spoon cloud or volume calibration for this spoon: fell back to 2D"
        return None

    def spoon_range(self, mode: PortionMode, capacity_grams: float | None = None) -> SpoonRange:
        calibration = self.volume_grams if mode is PortionMode.VOLUME_3D else self.area_grams
        return spoon_range(calibration or self.area_grams, capacity_grams)

    def stop_threshold(
        self,
        target_grams: float,
        mode: PortionMode,
        capacity_grams: float | None = None,
        food: str = "this food",
    ) -> float:
        """A_d or V_d for a target bite, after refusing a target the spoon cannot hold (with its range)."""
        check_target(target_grams, self.spoon_range(mode, capacity_grams), food)
        calibration = self.volume_grams if mode is PortionMode.VOLUME_3D else self.area_grams
        return (calibration or self.area_grams).threshold_for(target_grams)


@dataclass
class PortionWatch:
    """Eq. 3 over the spoon frames of one scoop: estimate each, stop at the first that reaches the target.

    Pure bookkeeping around ``PortionEstimator.estimate`` (the flow runs ``estimate`` off the event loop
    and stops the scoop's goal when ``reached`` says so). It keeps what the scoop's results report: the
    estimate at the stop, the frame it came from, and the first 2D fallback's reason.
    """

    estimator: PortionEstimator
    choice: ModeChoice
    target_grams: float
    # Seconds into the scoop before which no estimate stops it: a spoon that dips in tip first holds
    # nothing until its bowl is under the food, while the food around it already hides the bowl's
    # pixels and fills the cylinder (measured in the sim: 40 % of the head "covered" on shading and
    # rice around an empty spoon). The paper's skimmer is dragged flat; this is its insertion phase.
    armed_from_s: float = 0.0
    # ... and after which none does (the scoop's lift: the spoon keeps what it has, tilted differently).
    armed_until_s: float = math.inf
    last: PortionEstimate | None = None
    last_stamp: float | None = None  # the frame of the latest estimate (clock time)
    crossed_stamp: float | None = None  # the frame whose estimate reached the target
    frames: int = 0
    fallback: str = ""  # why 3D fell back to 2D (the first time), "" when it did not

    def estimate(self, rgb: NDArray[np.uint8], depth: NDArray[np.float32] | None) -> PortionEstimate:
        return self.estimator.estimate(rgb, depth, self.choice)

    def reached(self, estimate: PortionEstimate, stamp: float, scoop_time_s: float) -> bool:
        """Record one frame's estimate (taken ``scoop_time_s`` into the scoop); True (once) when it
        reaches the target with the scoop past its insertion: stop the scoop now."""
        self.frames += 1
        self.last, self.last_stamp = estimate, stamp
        if estimate.mode is not estimate.requested and not self.fallback:
            self.fallback = estimate.reason
        armed = self.armed_from_s <= scoop_time_s <= self.armed_until_s
        if armed and self.crossed_stamp is None and portion_reached(estimate, self.target_grams):
            self.crossed_stamp = stamp
            return True
        return False

    def stale(self, now: float, max_age_s: float, started: float) -> bool:
        """No frame for longer than ``max_age_s``: the scoop must not go on blind."""
        since = started if self.last_stamp is None else self.last_stamp
        return now - since > max_age_s

    @property
    def mode_used(self) -> PortionMode:
        return self.choice.mode if self.last is None else self.last.mode


def surface_heights_near(
    depth: NDArray[np.float32],
    intrinsics: Intrinsics,
    camera_pose: FloatArray,
    point_xy: ArrayLike,
    radius_m: float,
) -> FloatArray:
    """Heights (base z, m) of the surface a depth camera sees within ``radius_m`` of ``point_xy``
    (base frame): the food's relief round the scoop point, for ``food_is_heaped``."""
    z = np.asarray(depth, dtype=np.float64)
    rows, cols = np.nonzero(np.isfinite(z) & (z > 0.0))
    zs = z[rows, cols]
    optical = np.column_stack(
        [(cols - intrinsics.cx) * zs / intrinsics.fx, (rows - intrinsics.cy) * zs / intrinsics.fy, zs]
    )
    pose = np.asarray(camera_pose, dtype=np.float64)
    base = optical @ pose[:3, :3].T + pose[:3, 3]
    near = np.hypot(*(base[:, :2] - np.asarray(point_xy, dtype=np.float64)).T) <= radius_m
    return np.asarray(base[near, 2], dtype=np.float64)
