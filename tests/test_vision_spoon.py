"""The spoon check on synthetic spoon-camera images: a blue spoon over white paper, food added grain
by grain."""

from __future__ import annotations

from itertools import pairwise

import cv2
import numpy as np
import pytest

from feedd.errors import BadInput
from feedd.vision.spoon import (
    SpoonCalibrationParams,
    SpoonCheckParams,
    calibrate_spoon,
    check_spoon,
    food_mask,
    histogram_correlation,
    spoon_correlation,
    spoon_histogram,
)
from feedd.vision.spoon_models import GramsRegression
from feedd.vision.synthetic import PAPER_WHITE, SPOON_BLUE, spoon_image

# Amounts of food in increasing order; one seed, so each image keeps every grain of the one before.
FOOD_STEPS = (0, 10, 40, 120, 320, 640, 1280)


def iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum() / (a | b).sum())


@pytest.fixture(scope="module")
def empty_spoon():
    return spoon_image(seed=3)


@pytest.fixture(scope="module")
def cal(empty_spoon):
    return calibrate_spoon(empty_spoon.rgb)


@pytest.mark.parametrize("size", [(320, 240), (640, 480)])
def test_calibration_mask_matches_the_drawn_spoon(size):
    image = spoon_image(*size, seed=5)
    cal = calibrate_spoon(image.rgb)
    assert cal.mask.shape == image.spoon_mask.shape
    assert iou(cal.mask, image.spoon_mask) > 0.95
    # The mask never strays onto the paper: the rim erosion keeps it inside the spoon.
    assert not (cal.mask & ~image.spoon_mask).any()
    assert cal.area_fraction == pytest.approx(image.spoon_mask.mean(), rel=0.06)
    assert cal.histogram.sum() == pytest.approx(1.0)
    # The empty spoon's hues are the spoon's blue: OpenCV hue of (40, 90, 200) is about 109.
    peak = int(np.argmax(cal.histogram))
    assert abs(peak - 109) <= 2
    assert cal.spoon_hues[peak]


def test_calibration_keeps_the_largest_component_and_drops_specks():
    image = spoon_image(seed=2).rgb.copy()
    # Crumbs and a pen mark on the paper: small dark specks away from the spoon.
    for x, y in ((10, 10), (300, 15), (15, 230)):
        cv2.circle(image, (x, y), 1, (30, 30, 30), -1)
    cv2.rectangle(image, (290, 200), (310, 206), (20, 60, 160), -1)
    cal = calibrate_spoon(image)
    truth = spoon_image(seed=2).spoon_mask
    assert not cal.mask[200:207, 290:311].any()
    assert iou(cal.mask, truth) > 0.95


@pytest.mark.parametrize(
    ("image", "reason"),
    [
        (np.full((240, 320, 3), PAPER_WHITE, np.uint8), "no spoon"),
        (np.full((240, 320, 3), SPOON_BLUE, np.uint8), "no spoon"),
        (np.random.default_rng(0).normal(240, 3, (240, 320, 3)).clip(0, 255).astype(np.uint8), "no spoon"),
    ],
    ids=["blank paper", "all spoon", "paper noise"],
)
def test_calibration_refuses_an_image_without_a_spoon(image, reason):
    with pytest.raises(BadInput, match=reason):
        calibrate_spoon(image)


def test_calibration_refuses_a_speck_or_a_missing_background():
    speck = np.full((240, 320, 3), PAPER_WHITE, np.uint8)
    cv2.circle(speck, (160, 120), 8, SPOON_BLUE, -1)
    with pytest.raises(BadInput, match="less than"):
        calibrate_spoon(speck)
    # The spoon held over a blue tablecloth with a white plate rim in a corner: "spoon" is most of the image.
    no_background = np.full((240, 320, 3), SPOON_BLUE, np.uint8)
    no_background[:40, :60] = PAPER_WHITE
    with pytest.raises(BadInput, match="more than"):
        calibrate_spoon(no_background)


def test_calibration_refuses_wrong_input():
    with pytest.raises(BadInput):
        calibrate_spoon(np.zeros((240, 320), np.uint8))
    with pytest.raises(BadInput):
        calibrate_spoon(np.zeros((240, 320, 3), np.float32))


