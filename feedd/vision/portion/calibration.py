"""Monotone calibrations f2D and f3D: food area (px) or volume (cm^3) -> grams, and back.

The paper assumes both are strictly increasing, hence invertible (A_d = f2D^-1(m_d), V_d = f3D^-1(m_d)),
and checks it from trials at several thresholds (Tables 1 and 2: mean grams rise with the threshold).
``fit_monotone`` makes the same check before it fits: trials are grouped by threshold (or, when every
x differs, into runs of neighbours), and a mean that falls from one group to the next by more than
the noise allows refuses the data, naming where. The fit is isotonic (pool-adjacent-violators, in
numpy: scikit-learn is not a dependency), kept strictly increasing by pooling ties, and evaluated by
linear interpolation between the pooled groups, anchored at (0, 0): an empty spoon weighs nothing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from feedd.drivers.protocol import FloatArray
from feedd.errors import BadInput

NOT_MONOTONE = "calibration_not_monotone"
TOO_FEW = "calibration_too_few_points"
OUT_OF_RANGE = "target_out_of_range"


@dataclass(frozen=True)
class MonotoneFitParams:
    # A drop between neighbouring groups' means is noise when it is within this many standard errors
    # of the difference, plus ``noise_grams`` (a scale's resolution and the food's lumpiness).
    z: float = 2.0
    noise_grams: float = 0.1
    # When no x repeats, this many neighbours (sorted by x) form one group.
    group_size: int = 3
    min_groups: int = 2


@dataclass(frozen=True, eq=False)
class MonotoneCalibration:
    """A strictly increasing piecewise-linear map x -> grams through ``knots_x`` -> ``knots_grams``."""

    knots_x: FloatArray
    knots_grams: FloatArray
    unit: str  # "px" or "cm3", for messages

    @property
    def max_grams(self) -> float:
        return float(self.knots_grams[-1])

    @property
    def max_x(self) -> float:
        return float(self.knots_x[-1])

    def grams(self, x: float) -> float:
        """f(x); held at the last knot above the calibrated range (no extrapolation)."""
        return float(np.interp(max(0.0, x), self.knots_x, self.knots_grams))

    def threshold_for(self, grams: float) -> float:
        """f^-1(grams): the area or volume A_d / V_d at which to stop for ``grams``.

        Raises BadInput (code ``target_out_of_range``) outside (0, max calibrated grams].
        """
        if not (math.isfinite(grams) and 0.0 < grams <= self.max_grams):
            raise BadInput(
                f"a target of {grams:g} g is outside this calibration's range, "
                f"0-{self.max_grams:.2f} g (up to {self.max_x:.4g} {self.unit})",
                code=OUT_OF_RANGE,
            )
        return float(np.interp(grams, self.knots_grams, self.knots_x))

    def as_config(self) -> dict[str, list[float] | str]:
        """What to store per food and camera; ``calibration_from_knots`` reads it back."""
        return {"x": self.knots_x.tolist(), "grams": self.knots_grams.tolist(), "unit": self.unit}


def calibration_from_knots(x: ArrayLike, grams: ArrayLike, unit: str) -> MonotoneCalibration:
    """A stored calibration, checked: finite, the same length, both strictly increasing from >= 0."""
    kx = np.asarray(x, dtype=np.float64).reshape(-1)
    kg = np.asarray(grams, dtype=np.float64).reshape(-1)
    if kx.size < 2 or kx.size != kg.size or not (np.all(np.isfinite(kx)) and np.all(np.isfinite(kg))):
        raise BadInput(
            "a calibration needs at least two finite (x, grams) knots of equal count", code=TOO_FEW
        )
    if kx[0] < 0.0 or kg[0] < 0.0 or np.any(np.diff(kx) <= 0.0) or np.any(np.diff(kg) <= 0.0):
        raise BadInput(
            "a stored calibration's x and grams must both rise strictly from >= 0", code=NOT_MONOTONE
        )
    return MonotoneCalibration(kx, kg, unit)


def _groups(x: FloatArray, y: FloatArray, group_size: int, min_groups: int) -> list[tuple[float, FloatArray]]:
    values, counts = np.unique(x, return_counts=True)
    if counts.max() > 1:
        return [(float(v), y[x == v]) for v in values]
    order = np.argsort(x)
    # Few trials: each its own group, so a short calibration still has the groups it needs.
    size = max(1, min(group_size, x.size // max(1, min_groups)))
    return [(float(x[order[i : i + size]].mean()), y[order[i : i + size]]) for i in range(0, x.size, size)]


def _pool_adjacent_violators(levels: FloatArray, weights: FloatArray) -> list[list[int]]:
    """Indices of the blocks of the isotonic (weighted least squares, non-decreasing) fit, pooling ties
    too so the fitted levels rise strictly."""
    blocks: list[list[int]] = []
    block_level: list[float] = []
    block_weight: list[float] = []
    for i, (level, weight) in enumerate(zip(levels, weights, strict=True)):
        blocks.append([i])
        block_level.append(float(level))
        block_weight.append(float(weight))
        while len(blocks) > 1 and block_level[-2] >= block_level[-1]:
            w = block_weight[-2] + block_weight[-1]
            block_level[-2] = (block_level[-2] * block_weight[-2] + block_level[-1] * block_weight[-1]) / w
            block_weight[-2] = w
            blocks[-2].extend(blocks.pop())
            block_level.pop()
            block_weight.pop()
    return blocks


def fit_monotone(
    x: ArrayLike, grams: ArrayLike, unit: str = "px", params: MonotoneFitParams | None = None
) -> MonotoneCalibration:
    """f: x (food area in px or volume in cm^3 at the stop) -> grams weighed, from trials.

    Raises BadInput with code ``calibration_not_monotone`` when the grams fall with x beyond noise
    (the message names the two groups), and ``calibration_too_few_points`` without enough data.
    """
    params = params or MonotoneFitParams()
    xs = np.asarray(x, dtype=np.float64).reshape(-1)
    ys = np.asarray(grams, dtype=np.float64).reshape(-1)
    if xs.size != ys.size:
        raise BadInput(f"got {xs.size} x values for {ys.size} weights", code=TOO_FEW)
    if xs.size == 0 or not (np.all(np.isfinite(xs)) and np.all(np.isfinite(ys))):
        raise BadInput("calibration data must be non-empty finite numbers", code=TOO_FEW)
    if np.any(xs < 0.0) or np.any(ys < 0.0):
        raise BadInput("areas, volumes and grams cannot be negative", code=TOO_FEW)
    groups = _groups(xs, ys, params.group_size, params.min_groups)
    if len(groups) < params.min_groups:
        raise BadInput(
            f"need trials at {params.min_groups} or more different {unit} values, got {len(groups)}",
            code=TOO_FEW,
        )

    means = np.array([g.mean() for _, g in groups])
    counts = np.array([g.size for _, g in groups], dtype=np.float64)
    # The standard error of one group's mean; a single trial borrows the pooled spread of the others.
    pooled = [g.std(ddof=1) for _, g in groups if g.size > 1]
    spread = float(np.mean(pooled)) if pooled else 0.0
    errors = np.array([(g.std(ddof=1) if g.size > 1 else spread) / math.sqrt(g.size) for _, g in groups])
    for i in range(len(groups) - 1):
        drop = means[i] - means[i + 1]
        allowed = params.z * math.hypot(errors[i], errors[i + 1]) + params.noise_grams
        if drop > allowed:
            raise BadInput(
                f"grams fall as {unit} rises: {means[i]:.2f} g at {groups[i][0]:.4g} {unit} but "
                f"{means[i + 1]:.2f} g at {groups[i + 1][0]:.4g} {unit}, a drop of {drop:.2f} g where "
                f"noise allows {allowed:.2f} g; the food area or volume does not tell the weight here",
                code=NOT_MONOTONE,
            )

    blocks = _pool_adjacent_violators(means, counts)
    if len(blocks) < 2:
        raise BadInput(
            f"grams do not rise with {unit} (all trials pool to {means.mean():.2f} g): "
            "a flat calibration cannot be inverted to a stop threshold",
            code=NOT_MONOTONE,
        )
    centres = np.array([groups[i][0] for i in range(len(groups))])
    knots_x = np.array([np.average(centres[b], weights=counts[b]) for b in blocks])
    knots_g = np.array([np.average(means[b], weights=counts[b]) for b in blocks])
    if knots_x[0] > 0.0 and knots_g[0] > 0.0:
        knots_x, knots_g = np.concatenate([[0.0], knots_x]), np.concatenate([[0.0], knots_g])
    return calibration_from_knots(knots_x, knots_g, unit)


@dataclass(frozen=True)
class SpoonRange:
    """What this spoon can hold of one food, in grams (from its calibration or its capacity)."""

    min_grams: float
    max_grams: float


def spoon_range(calibration: MonotoneCalibration, capacity_grams: float | None = None) -> SpoonRange:
    """The targets one can scoop to: above nothing, up to both what the calibration saw and what
    the spoon holds (a heaped spoon; the feeding paper's rice bite is about 5 g)."""
    top = calibration.max_grams if capacity_grams is None else min(calibration.max_grams, capacity_grams)
    return SpoonRange(0.0, top)


def check_target(target_grams: float, spoon: SpoonRange, food: str = "this food") -> float:
    """The target bite if the spoon can hold it; else BadInput (``target_out_of_range``) with the range."""
    if not (math.isfinite(target_grams) and spoon.min_grams < target_grams <= spoon.max_grams):
        raise BadInput(
            f"a {target_grams:g} g bite is outside what this spoon holds of {food}: "
            f"more than {spoon.min_grams:g} g, up to {spoon.max_grams:.2f} g",
            code=OUT_OF_RANGE,
        )
    return float(target_grams)
