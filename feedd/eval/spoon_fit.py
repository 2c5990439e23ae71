"""The spoon check's models fitted with scikit-learn on real sim scoops (the feeding paper, Food
Detection): a linear regression correlation -> grams, a logistic regression empty/food on the
correlation, a linear SVM empty/food on the hue-histogram bins.

Images of one scoop (above the bowl, at the mouth, tipped out) stay on one side of every split, so a
scoop is never in the training part by one image and in the test part by another.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from feedd.drivers.protocol import FloatArray
from feedd.errors import BadInput
from feedd.eval.spoon_data import SpoonFeatures
from feedd.vision.spoon_models import GramsRegression, LinearSvm, LogisticModel, SpoonModel

TRAIN_SHARE = 0.7  # the feeding paper's 70/30 split


def regression_rows(data: SpoonFeatures) -> tuple[FloatArray, FloatArray]:
    """The grams line's data: each scoop's image above the bowl (the flow's verify check, whose grams
    the dashboard shows for the bite) against the grams that reached the mouth (the bite's truth).
    Grains that roll off on the way are what the person did not eat, so they are not in the target."""
    above = (data.kind == "scooped") & (data.where == "above_bowl")
    mouth = (data.kind == "scooped") & (data.where == "mouth")
    keys = {
        (f, s, c): i
        for i, (f, s, c) in enumerate(zip(data.food, data.seed, data.scoop, strict=True))
        if mouth[i]
    }
    xs, ys = [], []
    for i in np.flatnonzero(above):
        j = keys.get((data.food[i], data.seed[i], data.scoop[i]))
        if j is not None:
            xs.append(data.correlation[i])
            ys.append(data.grams[j])
    return np.array(xs, dtype=np.float64), np.array(ys, dtype=np.float64)


def group_split(
    data: SpoonFeatures, seed: int, share: float = TRAIN_SHARE
) -> tuple[SpoonFeatures, SpoonFeatures]:
    """``share`` of the scoops (not of the images) for training, drawn per food."""
    rng = np.random.default_rng(seed)
    train = np.zeros(len(data), dtype=bool)
    for food in sorted(set(data.food)):
        groups = sorted(
            {(int(s), int(c)) for f, s, c in zip(data.food, data.seed, data.scoop, strict=True) if f == food}
        )
        order = rng.permutation(len(groups))
        chosen = {groups[k] for k in order[: round(share * len(groups))]}
        for i in np.flatnonzero(data.food == food):
            train[i] = (int(data.seed[i]), int(data.scoop[i])) in chosen
    return data.take(train), data.take(~train)


def fit_grams(correlation: FloatArray, grams: FloatArray, feature: str = "correlation") -> GramsRegression:
    """Least-squares line (scikit-learn) of the grams on ``feature`` of the correlation."""
    from sklearn.linear_model import LinearRegression
    from sklearn.metrics import mean_squared_error, r2_score

    if correlation.size < 3 or np.ptp(correlation) == 0.0:
        raise BadInput("the grams line needs at least three scoops of different correlations")
    x = GramsRegression(0.0, 1.0, feature=feature).transform(correlation).reshape(-1, 1)
    line = LinearRegression().fit(x, grams)
    predicted = line.predict(x)
    return GramsRegression(
        float(line.intercept_),
        float(line.coef_[0]),
        float(mean_squared_error(grams, predicted)),
        float(r2_score(grams, predicted)),
        feature,
    )


def fit_empty(correlation: FloatArray, empty: NDArray[np.bool_]) -> LogisticModel:
    """Logistic regression P(empty | correlation), fitted on the standardised correlation (the empty
    and full correlations differ in the second decimal: raw, the default L2 penalty would flatten the
    slope) and mapped back to raw correlation units, as the daemon evaluates it."""
    from sklearn.linear_model import LogisticRegression

    if empty.all() or not empty.any():
        raise BadInput("the empty-spoon classifier needs images of both classes")
    mean, scale = float(correlation.mean()), float(correlation.std()) or 1.0
    model = LogisticRegression(C=100.0).fit(((correlation - mean) / scale).reshape(-1, 1), empty)
    slope = float(model.coef_[0, 0]) / scale
    return LogisticModel(float(model.intercept_[0]) - slope * mean, slope)


def fit_svm(histograms: FloatArray, has_food: NDArray[np.bool_], seed: int = 0) -> LinearSvm:
    """Linear SVM food/empty on the hue bins, standardised inside and mapped back to raw bins."""
    from sklearn.svm import LinearSVC

    if has_food.all() or not has_food.any():
        raise BadInput("the SVM needs images of both classes")
    mean = histograms.mean(axis=0)
    scale = histograms.std(axis=0)
    scale[scale == 0.0] = 1.0  # a bin no image uses carries nothing
    svm = LinearSVC(C=1.0, random_state=seed, max_iter=20000).fit((histograms - mean) / scale, has_food)
    weights = svm.coef_[0] / scale
    bias = float(svm.intercept_[0] - np.sum(svm.coef_[0] * mean / scale))
    return LinearSvm(weights.astype(np.float64), bias)


def confusion(truth_food: NDArray[np.bool_], said_food: NDArray[np.bool_]) -> tuple[int, int, int, int]:
    """food->food, food->empty, empty->food, empty->empty."""
    return (
        int(np.sum(truth_food & said_food)),
        int(np.sum(truth_food & ~said_food)),
        int(np.sum(~truth_food & said_food)),
        int(np.sum(~truth_food & ~said_food)),
    )


@dataclass(frozen=True, eq=False)
class FitScores:
    """One fit and its scores on data it did not see."""

    food: str
    n_train_scoops: int
    n_test_scoops: int
    grams: GramsRegression
    test_mse: float  # g^2
    test_r2: float
    empty: LogisticModel
    logistic_accuracy: float
    logistic_confusion: tuple[int, int, int, int]
    svm: LinearSvm
    svm_accuracy: float
    svm_confusion: tuple[int, int, int, int]
    test_correlation: FloatArray  # the test scoops' above-bowl correlations, for the plot
    test_grams: FloatArray  # and their true grams at the mouth
    train_correlation: FloatArray
    train_grams: FloatArray


def _scoops(data: SpoonFeatures) -> int:
    return len(set(zip(data.food, data.seed.tolist(), data.scoop.tolist(), strict=True)))


def fit_and_score(
    food: str, train: SpoonFeatures, test: SpoonFeatures, seed: int = 0, feature: str = "correlation"
) -> FitScores:
    x_train, y_train = regression_rows(train)
    x_test, y_test = regression_rows(test)
    grams = fit_grams(x_train, y_train, feature)
    residual = y_test - grams.predict(x_test)
    total = float(np.sum((y_test - y_test.mean()) ** 2)) if y_test.size else 0.0
    empty = fit_empty(train.correlation, ~train.has_food)
    said_food_logistic = ~empty.predict(test.correlation)
    svm = fit_svm(train.histogram, train.has_food, seed)
    said_food_svm = svm.predict(test.histogram)
    return FitScores(
        food=food,
        n_train_scoops=_scoops(train),
        n_test_scoops=_scoops(test),
        grams=grams,
        test_mse=float(np.mean(residual**2)) if residual.size else math.nan,
        test_r2=1.0 - float(np.sum(residual**2)) / total if total > 0 else math.nan,
        empty=empty,
        logistic_accuracy=float(np.mean(said_food_logistic == test.has_food)),
        logistic_confusion=confusion(test.has_food, said_food_logistic),
        svm=svm,
        svm_accuracy=float(np.mean(said_food_svm == test.has_food)),
        svm_confusion=confusion(test.has_food, said_food_svm),
        test_correlation=x_test,
        test_grams=y_test,
        train_correlation=x_train,
        train_grams=y_train,
    )


def fit_model(
    food: str,
    data: SpoonFeatures,
    camera: str,
    bins: int,
    provenance: dict[str, object],
    feature: str = "correlation",
) -> SpoonModel:
    """The model a daemon loads: fitted on all of ``data`` (its scores come from fit_and_score's
    splits); the grams line's own MSE and r^2 on that data are kept in it for a person to read."""
    x, y = regression_rows(data)
    return SpoonModel(
        food=food,
        camera=camera,
        hist_bins=bins,
        grams=fit_grams(x, y, feature),
        empty=fit_empty(data.correlation, ~data.has_food),
        svm=fit_svm(data.histogram, data.has_food),
        provenance=provenance,
    )
