"""The spoon camera: is there enough food on the spoon, and has the person taken the bite?

The feeding paper's method (Food Detection, Eq. 3). The camera rides on the end effector, so the
spoon sits at the same place in every image: one calibration image of the empty spoon over a light
background gives, by Otsu's threshold, the spoon mask used for every later image, and the H-channel
histogram of the empty spoon. A later image is compared with that histogram by normalised correlation:
food changes the hues inside the mask, so the correlation falls as food is added.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from feedd.drivers.protocol import FloatArray
from feedd.errors import BadInput
from feedd.vision.spoon_models import GramsRegression, LogisticModel, SpoonModel, load_spoon_model

OPENCV_HUE_RANGE = 180  # OpenCV stores 8-bit hue as degrees / 2


@dataclass(frozen=True)
class SpoonCalibrationParams:
    hist_bins: int = 180
    # Kernel of the morphological open, as a fraction of the image's shorter side: it removes specks
    # of paper texture and shadow without eating the spoon's thin handle.
    open_kernel_fraction: float = 0.01
    # Pixels on the spoon's outline blend spoon and paper colour; dropping them keeps paper hues out of
    # the empty-spoon histogram.
    rim_erode_px: int = 1
    # A spoon filling less than 1 % of the image is a speck or a wrong camera; more than 60 % means the
    # light background is missing, so the "spoon" class is really the scene.
    min_area_fraction: float = 0.01
    max_area_fraction: float = 0.6
    # Otsu always splits an image in two; the split is a spoon only if the two classes differ this much
    # in spoon-ness (0-255, see ``spoon_score``).
    min_contrast: float = 40.0
    # A hue bin whose (lightly smoothed) share of the empty spoon is below this is a food hue; used for
    # the fill ratio shown to a person, not for the decisions.
    spoon_hue_min_share: float = 0.002
    hue_smoothing_bins: int = 2

    def __post_init__(self) -> None:
        if not 2 <= self.hist_bins <= OPENCV_HUE_RANGE:
            raise BadInput(f"hist_bins must be 2..{OPENCV_HUE_RANGE}, got {self.hist_bins}")
        if not 0.0 <= self.min_area_fraction < self.max_area_fraction <= 1.0:
            raise BadInput("need 0 <= min_area_fraction < max_area_fraction <= 1")


@dataclass(frozen=True, eq=False)
class SpoonCalibration:
    """What one image of the empty spoon teaches: where the spoon is and what hues it has."""

    mask_u8: NDArray[np.uint8]  # HxW, 255 on the spoon (OpenCV's mask format)
    histogram: FloatArray  # H-channel histogram of the empty spoon inside the mask, sums to 1
    spoon_hues: NDArray[np.bool_]  # per bin: does the empty spoon show this hue
    empty_food_share: float  # share of the empty spoon's pixels already in non-spoon hues (glare)
    otsu_threshold: float
    area_fraction: float

    @property
    def mask(self) -> NDArray[np.bool_]:
        return self.mask_u8 > 0

    @property
    def bins(self) -> int:
        return int(self.histogram.size)

    @property
    def image_shape(self) -> tuple[int, int]:
        height, width = self.mask_u8.shape
        return int(height), int(width)


@dataclass(frozen=True)
class SpoonCheckParams:
    """The decision thresholds and fitted coefficients of the spoon check (flat, to map from config)."""

    # The paper's cutoff for rice and nuts: below this correlation the scoop is big enough.
    threshold: float = 0.5
    # grams = intercept + slope * correlation. Placeholders until fitted (fit_grams_regression):
    # 0 g at the empty spoon's correlation of 1, 4.5 g at the 0.5 cutoff (the paper: 4.8 g of rice).
    grams_intercept: float = 9.0
    grams_slope: float = -9.0
    # P(empty | correlation) = sigmoid(intercept + slope * correlation). Placeholders (fit_logistic):
    # one half at 0.8, close to the empty spoon's own histogram.
    empty_logit_intercept: float = -12.0
    empty_logit_slope: float = 15.0
    # Set by a fitted model (with_model): its coefficients hold only for the histogram bins and the
    # image size it was fitted at, and check_spoon refuses a calibration of others.
    grams_feature: str = "correlation"  # what the grams line is linear in (GramsRegression.feature)
    model_bins: int | None = None
    model_image_size: tuple[int, int] | None = None  # width, height

    @classmethod
    def from_models(
        cls, grams: GramsRegression, empty: LogisticModel, threshold: float = 0.5
    ) -> SpoonCheckParams:
        return cls(threshold, grams.intercept, grams.slope, empty.intercept, empty.slope)

    def with_model(self, model: SpoonModel, *, empty_logistic: bool = False) -> SpoonCheckParams:
        """These params with a fitted model's grams line (what the dashboard shows per bite); the
        threshold (the meal's setting, moved by more/less) stays. The model's empty-spoon logistic only
        with ``empty_logistic``: it decides when a bite was taken, and the shipped models' logistic was
        fitted on 10 scoops per food (73-87 % on their splits, bench/fit_spoon.py), fewer than the
        config's, so the daemon keeps the config's until a model is fitted on more."""
        width, _, rest = model.camera.partition("x")
        height = rest.partition("-")[0]
        size = (int(width), int(height)) if width.isdigit() and height.isdigit() else None
        empty = model.empty if empty_logistic else self.empty
        return replace(
            self,
            grams_intercept=model.grams.intercept,
            grams_slope=model.grams.slope,
            grams_feature=model.grams.feature,
            empty_logit_intercept=empty.intercept,
            empty_logit_slope=empty.slope,
            model_bins=model.hist_bins,
            model_image_size=size,
        )

    def for_food(
        self, food: str, folder: Path | None = None, *, empty_logistic: bool = False
    ) -> SpoonCheckParams:
        """With the fitted model of ``food`` (feedd/data/spoon_<food>.json) when there is one, else
        unchanged; a malformed model file is refused (SpoonModelError, with the reason)."""
        model = load_spoon_model(food, folder=folder)
        return self if model is None else self.with_model(model, empty_logistic=empty_logistic)

    @property
    def grams(self) -> GramsRegression:
        return GramsRegression(self.grams_intercept, self.grams_slope, feature=self.grams_feature)

    @property
    def empty(self) -> LogisticModel:
        return LogisticModel(self.empty_logit_intercept, self.empty_logit_slope)


@dataclass(frozen=True)
class SpoonCheck:
    correlation: float  # Eq. 3 against the empty spoon, in [-1, 1]; 1 looks empty
    enough_food: bool  # correlation below the threshold: the scoop may be served
    estimated_grams: float  # from the correlation -> grams line, never negative
    empty: bool  # the spoon looks empty again (the bite was taken)
    empty_probability: float
    fill_ratio: float  # 0..1, share of the spoon covered by food hues, for a person to read

    def as_event_data(self) -> dict[str, Any]:
        return {
            "correlation": self.correlation,
            "enough_food": self.enough_food,
            "estimated_grams": self.estimated_grams,
            "empty": self.empty,
            "empty_probability": self.empty_probability,
            "fill_ratio": self.fill_ratio,
        }


def _check_rgb(rgb: NDArray[np.uint8], shape: tuple[int, int] | None = None) -> None:
    if rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
        raise BadInput(f"expected a uint8 HxWx3 RGB image, got {rgb.dtype} {rgb.shape}")
    if shape is not None and rgb.shape[:2] != shape:
        raise BadInput(f"spoon image is {rgb.shape[1]}x{rgb.shape[0]}, calibration was {shape[1]}x{shape[0]}")


def to_hsv(rgb: NDArray[np.uint8]) -> NDArray[np.uint8]:
    """OpenCV's 8-bit HSV: H in 0..179 (degrees / 2), S and V in 0..255."""
    return np.asarray(cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV), dtype=np.uint8)


