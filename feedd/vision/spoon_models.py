"""The spoon camera's learned models, fitted with numpy only (the feeding paper, Food Detection).

- correlation -> grams: a least-squares line (the paper's Fig. 6: MSE 1.37 g, r^2 0.75);
- food / no food from the correlation: a logistic regression (95.8 % in the paper);
- food / no food from the H-histogram bins: a linear SVM (98.6 % in the paper), hinge loss fitted by
  Pegasos.

A calibration/evaluation command fits these from sim or recorded data; the defaults in
``SpoonCheckParams`` are only a starting point.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from feedd.drivers.protocol import FloatArray
from feedd.errors import BadInput


def _as_vector(values: ArrayLike, name: str) -> FloatArray:
    array = np.asarray(values, dtype=np.float64).reshape(-1)
    if array.size == 0 or not np.all(np.isfinite(array)):
        raise BadInput(f"{name} must be a non-empty array of finite numbers")
    return array


def _as_labels(labels: ArrayLike, count: int) -> NDArray[np.bool_]:
    array = np.asarray(labels).reshape(-1)
    if array.size != count:
        raise BadInput(f"got {array.size} labels for {count} samples")
    if array.dtype != np.bool_:
        if not np.all(np.isin(array, (0, 1))):
            raise BadInput("labels must be booleans or 0/1")
        array = array.astype(bool)
    return array


@dataclass(frozen=True)
class GramsRegression:
    """grams = intercept + slope * correlation. ``mse`` (g^2) and ``r2`` are from the fitting data."""

    intercept: float
    slope: float
    mse: float = math.nan
    r2: float = math.nan

    def predict(self, correlation: ArrayLike) -> FloatArray:
        return self.intercept + self.slope * np.asarray(correlation, dtype=np.float64)

    def grams(self, correlation: float) -> float:
        return float(self.intercept + self.slope * correlation)

    def correlation_for(self, grams: float) -> float:
        """The correlation at which the line predicts ``grams``: how to pick an enough-food threshold."""
        if self.slope == 0.0:
            raise BadInput("a flat regression gives no correlation for a weight")
        return (grams - self.intercept) / self.slope


def fit_grams_regression(correlation: ArrayLike, grams: ArrayLike) -> GramsRegression:
    """Least-squares line correlation -> grams, with its mean squared error and r^2 on the same data."""
    x = _as_vector(correlation, "correlation")
    y = _as_vector(grams, "grams")
    if x.size != y.size:
        raise BadInput(f"got {x.size} correlations for {y.size} weights")
    if x.size < 2 or np.ptp(x) == 0.0:
        raise BadInput("need at least two different correlations to fit a line")
    design = np.column_stack([np.ones_like(x), x])
    (intercept, slope), *_ = np.linalg.lstsq(design, y, rcond=None)
    residual = y - design @ np.array([intercept, slope])
    mse = float(np.mean(residual**2))
    total = float(np.sum((y - y.mean()) ** 2))
    r2 = 1.0 - float(np.sum(residual**2)) / total if total > 0.0 else 1.0
    return GramsRegression(float(intercept), float(slope), mse, r2)


def _sigmoid(z: FloatArray) -> FloatArray:
    # Split by sign so exp never overflows.
    out = np.empty_like(z)
    positive = z >= 0
    out[positive] = 1.0 / (1.0 + np.exp(-z[positive]))
    exp_z = np.exp(z[~positive])
    out[~positive] = exp_z / (1.0 + exp_z)
    return out


@dataclass(frozen=True)
class LogisticModel:
    """P(label | x) = sigmoid(intercept + slope * x) for a scalar feature x."""

    intercept: float
    slope: float

    def probability(self, x: ArrayLike) -> FloatArray:
        return _sigmoid(self.intercept + self.slope * np.asarray(x, dtype=np.float64).reshape(-1))

    def probability_of(self, x: float) -> float:
        return float(self.probability(np.array([x]))[0])

    def predict(self, x: ArrayLike) -> NDArray[np.bool_]:
        return self.probability(x) >= 0.5

    @property
    def boundary(self) -> float:
        """The x where the probability is one half."""
        if self.slope == 0.0:
            return math.nan
        return -self.intercept / self.slope


def fit_logistic(
    x: ArrayLike, labels: ArrayLike, *, l2: float = 1e-4, max_iterations: int = 100
) -> LogisticModel:
    """Maximum-likelihood logistic regression of boolean ``labels`` on scalar ``x`` (Newton / IRLS).

    A small L2 penalty on the slope keeps the fit finite when the classes are perfectly separable
    (then the likelihood has no maximum and the slope would grow without bound).
    """
    xs = _as_vector(x, "x")
    y = _as_labels(labels, xs.size).astype(np.float64)
    if y.min() == y.max():
        raise BadInput("logistic regression needs samples of both classes")
    design = np.column_stack([np.ones_like(xs), xs])
    penalty = np.diag([0.0, l2 * xs.size])
    beta = np.zeros(2)
    for _ in range(max_iterations):
        p = _sigmoid(design @ beta)
        gradient = design.T @ (y - p) - penalty @ beta
        weights = np.maximum(p * (1.0 - p), 1e-12)
        hessian = (design * weights[:, np.newaxis]).T @ design + penalty
        step = np.linalg.solve(hessian, gradient)
        beta = beta + step
        if np.max(np.abs(step)) < 1e-10:
            break
    return LogisticModel(float(beta[0]), float(beta[1]))


@dataclass(frozen=True, eq=False)
class LinearSvm:
    """A linear classifier on feature vectors: True where weights . x + bias > 0."""

    weights: FloatArray
    bias: float
    training_accuracy: float = math.nan
    mean_hinge_loss: float = math.nan

    def decision_function(self, features: ArrayLike) -> FloatArray:
        x = np.atleast_2d(np.asarray(features, dtype=np.float64))
        if x.shape[1] != self.weights.size:
            raise BadInput(f"expected {self.weights.size} features per sample, got {x.shape[1]}")
        return x @ self.weights + self.bias

    def predict(self, features: ArrayLike) -> NDArray[np.bool_]:
        return self.decision_function(features) > 0.0


def fit_linear_svm(
    features: ArrayLike,
    labels: ArrayLike,
    *,
    regularization: float = 1e-3,
    iterations: int = 2000,
    batch_size: int = 64,
    seed: int = 0,
) -> LinearSvm:
    """Soft-margin linear SVM (hinge loss + L2) fitted by mini-batch Pegasos.

    Features are standardised first (histogram bins differ in scale by orders of magnitude) and the
    bias is learned as the weight of a constant feature; the returned model is mapped back to the raw
    feature space, so ``predict`` takes raw histograms. Deterministic for a given ``seed``.
    """
    x = np.atleast_2d(np.asarray(features, dtype=np.float64))
    if x.size == 0 or not np.all(np.isfinite(x)):
        raise BadInput("features must be a non-empty 2D array of finite numbers")
    y_bool = _as_labels(labels, x.shape[0])
    if y_bool.min() == y_bool.max():
        raise BadInput("an SVM needs samples of both classes")
    if regularization <= 0.0:
        raise BadInput("regularization must be positive")
    y = np.where(y_bool, 1.0, -1.0)

    mean = x.mean(axis=0)
    scale = x.std(axis=0)
    scale[scale == 0.0] = 1.0  # a constant bin carries no information; leave it unscaled
    z = np.column_stack([(x - mean) / scale, np.ones(x.shape[0])])

    rng = np.random.default_rng(seed)
    w = np.zeros(z.shape[1])
    w_sum = np.zeros_like(w)
    radius = 1.0 / math.sqrt(regularization)
    batch = min(batch_size, z.shape[0])
    for t in range(1, iterations + 1):
        index = rng.choice(z.shape[0], size=batch, replace=False)
        margin = y[index] * (z[index] @ w)
        violating = margin < 1.0
        eta = 1.0 / (regularization * t)
        w *= 1.0 - eta * regularization
        if np.any(violating):
            w += (eta / batch) * (y[index][violating, np.newaxis] * z[index][violating]).sum(axis=0)
        # Projection onto the ball that holds the optimum (Shalev-Shwartz et al., Pegasos).
        norm = float(np.linalg.norm(w))
        if norm > radius:
            w *= radius / norm
        # Average the second half of the iterates: the last iterate of a subgradient method jitters.
        if t > iterations // 2:
            w_sum += w
    w = w_sum / (iterations - iterations // 2)

    weights = w[:-1] / scale
    bias = float(w[-1] - np.sum(w[:-1] * mean / scale))
    scores = x @ weights + bias
    accuracy = float(np.mean((scores > 0.0) == y_bool))
    hinge = float(np.mean(np.maximum(0.0, 1.0 - y * (z @ w))))
    return LinearSvm(weights, bias, accuracy, hinge)
