"""The spoon check's fitted per-food model files (feedd/data/spoon_<food>.json): written, read back,
refused with a reason when malformed, and used by the check; and the scikit-learn fits behind them."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from feedd.errors import BadInput
from feedd.eval.spoon_data import SpoonFeatures
from feedd.eval.spoon_fit import fit_empty, fit_grams, fit_svm, group_split, regression_rows
from feedd.vision.spoon import SpoonCalibrationParams, SpoonCheckParams, calibrate_spoon, check_spoon
from feedd.vision.spoon_models import (
    DATA_FOLDER,
    GramsRegression,
    LinearSvm,
    LogisticModel,
    SpoonModel,
    SpoonModelError,
    load_spoon_model,
    parse_spoon_model,
    save_spoon_model,
)
from feedd.vision.synthetic import spoon_image

BINS = 30


def _model(food: str = "rice", camera: str = "160x120-fov60", bins: int = BINS) -> SpoonModel:
    return SpoonModel(
        food=food,
        camera=camera,
        hist_bins=bins,
        grams=GramsRegression(120.0, -119.0, 0.4, 0.7),
        empty=LogisticModel(-900.0, 901.0),
        svm=LinearSvm(np.linspace(-1.0, 1.0, bins), 0.25),
        provenance={"seeds": [1, 2]},
    )


def test_a_model_file_round_trips(tmp_path: Path) -> None:
    path = save_spoon_model(_model(), tmp_path)
    assert path.name == "spoon_rice.json"
    loaded = load_spoon_model("rice", folder=tmp_path)
    assert loaded is not None
    assert (loaded.grams.intercept, loaded.grams.slope, loaded.grams.mse) == (120.0, -119.0, 0.4)
    assert loaded.empty.boundary == pytest.approx(900.0 / 901.0)
    np.testing.assert_allclose(loaded.svm.weights, np.linspace(-1.0, 1.0, BINS))
    assert load_spoon_model("peanuts", folder=tmp_path) is None  # no file: the config's line stays


def _broken(edit) -> dict:  # type: ignore[no-untyped-def]
    document = _model().to_json()
    edit(document)
    return document


@pytest.mark.parametrize(
    ("edit", "reason"),
    [
        (lambda d: d.pop("grams"), "grams must be a table"),
        (lambda d: d["grams"].update(slope=3.0), "grams.slope 3.0 has the wrong sign for correlation"),
        (
            lambda d: d["grams"].update(feature="sqrt_one_minus_correlation", slope=-3.0),
            "wrong sign for sqrt_one_minus_correlation",
        ),
        (lambda d: d["grams"].update(feature="area"), "grams.feature must be one of"),
        (lambda d: d["grams"].update(intercept="12"), "grams.intercept must be a finite number"),
        (lambda d: d["empty"].update(slope=-4.0), "empty.slope must be positive"),
        (lambda d: d["svm"].update(weights=[0.0] * 7), "svm.weights must be a list of hist_bins = 30"),
        (lambda d: d.update(hist_bins=1), "hist_bins must be an integer in 2..180"),
        (lambda d: d.update(format="feedd.spoon_model/0"), "format must be"),
        (lambda d: d.update(camera=""), "camera must be a camera key"),
    ],
)
def test_a_malformed_model_is_refused_with_the_reason(edit, reason) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(SpoonModelError, match=reason):
        parse_spoon_model(_broken(edit), "spoon_rice.json")


def test_a_model_file_of_another_food_or_camera_or_not_json_is_refused(tmp_path: Path) -> None:
    save_spoon_model(_model("peanuts"), tmp_path)
    (tmp_path / "spoon_peanuts.json").rename(tmp_path / "spoon_rice.json")
    with pytest.raises(SpoonModelError, match="is a model of 'peanuts', not 'rice'"):
        load_spoon_model("rice", folder=tmp_path)
    save_spoon_model(_model("rice"), tmp_path)
    with pytest.raises(
        SpoonModelError, match="fitted for camera 160x120-fov60, this spoon camera is 320x240"
    ):
        load_spoon_model("rice", camera="320x240-fov60", folder=tmp_path)
    (tmp_path / "spoon_rice.json").write_text("{not json", encoding="utf-8")
    with pytest.raises(SpoonModelError, match="cannot read it"):
        SpoonCheckParams().for_food("rice", folder=tmp_path)


def test_the_shipped_model_files_are_valid_and_fitted_for_the_daemons_bins() -> None:
    files = sorted(DATA_FOLDER.glob("spoon_*.json"))
    assert files, "bench/fit_spoon.py --write puts a model per food in feedd/data/"
    for path in files:
        model = parse_spoon_model(json.loads(path.read_text(encoding="utf-8")), str(path))
        assert path.name == f"spoon_{model.food}.json"
        assert model.hist_bins == 30  # config vision.spoon.hist_bins
        assert model.grams.grams(1.0) < 1.0 < model.grams.grams(0.99)  # ~0 g empty, grams as food comes


def test_for_food_puts_the_fitted_line_into_the_check(tmp_path: Path) -> None:
    save_spoon_model(_model(), tmp_path)
    base = SpoonCheckParams(threshold=0.97)
    params = base.for_food("rice", folder=tmp_path)
    assert params.threshold == 0.97  # the meal's setting stays
    assert (params.grams_intercept, params.grams_slope) == (120.0, -119.0)
    # the bite decision keeps the config's logistic unless asked for the model's
    assert (params.empty_logit_intercept, params.empty_logit_slope) == (-12.0, 15.0)
    both = base.for_food("rice", folder=tmp_path, empty_logistic=True)
    assert (both.empty_logit_intercept, both.empty_logit_slope) == (-900.0, 901.0)
    assert base.for_food("peas", folder=tmp_path) is base


def test_the_check_refuses_a_model_of_other_bins_or_image_size() -> None:
    image = spoon_image(seed=3, width=160, height=120)
    cal = calibrate_spoon(image.rgb, SpoonCalibrationParams(hist_bins=BINS))
    check = check_spoon(cal, image.rgb, SpoonCheckParams().with_model(_model()))
    assert check.estimated_grams == pytest.approx(max(0.0, 120.0 - 119.0 * check.correlation))
    with pytest.raises(BadInput, match="fitted on 60 histogram bins, the calibration has 30"):
        check_spoon(cal, image.rgb, SpoonCheckParams().with_model(_model(bins=60)))
    with pytest.raises(BadInput, match="fitted on 320x240 spoon images, this camera gives 160x120"):
        check_spoon(cal, image.rgb, SpoonCheckParams().with_model(_model(camera="320x240-fov60")))


# ---------------------------------------------------------------------------- the scikit-learn fits


def test_the_grams_line_recovers_a_known_line_in_either_feature() -> None:
    rng = np.random.default_rng(4)
    x = rng.uniform(0.95, 1.0, 300)
    y = 100.0 - 100.0 * x + rng.normal(0.0, 0.2, x.size)
    line = fit_grams(x, y)
    assert line.slope == pytest.approx(-100.0, rel=0.05)
    assert line.mse == pytest.approx(0.04, rel=0.25)
    y = 0.1 + 25.0 * np.sqrt(1.0 - x) + rng.normal(0.0, 0.2, x.size)
    root = fit_grams(x, y, "sqrt_one_minus_correlation")
    assert root.slope == pytest.approx(25.0, rel=0.05)
    assert root.grams(1.0) == pytest.approx(0.1, abs=0.1)
    assert root.correlation_for(root.grams(0.97)) == pytest.approx(0.97)
    assert fit_grams(x, y).mse > 1.5 * root.mse  # the straight line in r misses the curve
    with pytest.raises(BadInput):
        fit_grams(np.array([0.99, 0.99, 0.99]), np.array([1.0, 2.0, 3.0]))


def test_the_classifiers_mapped_to_raw_units_separate_what_they_were_fitted_on() -> None:
    rng = np.random.default_rng(5)
    correlation = np.concatenate([rng.uniform(0.9990, 1.0, 100), rng.uniform(0.990, 0.9985, 100)])
    empty = np.arange(200) < 100
    logistic = fit_empty(correlation, empty)
    # in raw correlation units, between the two classes' means, and telling them apart
    assert correlation[~empty].mean() < logistic.boundary < correlation[empty].mean()
    assert np.mean(logistic.predict(correlation) == empty) >= 0.95
    histograms = np.abs(rng.normal(0.0, 0.01, (200, BINS)))
    histograms[100:, 5] += 0.2  # food shows in one hue bin
    svm = fit_svm(histograms, ~empty)
    assert np.mean(svm.predict(histograms) == ~empty) == 1.0
    with pytest.raises(BadInput, match="both classes"):
        fit_svm(histograms, np.ones(200, dtype=bool))


def _features(n_scoops: int) -> SpoonFeatures:
    rows = [
        (s, kind, where)
        for s in range(n_scoops)
        for kind, where in (("scooped", "above_bowl"), ("scooped", "mouth"), ("tipped", "above_bowl"))
    ]
    n = len(rows)
    grams = np.array(
        [0.0 if k == "tipped" else 1.0 + s + (0.5 if w == "above_bowl" else 0.0) for s, k, w in rows]
    )
    return SpoonFeatures(
        food=np.array(["rice"] * n),
        seed=np.ones(n, dtype=np.int64),
        scoop=np.array([s for s, _, _ in rows], dtype=np.int64),
        kind=np.array([k for _, k, _ in rows]),
        where=np.array([w for _, _, w in rows]),
        grams=grams,
        correlation=1.0 - 0.001 * grams,
        histogram=np.zeros((n, BINS)),
    )


def test_a_split_keeps_each_scoop_on_one_side_and_the_line_targets_the_grams_at_the_mouth() -> None:
    data = _features(10)
    train, test = group_split(data, seed=3)
    assert set(train.scoop).isdisjoint(set(test.scoop))
    assert len({int(s) for s in train.scoop}) == 7  # the paper's 70 %
    x, y = regression_rows(data)
    assert x.size == 10  # one row per scoop: its image above the bowl...
    np.testing.assert_allclose(y, 1.0 + np.arange(10))  # ...and the grams that reached the mouth
    np.testing.assert_allclose(x, 1.0 - 0.001 * (1.5 + np.arange(10)))