def spoon_score(hsv: NDArray[np.uint8]) -> NDArray[np.uint8]:
    """Spoon-ness of each pixel, 0-255: a light background has low saturation and high value; a spoon
    is either saturated (a coloured spoon) or dark (a steel or black spoon)."""
    saturation = hsv[..., 1]
    darkness = 255 - hsv[..., 2]
    return np.maximum(saturation, darkness)


def hue_histogram(hsv: NDArray[np.uint8], mask_u8: NDArray[np.uint8], bins: int) -> FloatArray:
    """H-channel histogram of the masked pixels, normalised to sum 1 (a share per bin)."""
    hist = cv2.calcHist([hsv], [0], mask_u8, [bins], [0, OPENCV_HUE_RANGE]).reshape(-1)
    total = float(hist.sum())
    return (hist / total).astype(np.float64) if total > 0 else hist.astype(np.float64)


def histogram_correlation(reference: FloatArray, observed: FloatArray) -> float:
    """Eq. 3: normalised correlation of two histograms (as cv2.compareHist with HISTCMP_CORREL)."""
    if reference.shape != observed.shape:
        raise BadInput(f"histograms differ in size: {reference.size} vs {observed.size}")
    a = reference - reference.mean()
    b = observed - observed.mean()
    denominator = float(np.sum(a * a) * np.sum(b * b))
    # OpenCV answers 1 for a flat histogram (zero variance); do the same so both agree everywhere.
    if abs(denominator) <= np.finfo(np.float64).eps:
        return 1.0
    return float(np.sum(a * b) / np.sqrt(denominator))


