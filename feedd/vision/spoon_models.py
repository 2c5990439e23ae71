"""The spoon camera's learned models, fitted with numpy only (the feeding paper, Food Detection).

- correlation -> grams: a least-squares line (the paper's Fig. 6: MSE 1.37 g, r^2 0.75);
- food / no food from the correlation: a logistic regression (95.8 % in the paper);
- food / no food from the H-histogram bins: a linear SVM (98.6 % in the paper), hinge loss fitted by
  Pegasos.

A calibration/evaluation command fits these from sim or recorded data; the defaults in
``SpoonCheckParams`` are only a starting point.
"""

from __future__ import annotations

import functools
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from feedd.drivers.protocol import FloatArray
from feedd.errors import BadInput

# What the grams line is linear in (GramsRegression.feature).
GRAMS_FEATURES = ("correlation", "sqrt_one_minus_correlation")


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
    """grams = intercept + slope * f(correlation), f given by ``feature``. ``mse`` (g^2) and ``r2`` are
    from the data the fit was scored on.

    The paper's f is the correlation itself. On the sim's real scoops the grams grow with the square
    root of 1 - correlation instead: Pearson's correlation of a histogram with itself plus a share p
    of other hues falls as p^2 for small p, so a line in the correlation is steep near the empty spoon
    and flat for a heap, wrong at both ends (feedd eval s1-classifiers scores both).
    """

    intercept: float
    slope: float
    mse: float = math.nan
    r2: float = math.nan
    feature: str = "correlation"

    def __post_init__(self) -> None:
        if self.feature not in GRAMS_FEATURES:
            raise BadInput(f"grams feature must be one of {', '.join(GRAMS_FEATURES)}, got {self.feature!r}")

    def transform(self, correlation: ArrayLike) -> FloatArray:
        r = np.asarray(correlation, dtype=np.float64)
        if self.feature == "correlation":
            return r
        return np.sqrt(np.clip(1.0 - r, 0.0, None))

    def predict(self, correlation: ArrayLike) -> FloatArray:
        return self.intercept + self.slope * self.transform(correlation)

    def grams(self, correlation: float) -> float:
        return float(self.predict(np.array([correlation]))[0])

    def correlation_for(self, grams: float) -> float:
        """The correlation at which the line predicts ``grams``: how to pick an enough-food threshold."""
        if self.slope == 0.0:
            raise BadInput("a flat regression gives no correlation for a weight")
        x = (grams - self.intercept) / self.slope
        if self.feature == "correlation":
            return x
        return 1.0 - max(0.0, x) ** 2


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


# ----------------------------------------------------------------------------- fitted model files

SPOON_MODEL_FORMAT = "feedd.spoon_model/1"
DATA_FOLDER = Path(__file__).resolve().parent.parent / "data"


class SpoonModelError(BadInput):
    """A spoon model file that cannot be used, with the reason (never a half-read model)."""


@dataclass(frozen=True, eq=False)
class SpoonModel:
    """The spoon check fitted for one food and one spoon camera (bench/fit_spoon.py writes it).

    ``grams`` is what the dashboard shows per bite: the correlation of the image taken above the bowl
    after the lift, mapped to the grams that reached the mouth. ``empty`` says the bite was taken;
    ``svm`` is the histogram-bin classifier, kept for the evaluation (the flow decides on ``empty``).
    """

    food: str
    camera: str  # feedd.eval.spoon_data.camera_key: WIDTHxHEIGHT-fovDEG
    hist_bins: int
    grams: GramsRegression
    empty: LogisticModel
    svm: LinearSvm
    provenance: dict[str, object]  # seeds, counts, the command that fitted it: for a person to read

    def to_json(self) -> dict[str, object]:
        return {
            "format": SPOON_MODEL_FORMAT,
            "food": self.food,
            "camera": self.camera,
            "hist_bins": self.hist_bins,
            "grams": {
                "feature": self.grams.feature,
                "intercept": self.grams.intercept,
                "slope": self.grams.slope,
                "validation_mse_g2": _finite_or_none(self.grams.mse),
                "validation_r2": _finite_or_none(self.grams.r2),
            },
            "empty": {"intercept": self.empty.intercept, "slope": self.empty.slope},
            "svm": {"weights": [float(w) for w in self.svm.weights], "bias": self.svm.bias},
            "provenance": self.provenance,
        }


def _finite_or_none(value: float) -> float | None:
    return value if math.isfinite(value) else None


def model_path(food: str, folder: Path | None = None) -> Path:
    return (folder or DATA_FOLDER) / f"spoon_{food.replace(' ', '_')}.json"


def _number(document: Mapping[str, Any], key: str, where: str) -> float:
    value = document.get(key)
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise SpoonModelError(f"{where}.{key} must be a finite number, got {value!r}")
    return float(value)


