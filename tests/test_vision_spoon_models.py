"""Fitting the spoon check's models: numpy least squares, logistic regression and a Pegasos linear SVM."""

from __future__ import annotations

import numpy as np
import pytest

from feedd.errors import BadInput
from feedd.vision.spoon import calibrate_spoon, spoon_histogram
from feedd.vision.spoon_models import fit_grams_regression, fit_linear_svm, fit_logistic
from feedd.vision.synthetic import spoon_image


def test_grams_regression_recovers_a_known_line():
    rng = np.random.default_rng(1)
    correlation = rng.uniform(0.2, 1.0, 400)
    noise_std = 0.4
    grams = 9.0 - 8.5 * correlation + rng.normal(0.0, noise_std, correlation.size)
    fit = fit_grams_regression(correlation, grams)
    assert fit.intercept == pytest.approx(9.0, abs=0.15)
    assert fit.slope == pytest.approx(-8.5, abs=0.2)
    assert fit.mse == pytest.approx(noise_std**2, rel=0.2)
    explained = 1.0 - noise_std**2 / np.var(grams)
    assert fit.r2 == pytest.approx(explained, abs=0.03)
    assert fit.grams(0.5) == pytest.approx(fit.intercept + 0.5 * fit.slope)
    assert fit.correlation_for(fit.grams(0.42)) == pytest.approx(0.42)


def test_grams_regression_refuses_degenerate_data():
    with pytest.raises(BadInput):
        fit_grams_regression([0.5, 0.5, 0.5], [1.0, 2.0, 3.0])
    with pytest.raises(BadInput):
        fit_grams_regression([0.1, 0.2], [1.0])
    with pytest.raises(BadInput):
        fit_grams_regression([0.1, np.nan], [1.0, 2.0])


def test_logistic_recovers_known_coefficients():
    rng = np.random.default_rng(2)
    x = rng.uniform(0.0, 1.0, 20000)
    true_intercept, true_slope = -12.0, 15.0  # one half at x = 0.8
    p = 1.0 / (1.0 + np.exp(-(true_intercept + true_slope * x)))
    labels = rng.random(x.size) < p
    model = fit_logistic(x, labels)
    assert model.intercept == pytest.approx(true_intercept, rel=0.1)
    assert model.slope == pytest.approx(true_slope, rel=0.1)
    assert model.boundary == pytest.approx(0.8, abs=0.02)
    assert model.probability_of(0.95) > 0.85 and model.probability_of(0.6) < 0.1


def test_logistic_stays_finite_on_separable_data_and_takes_01_labels():
    x = np.array([0.1, 0.2, 0.3, 0.7, 0.8, 0.9])
    model = fit_logistic(x, [0, 0, 0, 1, 1, 1])
    assert np.isfinite(model.slope) and model.slope > 0
    assert list(model.predict(x)) == [False, False, False, True, True, True]
    assert 0.3 < model.boundary < 0.7
    with pytest.raises(BadInput):
        fit_logistic(x, [1, 1, 1, 1, 1, 1])
    with pytest.raises(BadInput):
        fit_logistic(x, [0, 1, 2, 0, 1, 2])


def test_svm_separates_linearly_separable_data():
    rng = np.random.default_rng(3)
    normal = rng.normal(size=20)
    normal /= np.linalg.norm(normal)
    points = rng.normal(size=(600, 20)) * 3.0
    side = points @ normal
    keep = np.abs(side) > 0.5  # a margin on either side of the true hyperplane
    points, labels = points[keep], side[keep] > 0
    svm = fit_linear_svm(points[:300], labels[:300])
    assert svm.training_accuracy == 1.0
    assert np.mean(svm.predict(points[300:]) == labels[300:]) > 0.97
    # It found (nearly) the hyperplane that generated the labels.
    assert np.dot(svm.weights / np.linalg.norm(svm.weights), normal) > 0.9


def test_svm_is_deterministic_for_a_seed():
    rng = np.random.default_rng(4)
    x = rng.normal(size=(100, 5))
    y = x[:, 0] + 0.3 * x[:, 1] > 0
    a, b = fit_linear_svm(x, y, seed=7), fit_linear_svm(x, y, seed=7)
    assert np.array_equal(a.weights, b.weights) and a.bias == b.bias


def test_svm_tells_empty_from_food_on_spoon_histograms():
    cal = calibrate_spoon(spoon_image(seed=0).rgb)
    rng = np.random.default_rng(5)
    hists, labels = [], []
    for i in range(60):
        food = i % 2 == 1
        rice = int(rng.integers(30, 300)) if food else int(rng.integers(0, 2))
        image = spoon_image(seed=100 + i, rice=rice, peanuts=rice // 10 if food else 0)
        hists.append(spoon_histogram(cal, image.rgb))
        labels.append(food)
    hists_array, labels_array = np.array(hists), np.array(labels)
    svm = fit_linear_svm(hists_array[:40], labels_array[:40])
    assert np.mean(svm.predict(hists_array[40:]) == labels_array[40:]) >= 0.95
    with pytest.raises(BadInput):
        svm.predict(np.zeros((1, 7)))


def test_svm_refuses_one_class():
    with pytest.raises(BadInput):
        fit_linear_svm(np.eye(3), [True, True, True])