def _circular_smooth(hist: FloatArray, half_width: int) -> FloatArray:
    if half_width <= 0:
        return hist
    # Hue is an angle: red sits at both ends of the range.
    padded = np.concatenate([hist[-half_width:], hist, hist[:half_width]])
    kernel = np.ones(2 * half_width + 1) / (2 * half_width + 1)
    return np.convolve(padded, kernel, mode="valid")


def calibrate_spoon(
    empty_rgb: NDArray[np.uint8], params: SpoonCalibrationParams | None = None
) -> SpoonCalibration:
    """Spoon mask and empty-spoon histogram from an image of the empty spoon over a light background.

    Raises BadInput with the reason when the image shows no plausible spoon.
    """
    params = params or SpoonCalibrationParams()
    _check_rgb(empty_rgb)
    hsv = to_hsv(empty_rgb)
    score = spoon_score(hsv)
    threshold, raw = cv2.threshold(score, 0, 255, cv2.THRESH_BINARY | cv2.THRESH_OTSU)
    foreground = raw > 0
    if not foreground.any() or foreground.all():
        raise BadInput("no spoon found: the calibration image is uniform")
    contrast = float(score[foreground].mean()) - float(score[~foreground].mean())
    if contrast < params.min_contrast:
        raise BadInput(
            f"no spoon found: spoon and background differ by {contrast:.0f} of 255 in colour "
            f"(need {params.min_contrast:.0f}); hold the empty spoon over a light, plain background"
        )

    side = min(empty_rgb.shape[:2])
    k = max(3, round(params.open_kernel_fraction * side) | 1)
    opened = cv2.morphologyEx(raw, cv2.MORPH_OPEN, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k)))
    count, labels, stats, _ = cv2.connectedComponentsWithStats(opened, connectivity=8)
    if count <= 1:
        raise BadInput("no spoon found: nothing is left after removing specks")
    largest = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    mask_u8 = np.where(labels == largest, 255, 0).astype(np.uint8)
    if params.rim_erode_px > 0:
        size = 2 * params.rim_erode_px + 1
        kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (size, size))
        mask_u8 = np.asarray(cv2.erode(mask_u8, kernel), dtype=np.uint8)

    area_fraction = float(np.count_nonzero(mask_u8)) / mask_u8.size
    if area_fraction < params.min_area_fraction:
        raise BadInput(
            f"spoon mask covers {100 * area_fraction:.1f} % of the image, less than "
            f"{100 * params.min_area_fraction:.0f} %: is the spoon in view?"
        )
    if area_fraction > params.max_area_fraction:
        raise BadInput(
            f"spoon mask covers {100 * area_fraction:.0f} % of the image, more than "
            f"{100 * params.max_area_fraction:.0f} %: is the light background behind the spoon?"
        )

    histogram = hue_histogram(hsv, mask_u8, params.hist_bins)
    spoon_hues = _circular_smooth(histogram, params.hue_smoothing_bins) >= params.spoon_hue_min_share
    return SpoonCalibration(
        mask_u8=mask_u8,
        histogram=histogram,
        spoon_hues=spoon_hues,
        empty_food_share=float(histogram[~spoon_hues].sum()),
        otsu_threshold=float(threshold),
        area_fraction=area_fraction,
    )