def _section(document: Mapping[str, Any], key: str) -> Mapping[str, Any]:
    value = document.get(key)
    if not isinstance(value, Mapping):
        raise SpoonModelError(f"{key} must be a table, got {type(value).__name__}")
    return value


def parse_spoon_model(document: object, source: str = "spoon model") -> SpoonModel:
    """Check every field of a model file and build the model; a bad one is refused with the reason."""
    try:
        if not isinstance(document, Mapping):
            raise SpoonModelError(f"must be a JSON object, got {type(document).__name__}")
        if document.get("format") != SPOON_MODEL_FORMAT:
            raise SpoonModelError(f"format must be {SPOON_MODEL_FORMAT!r}, got {document.get('format')!r}")
        food, camera, bins = document.get("food"), document.get("camera"), document.get("hist_bins")
        if not isinstance(food, str) or not food:
            raise SpoonModelError(f"food must be a name, got {food!r}")
        if not isinstance(camera, str) or not camera:
            raise SpoonModelError(f"camera must be a camera key such as '160x120-fov60', got {camera!r}")
        if isinstance(bins, bool) or not isinstance(bins, int) or not 2 <= bins <= 180:
            raise SpoonModelError(f"hist_bins must be an integer in 2..180, got {bins!r}")
        g, e, s = _section(document, "grams"), _section(document, "empty"), _section(document, "svm")
        feature = g.get("feature")
        if feature not in GRAMS_FEATURES:
            raise SpoonModelError(
                f"grams.feature must be one of {', '.join(GRAMS_FEATURES)}, got {feature!r}"
            )
        grams = GramsRegression(
            _number(g, "intercept", "grams"),
            _number(g, "slope", "grams"),
            float(g.get("validation_mse_g2") or math.nan),
            float(g.get("validation_r2") or math.nan),
            str(feature),
        )
        # Food lowers the correlation: a line whose grams rise as the spoon looks emptier is not a fit
        # of this check (a sign error, or a file of another feature).
        rising = grams.slope > 0.0 if feature == "sqrt_one_minus_correlation" else grams.slope < 0.0
        if not rising:
            raise SpoonModelError(
                f"grams.slope {grams.slope} has the wrong sign for {feature}: the grams must grow as the "
                "correlation falls"
            )
        empty = LogisticModel(_number(e, "intercept", "empty"), _number(e, "slope", "empty"))
        if empty.slope <= 0.0:
            raise SpoonModelError(
                f"empty.slope must be positive (an empty spoon correlates higher), got {empty.slope}"
            )
        weights = s.get("weights")
        if not isinstance(weights, list) or len(weights) != bins:
            raise SpoonModelError(f"svm.weights must be a list of hist_bins = {bins} numbers")
        if not all(
            isinstance(w, int | float) and not isinstance(w, bool) and math.isfinite(w) for w in weights
        ):
            raise SpoonModelError("svm.weights must all be finite numbers")
        svm = LinearSvm(np.array(weights, dtype=np.float64), _number(s, "bias", "svm"))
        provenance = document.get("provenance", {})
        if not isinstance(provenance, Mapping):
            raise SpoonModelError("provenance must be a table")
        return SpoonModel(food, camera, bins, grams, empty, svm, dict(provenance))
    except SpoonModelError as err:
        raise SpoonModelError(f"{source}: {err.message}") from None


@functools.lru_cache(maxsize=32)
def _parsed(path: Path, stamp: tuple[int, int]) -> SpoonModel:
    """The model in ``path`` as of ``stamp`` (modification time, size): the flow asks for it at every
    spoon check, and a file is read again only when it changed."""
    try:
        document = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise SpoonModelError(f"{path}: cannot read it: {err}") from None
    return parse_spoon_model(document, str(path))


def load_spoon_model(food: str, camera: str | None = None, folder: Path | None = None) -> SpoonModel | None:
    """The fitted model of ``food`` from ``folder`` (default feedd/data/spoon_<food>.json), or None when
    there is none for that food. A file that is there but malformed, of another food, or (``camera``
    given) of another camera is refused with the reason: a model fitted for another camera's view
    gives another camera's grams."""
    path = model_path(food, folder)
    try:
        status = path.stat()
    except FileNotFoundError:
        return None
    model = _parsed(path, (status.st_mtime_ns, status.st_size))
    if model.food != food:
        raise SpoonModelError(f"{path}: is a model of {model.food!r}, not {food!r}")
    if camera is not None and model.camera != camera:
        raise SpoonModelError(
            f"{path}: fitted for camera {model.camera}, this spoon camera is {camera}: refit it"
        )
    return model


def save_spoon_model(model: SpoonModel, folder: Path | None = None) -> Path:
    path = model_path(model.food, folder)
    path.write_text(json.dumps(model.to_json(), indent=1) + "\n", encoding="utf-8")
    return path
