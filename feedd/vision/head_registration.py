"""Head model to scene registration (the feeding paper's Eq. 1): ICP, and Discriminative Optimization.

Both find the rigid pose (R, t) that places a HeadModel (feedd.vision.head_model) on the scene's points,
p_scene = R @ p_model + t, from a start near it: the paper's initial translation from face landmarks
(Eq. 2, ``landmark_translation``) or the previous frame's pose while tracking.

- ``icp``: point-to-point ICP (Besl & McKay), nearest scene point for each model point, pairs farther
  than a cutoff dropped (occluders, the torso), Kabsch/SVD for the pose. The baseline.
- ``do_register``: Discriminative Optimization (Vongkulbhisal, De la Torre, Costeira, CVPR 2017), the
  tracker the paper uses. A sequence of linear maps D_k, learned by ridge regression on perturbed copies
  of the model (``train_do``), steps the pose: x_{k+1} = x_k - D_k h(x_k). h is DO's point-cloud feature:
  for each model point, how much scene lies just in front of and just behind its tangent plane.

A pose update x = (w, tau) is a rotation vector w (rad) and a translation tau (m) in the model's frame,
applied on the right of the start pose: the model is centred, so w turns the head about its own middle.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Final

import numpy as np
from scipy.spatial import cKDTree

from feedd.drivers.protocol import FloatArray
from feedd.errors import BadInput
from feedd.motion.rotations import rotation_vector_to_matrix
from feedd.vision.geometry import kabsch
from feedd.vision.head_model import HeadModel

DO_MAPS_FORMAT: Final = "feedd.head_do/1"
DEFAULT_DO_MAPS: Final = Path(__file__).resolve().parents[1] / "data" / "head_do_maps.npz"


@dataclass(frozen=True, eq=False)
class Registration:
    rotation: FloatArray  # (3, 3)
    translation: FloatArray  # (3,) m
    rmse: float  # m, over the model points with a scene point within the inlier distance
    iterations: int
    # Enough of the model lies on the scene (min_inlier_fraction within inlier_distance), after ICP's
    # steps settled or DO's maps were all applied.
    converged: bool
    inlier_fraction: float  # of the model points, scene within the inlier distance


def landmark_translation(model: HeadModel, scene_landmarks: FloatArray) -> FloatArray:
    """The paper's initial translation (Eq. 2) with R = I: the scene landmarks' mean minus the model's.

    The paper subtracts the mean of all model points; the mean of the same landmarks on the model is the
    point that should land on the scene landmarks' mean, whatever part of the head the model covers.
    """
    scene_landmarks = np.asarray(scene_landmarks, dtype=np.float64)
    if scene_landmarks.ndim != 2 or scene_landmarks.shape[1] != 3 or len(scene_landmarks) == 0:
        raise BadInput(f"scene landmarks must be an (L, 3) array, got shape {scene_landmarks.shape}")
    if len(scene_landmarks) != len(model.landmarks):
        raise BadInput(f"got {len(scene_landmarks)} scene landmarks for {len(model.landmarks)} model ones")
    result: FloatArray = scene_landmarks.mean(axis=0) - model.landmarks.mean(axis=0)
    return result


def _check_cloud(name: str, points: FloatArray, minimum: int = 3) -> FloatArray:
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise BadInput(f"{name} must be an (N, 3) array of points, got shape {points.shape}")
    if len(points) < minimum:
        raise BadInput(f"{name} has {len(points)} points, need at least {minimum}")
    if not np.all(np.isfinite(points)):
        raise BadInput(f"{name} holds NaN or infinite coordinates")
    return points


def _check_pose(rotation: FloatArray, translation: FloatArray) -> tuple[FloatArray, FloatArray]:
    rotation = np.asarray(rotation, dtype=np.float64)
    translation = np.asarray(translation, dtype=np.float64)
    if rotation.shape != (3, 3) or translation.shape != (3,):
        raise BadInput("a start pose is a (3, 3) rotation and a (3,) translation")
    if not np.allclose(rotation @ rotation.T, np.eye(3), atol=1e-6) or np.linalg.det(rotation) < 0.0:
        raise BadInput("the start rotation is not a rotation matrix")
    return rotation, translation


def _inliers(placed: FloatArray, scene_tree: cKDTree, distance: float) -> tuple[float, float]:
    """(fraction of placed points with scene within ``distance``, their RMS distance)."""
    gaps, _ = scene_tree.query(placed, distance_upper_bound=distance)
    close = np.isfinite(gaps)
    if not np.any(close):
        return 0.0, math.inf
    return float(np.mean(close)), float(np.sqrt(np.mean(gaps[close] ** 2)))


@dataclass(frozen=True)
class IcpParams:
    # Point-to-point ICP slides slowly along a smooth face: a synthetic head moved 1.5 cm and turned 10
    # degrees needs about 60 iterations to come within 2 mm (tests/test_head_registration.py).
    max_iterations: int = 80
    # Pairs farther apart are not the same surface: an occluding spoon, the torso under the chin. 3 cm
    # also bounds the start offset ICP can pull in, which is its known weakness (the paper's point).
    max_correspondence: float = 0.03  # m
    # Stop when a step moves the model's points by less than this (RMS): 0.1 mm stopped 3 mm short.
    tolerance: float = 1e-5  # m
    # A pose that leaves most of the model off the scene is a wrong local minimum, not a fit.
    inlier_distance: float = 0.01  # m
    min_inlier_fraction: float = 0.5

    def __post_init__(self) -> None:
        if self.max_iterations < 1 or self.max_correspondence <= 0.0 or self.inlier_distance <= 0.0:
            raise BadInput("ICP needs max_iterations >= 1 and positive distances")


def icp(
    model: FloatArray,
    scene: FloatArray,
    init_rotation: FloatArray,
    init_translation: FloatArray,
    params: IcpParams | None = None,
) -> Registration:
    """Point-to-point ICP of ``model`` points (model frame) onto ``scene`` points from the start pose."""
    params = params or IcpParams()
    model = _check_cloud("the model", model)
    scene = _check_cloud("the scene", scene)
    rotation, translation = _check_pose(init_rotation, init_translation)
    tree = cKDTree(scene)
    settled = False
    iterations = 0
    while iterations < params.max_iterations:
        iterations += 1
        placed = model @ rotation.T + translation
        gaps, nearest = tree.query(placed, distance_upper_bound=params.max_correspondence)
        paired = np.isfinite(gaps)
        if np.count_nonzero(paired) < 3:
            break  # the start is too far off: nothing of the model is near the scene
        step_rotation, step_translation = kabsch(placed[paired], scene[nearest[paired]])
        rotation = step_rotation @ rotation
        translation = step_rotation @ translation + step_translation
        moved = placed @ step_rotation.T + step_translation - placed
        if float(np.sqrt(np.mean(np.sum(moved**2, axis=1)))) < params.tolerance:
            settled = True
            break
    fraction, rmse = _inliers(model @ rotation.T + translation, tree, params.inlier_distance)
    converged = settled and fraction >= params.min_inlier_fraction
    return Registration(rotation, translation, rmse, iterations, converged, fraction)


# --- Discriminative Optimization ---------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class DoFeature:
    """DO's registration feature over a fixed model (points and normals, model frame).

    For model point j, h+_j sums exp(-d^2 / 2 sigma^2) over the scene points q within 3 sigma that lie
    in front of its tangent plane (n_j . (q - m_j) > 0) and h-_j over those behind. A model in front of
    the scene sees scene behind its points and vice versa, and the pattern over the model says which way
    and how it is turned, which a linear map can read. The vector is scaled to unit length so that the
    number of scene points (distance, resolution, occlusion) does not change its size.
    """

    points: FloatArray
    normals: FloatArray
    sigma: float
    neighbours: int = 8
    tree: cKDTree = field(init=False, repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "tree", cKDTree(self.points))

    @property
    def size(self) -> int:
        return 2 * len(self.points)

    def __call__(self, scene_in_model: FloatArray) -> FloatArray:
        count = len(self.points)
        gaps, index = self.tree.query(
            scene_in_model, k=self.neighbours, distance_upper_bound=3.0 * self.sigma
        )
        close = np.isfinite(gaps)
        model_index = index[close]
        offsets = scene_in_model[np.nonzero(close)[0]] - self.points[model_index]
        weights = np.exp(-0.5 * (gaps[close] / self.sigma) ** 2)
        behind = np.einsum("ni,ni->n", offsets, self.normals[model_index]) <= 0.0
        feature = np.bincount(model_index + count * behind, weights=weights, minlength=2 * count).astype(
            np.float64
        )
        norm = float(np.linalg.norm(feature))
        result: FloatArray = feature / norm if norm > 0.0 else feature
        return result


def _placed_inverse(scene: FloatArray, x: FloatArray) -> FloatArray:
    """The scene (model frame) seen from the model moved by x: R(w)^T (q - tau)."""
    result: FloatArray = (scene - x[3:]) @ rotation_vector_to_matrix(x[:3])
    return result


@dataclass(frozen=True, eq=False)
class DoMaps:
    """A head model and the DO maps learned for it."""

    model: HeadModel
    maps: FloatArray  # (K, 6, 2N)
    sigma: float
    # How the maps were made, for the file's reader: seeds, perturbation ranges, sample counts.
    provenance: dict[str, object] = field(default_factory=dict)

    def __post_init__(self) -> None:
        n = len(self.model.points)
        if self.maps.ndim != 3 or self.maps.shape[1:] != (6, 2 * n) or self.maps.shape[0] < 1:
            raise BadInput(
                f"DO maps must have shape (K, 6, {2 * n}) for {n} model points, got {self.maps.shape}"
            )
        if not (self.sigma > 0.0 and math.isfinite(self.sigma)):
            raise BadInput(f"DO sigma must be a positive number, got {self.sigma}")

    def feature(self) -> DoFeature:
        return DoFeature(self.model.points, self.model.normals, self.sigma)


@dataclass(frozen=True)
class DoTrainingParams:
    samples: int = 3000  # several times the feature's length (2 x the model's points), or ridge decides
    stages: int = 12
    # Perturbations the maps learn to undo. Wider than the basin asked of it (8 cm, 30 degrees):
    # DO's maps only learn the directions they saw.
    max_rotation: float = math.radians(35.0)
    max_translation: float = 0.09  # m
    # m: the feature's reach (3 sigma, 7.5 cm). 1.5 cm learned maps that lost the track on turns of a few
    # degrees (tried on seed 1's look_around frames); 2.5 cm sees the face's outline from further off.
    sigma: float = 0.025
    ridge: float = 1e-3  # of the feature covariance's mean diagonal
    point_noise: float = 0.002  # m, per scene point (a depth camera's noise at arm's length)
    keep_fraction: float = 0.8  # of the model points kept in each training scene (resampling)
    occlusion_probability: float = 0.3  # a training scene loses the part beyond a random plane
    max_occluded_fraction: float = 0.35

    def __post_init__(self) -> None:
        if self.samples < 10 or self.stages < 1 or self.sigma <= 0.0 or self.ridge <= 0.0:
            raise BadInput("DO training needs >= 10 samples, >= 1 stage, sigma > 0 and ridge > 0")


def _random_rotation_vectors(rng: np.random.Generator, count: int, max_angle: float) -> FloatArray:
    axes = rng.normal(size=(count, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    result: FloatArray = axes * rng.uniform(0.0, max_angle, size=(count, 1))
    return result


def _random_ball(rng: np.random.Generator, count: int, radius: float) -> FloatArray:
    """Offsets uniform in length (not in volume): a tracker mostly starts close, and volume-uniform
    samples, rare near zero, left maps that lost the track from 1 cm off on seed 1's frames."""
    directions = rng.normal(size=(count, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    result: FloatArray = directions * radius * rng.uniform(0.0, 1.0, size=(count, 1))
    return result


def training_scene(
    head: FloatArray, x: FloatArray, clutter: FloatArray, rng: np.random.Generator, params: DoTrainingParams
) -> FloatArray:
    """The head's points (model frame) moved by x, resampled, noisy, sometimes partly hidden, with the
    static ``clutter`` (model frame: the torso and whatever else stood near the head) that does not move."""
    points = head[rng.random(len(head)) < params.keep_fraction]
    if rng.random() < params.occlusion_probability:
        direction = rng.normal(size=3)
        direction /= np.linalg.norm(direction)
        along = points @ direction
        cut = np.quantile(along, 1.0 - rng.uniform(0.0, params.max_occluded_fraction))
        points = points[along <= cut]
    moved = points @ rotation_vector_to_matrix(x[:3]).T + x[3:]
    moved = moved + rng.normal(scale=params.point_noise, size=moved.shape)
    return np.vstack([moved, clutter]) if len(clutter) else moved


def train_do(
    model: HeadModel,
    rng: np.random.Generator,
    params: DoTrainingParams | None = None,
    clutter: FloatArray | None = None,
    progress: Callable[[int, float], None] | None = None,
    head_points: FloatArray | None = None,
) -> DoMaps:
    """Learn the DO maps for ``model`` (the DO paper's training): random poses x* of the model make
    training scenes; from x_0 = 0 each stage's map is the ridge regression of (x_k - x*) on h(x_k), and
    every sample is stepped with it before the next stage is fitted.

    ``head_points`` (model frame; default the model's own points) are what a training scene shows of
    the head: pass the head at the scene clouds' resolution when the model is coarser, so that the maps
    learn from scenes as dense as the ones they will see (and not from copies of their own points)."""
    params = params or DoTrainingParams()
    clutter = np.empty((0, 3)) if clutter is None else _check_cloud("the clutter", clutter, minimum=0)
    head = model.points if head_points is None else _check_cloud("the head points", head_points)
    feature = DoFeature(model.points, model.normals, params.sigma)
    truth = np.hstack(
        [
            _random_rotation_vectors(rng, params.samples, params.max_rotation),
            _random_ball(rng, params.samples, params.max_translation),
        ]
    )
    scenes = [training_scene(head, x, clutter, rng, params) for x in truth]
    x = np.zeros_like(truth)
    maps = []
    for stage in range(params.stages):
        features = np.array(
            [feature(_placed_inverse(scene, xi)) for scene, xi in zip(scenes, x, strict=True)]
        )
        gram = features.T @ features
        regulariser = params.ridge * float(np.mean(np.diag(gram))) * np.eye(gram.shape[0])
        # D minimises sum |(x_k - x*) - D h_k|^2 + ridge |D|^2.
        d_map = np.linalg.solve(gram + regulariser, features.T @ (x - truth)).T
        maps.append(d_map)
        x = x - features @ d_map.T
        if progress is not None:
            progress(stage, float(np.sqrt(np.mean(np.sum((x[:, 3:] - truth[:, 3:]) ** 2, axis=1)))))
    provenance: dict[str, object] = {
        "samples": params.samples,
        "stages": params.stages,
        "max_rotation_deg": math.degrees(params.max_rotation),
        "max_translation_m": params.max_translation,
        "ridge": params.ridge,
        "point_noise_m": params.point_noise,
    }
    return DoMaps(model, np.array(maps), params.sigma, provenance)


@dataclass(frozen=True)
class DoParams:
    # The repeats of the last map (extra_last_map_steps) stop once a step moves the model's points by
    # less than this (RMS). The learned maps always all run: each was trained on the one before's output.
    tolerance: float = 1e-4  # m
    inlier_distance: float = 0.01  # m (as IcpParams)
    min_inlier_fraction: float = 0.5
    # Repeats of the last map after the schedule (0: the learned maps only). Repeating it did not
    # refine the pose on seed 1's frames and sometimes walked off, so it is off.
    extra_last_map_steps: int = 0


def do_register(
    maps: DoMaps,
    scene: FloatArray,
    init_rotation: FloatArray,
    init_translation: FloatArray,
    params: DoParams | None = None,
    feature: DoFeature | None = None,
) -> Registration:
    """Register ``maps.model`` onto ``scene`` from the start pose with the learned maps. Pass the
    ``feature`` of ``maps.feature()`` when calling per frame (it holds the model's search tree)."""
    params = params or DoParams()
    scene = _check_cloud("the scene", scene)
    rotation, translation = _check_pose(init_rotation, init_translation)
    feature = feature or maps.feature()
    scene_in_model = (scene - translation) @ rotation  # R0^T (q - t0)
    x = np.zeros(6)
    model = maps.model.points
    steps = [*maps.maps, *([maps.maps[-1]] * params.extra_last_map_steps)]
    iterations = 0
    for iterations, d_map in enumerate(steps, start=1):
        step = d_map @ feature(_placed_inverse(scene_in_model, x))
        before = x
        x = x - step
        if iterations >= len(maps.maps):
            moved = (
                model @ rotation_vector_to_matrix(x[:3]).T - model @ rotation_vector_to_matrix(before[:3]).T
            )
            moved += x[3:] - before[3:]
            if float(np.sqrt(np.mean(np.sum(moved**2, axis=1)))) < params.tolerance:
                break
    final_rotation = rotation @ rotation_vector_to_matrix(x[:3])
    final_translation = rotation @ x[3:] + translation
    fraction, rmse = _inliers(
        model @ final_rotation.T + final_translation, cKDTree(scene), params.inlier_distance
    )
    converged = fraction >= params.min_inlier_fraction
    return Registration(final_rotation, final_translation, rmse, iterations, converged, fraction)


# --- the maps file ---------------------------------------------------------------------------------------


class DoMapsError(BadInput):
    """A DO maps file that cannot be used: missing, of another format, or with inconsistent arrays."""


_ARRAYS: Final = ("points", "normals", "mouth", "landmarks", "centroid", "maps")


def save_do_maps(maps: DoMaps, path: Path) -> None:
    meta = {"format": DO_MAPS_FORMAT, "sigma": maps.sigma, "provenance": maps.provenance}
    model = maps.model
    np.savez_compressed(
        path,
        meta=np.array(json.dumps(meta, sort_keys=True)),
        points=model.points.astype(np.float32),
        normals=model.normals.astype(np.float32),
        mouth=model.mouth,
        landmarks=model.landmarks,
        centroid=model.centroid,
        maps=maps.maps.astype(np.float32),
    )


def load_do_maps(path: Path = DEFAULT_DO_MAPS) -> DoMaps:
    """Read a maps file written by ``save_do_maps``; a file of another shape is refused with the reason."""
    try:
        with np.load(path, allow_pickle=False) as data:
            missing = [name for name in ("meta", *_ARRAYS) if name not in data.files]
            if missing:
                raise DoMapsError(f"{path}: not a DO maps file, missing {', '.join(missing)}")
            meta = json.loads(str(data["meta"]))
            arrays = {name: np.asarray(data[name], dtype=np.float64) for name in _ARRAYS}
    except (OSError, ValueError, EOFError) as error:  # also a zip or JSON that does not parse
        raise DoMapsError(f"{path}: cannot read DO maps: {error}") from error
    if not isinstance(meta, dict) or meta.get("format") != DO_MAPS_FORMAT:
        raise DoMapsError(
            f"{path}: format is {meta.get('format') if isinstance(meta, dict) else meta!r}, "
            f"expected {DO_MAPS_FORMAT}"
        )
    for name, array in arrays.items():
        if not np.all(np.isfinite(array)):
            raise DoMapsError(f"{path}: {name} holds NaN or infinite values")
    points, normals = arrays["points"], arrays["normals"]
    if points.ndim != 2 or points.shape[1] != 3 or normals.shape != points.shape or len(points) < 3:
        raise DoMapsError(
            f"{path}: points {points.shape} and normals {normals.shape} must be matching (N, 3)"
        )
    if arrays["mouth"].shape != (3,) or arrays["centroid"].shape != (3,):
        raise DoMapsError(f"{path}: mouth and centroid must be 3-vectors")
    if arrays["landmarks"].ndim != 2 or arrays["landmarks"].shape[1:] != (3,):
        raise DoMapsError(f"{path}: landmarks must be an (L, 3) array")
    sigma = meta.get("sigma")
    if not isinstance(sigma, (int, float)):
        raise DoMapsError(f"{path}: sigma must be a number, got {sigma!r}")
    provenance = meta.get("provenance", {})
    model = HeadModel(points, normals, arrays["mouth"], arrays["landmarks"], arrays["centroid"])
    try:
        return DoMaps(model, arrays["maps"], float(sigma), provenance if isinstance(provenance, dict) else {})
    except BadInput as error:
        raise DoMapsError(f"{path}: {error.message}") from error