def test_correlation_is_eq3_as_opencv_computes_it(cal):
    rng = np.random.default_rng(11)
    for _ in range(20):
        a, b = rng.random(180), rng.random(180) ** 3
        assert histogram_correlation(a, b) == pytest.approx(
            cv2.compareHist(a.astype(np.float32), b.astype(np.float32), cv2.HISTCMP_CORREL), abs=1e-5
        )
    full = spoon_image(rice=300, peanuts=40, seed=3)
    observed = spoon_histogram(cal, full.rgb)
    expected = cv2.compareHist(
        cal.histogram.astype(np.float32), observed.astype(np.float32), cv2.HISTCMP_CORREL
    )
    assert spoon_correlation(cal, full.rgb) == pytest.approx(expected, abs=1e-5)
    # A flat histogram has no variance; OpenCV answers 1 and so does Eq. 3 here.
    assert histogram_correlation(np.ones(10), np.arange(10.0)) == 1.0


@pytest.mark.parametrize(
    "food",
    [lambda n: {"rice": n}, lambda n: {"peanuts": n // 4}, lambda n: {"rice": n, "peanuts": n // 8}],
    ids=["rice", "peanuts", "mixed"],
)
def test_correlation_falls_monotonically_as_food_is_added(cal, food):
    correlations = [
        spoon_correlation(cal, spoon_image(seed=3, noise_seed=9, **food(n)).rgb) for n in FOOD_STEPS
    ]
    assert correlations[0] > 0.99
    assert all(later < earlier for earlier, later in pairwise(correlations)), correlations


def test_enough_food_flips_at_the_threshold(cal):
    checks = [check_spoon(cal, spoon_image(seed=3, rice=n, peanuts=n // 4).rgb) for n in FOOD_STEPS]
    flags = [c.enough_food for c in checks]
    # Not enough at first, enough once the spoon is full; exactly one flip, where the correlation
    # crosses the paper's 0.5.
    assert not flags[0] and flags[-1]
    flip = flags.index(True)
    assert all(flags[flip:]) and not any(flags[:flip])
    assert checks[flip].correlation < 0.5 <= checks[flip - 1].correlation
    # A stricter threshold asks for more food: the flip moves to a fuller spoon.
    strict = SpoonCheckParams(threshold=checks[flip].correlation - 1e-6)
    assert not check_spoon(
        cal, spoon_image(seed=3, rice=FOOD_STEPS[flip], peanuts=FOOD_STEPS[flip] // 4).rgb, strict
    ).enough_food


def test_grams_and_fill_ratio_grow_with_food(cal):
    params = SpoonCheckParams.from_models(GramsRegression(12.0, -12.0), SpoonCheckParams().empty)
    checks = [check_spoon(cal, spoon_image(seed=3, rice=n, peanuts=n // 4).rgb, params) for n in FOOD_STEPS]
    grams = [c.estimated_grams for c in checks]
    fills = [c.fill_ratio for c in checks]
    assert grams[0] == pytest.approx(0.0, abs=0.05)
    assert all(b > a for a, b in pairwise(grams[1:]))
    for check in checks:
        assert check.estimated_grams == pytest.approx(max(0.0, 12.0 - 12.0 * check.correlation))
    assert fills[0] == pytest.approx(0.0, abs=0.01)
    assert all(b > a for a, b in pairwise(fills))
    assert all(0.0 <= f <= 1.0 for f in fills)


def test_fill_ratio_and_food_mask_follow_the_drawn_food(cal):
    image = spoon_image(seed=3, rice=200, peanuts=30)
    found = food_mask(cal, image.rgb)
    drawn = image.food_mask & cal.mask
    assert iou(found, drawn) > 0.9
    assert check_spoon(cal, image.rgb).fill_ratio == pytest.approx(drawn.sum() / cal.mask.sum(), abs=0.03)


def test_empty_is_recognised_after_the_food_is_removed(cal):
    full = check_spoon(cal, spoon_image(seed=3, rice=1280, peanuts=320).rgb)
    assert full.enough_food and not full.empty
    assert full.empty_probability < 0.5
    # The bite is taken: the same spoon, new sensor noise, and a few grains left behind.
    for leftover in (0, 3):
        after = check_spoon(cal, spoon_image(seed=8, noise_seed=4, rice=leftover).rgb)
        assert after.empty and not after.enough_food
        assert after.empty_probability > 0.5


def test_check_refuses_an_image_of_another_size(cal):
    with pytest.raises(BadInput, match="calibration"):
        check_spoon(cal, spoon_image(640, 480).rgb)


def test_fewer_bins_give_histograms_of_that_size():
    cal = calibrate_spoon(spoon_image(seed=1).rgb, SpoonCalibrationParams(hist_bins=30))
    assert cal.bins == 30
    assert spoon_histogram(cal, spoon_image(seed=1, rice=50).rgb).shape == (30,)
    with pytest.raises(BadInput):
        SpoonCalibrationParams(hist_bins=1)