def spoon_histogram(cal: SpoonCalibration, rgb: NDArray[np.uint8]) -> FloatArray:
    """The masked H histogram of a spoon image: the feature vector of the SVM classifier."""
    _check_rgb(rgb, cal.image_shape)
    return hue_histogram(to_hsv(rgb), cal.mask_u8, cal.bins)


def spoon_correlation(cal: SpoonCalibration, rgb: NDArray[np.uint8]) -> float:
    """Eq. 3 between the empty-spoon histogram and the masked histogram of ``rgb``."""
    return histogram_correlation(cal.histogram, spoon_histogram(cal, rgb))


def _fill_ratio(cal: SpoonCalibration, histogram: FloatArray) -> float:
    food_share = float(histogram[~cal.spoon_hues].sum())
    # Glare on the empty spoon already shows stray hues; count only what food adds on top.
    baseline = cal.empty_food_share
    return float(np.clip((food_share - baseline) / max(1.0 - baseline, 1e-9), 0.0, 1.0))


def check_spoon(
    cal: SpoonCalibration, rgb: NDArray[np.uint8], params: SpoonCheckParams | None = None
) -> SpoonCheck:
    params = params or SpoonCheckParams()
    if params.model_bins is not None and params.model_bins != cal.bins:
        raise BadInput(
            f"the spoon model was fitted on {params.model_bins} histogram bins, the calibration has "
            f"{cal.bins}: set vision.spoon.hist_bins = {params.model_bins} or refit"
        )
    if params.model_image_size is not None and params.model_image_size != cal.image_shape[::-1]:
        width, height = params.model_image_size
        raise BadInput(
            f"the spoon model was fitted on {width}x{height} spoon images, this camera gives "
            f"{cal.image_shape[1]}x{cal.image_shape[0]}: refit it for this camera (bench/fit_spoon.py)"
        )
    histogram = spoon_histogram(cal, rgb)
    correlation = histogram_correlation(cal.histogram, histogram)
    empty_probability = params.empty.probability_of(correlation)
    return SpoonCheck(
        correlation=correlation,
        enough_food=correlation < params.threshold,
        estimated_grams=max(0.0, params.grams.grams(correlation)),
        empty=empty_probability >= 0.5,
        empty_probability=empty_probability,
        fill_ratio=_fill_ratio(cal, histogram),
    )


def food_mask(cal: SpoonCalibration, rgb: NDArray[np.uint8]) -> NDArray[np.bool_]:
    """Pixels inside the spoon mask whose hue the empty spoon does not show: what the UI paints as food."""
    _check_rgb(rgb, cal.image_shape)
    hue = to_hsv(rgb)[..., 0].astype(np.int32)
    hue_bin = np.minimum(hue * cal.bins // OPENCV_HUE_RANGE, cal.bins - 1)
    return cal.mask & ~cal.spoon_hues[hue_bin]
