"""Spoon-camera images of real sim scoops, each with the true grams on the spoon: the file format.

The sim writes them (``python -m sim.spoon_dataset``, one file per food and seed, in parallel workers);
the fit (bench/fit_spoon.py) and the ``s1-classifiers`` evaluation read them. The files are large
(images), so they live in a cache folder, not in git; the fitted models they give are small and do
(feedd/data/spoon_<food>.json).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from feedd.drivers.protocol import FloatArray, Intrinsics
from feedd.errors import BadInput
from feedd.vision.spoon import SpoonCalibrationParams, calibrate_spoon, histogram_correlation, spoon_histogram


def default_cache() -> Path:
    """$FEEDD_CACHE, else $XDG_CACHE_HOME/feedd, else ~/.cache/feedd: outside the repository."""
    explicit = os.environ.get("FEEDD_CACHE")
    if explicit:
        return Path(explicit)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "feedd"


def scoop_folder(cache: Path | None = None) -> Path:
    return (cache or default_cache()) / "spoon_scoops"


def camera_key(intrinsics: Intrinsics) -> str:
    """A camera as its models are keyed: resolution and vertical field of view (a refit per camera)."""
    fov = math.degrees(2.0 * math.atan((intrinsics.height / 2.0) / intrinsics.fy))
    return f"{intrinsics.width}x{intrinsics.height}-fov{fov:.0f}"


def scoop_file(folder: Path, food: str, seed: int, scoops: int, camera: str) -> Path:
    return folder / f"{food}-{camera}-seed{seed}-n{scoops}.npz"


@dataclass(frozen=True, eq=False)
class ScoopImages:
    """One collection: one food, one seed, one camera. Row i of every array is image i."""

    food: str
    seed: int
    camera: str
    calibration_rgb: NDArray[np.uint8]  # the empty spoon at the calibration pose
    images: NDArray[np.uint8]  # (n, H, W, 3)
    grams: FloatArray  # true grams on the spoon when the image was taken
    kinds: NDArray[np.str_]  # scooped, tipped, empty
    wheres: NDArray[np.str_]  # above_bowl, mouth
    scoops: NDArray[np.int64]  # which scoop the image belongs to
    wall_s: float

    def save(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        partial = path.with_name(path.name + ".partial.npz")
        np.savez_compressed(
            partial,
            food=np.array(self.food),
            seed=np.array(self.seed),
            camera=np.array(self.camera),
            calibration=self.calibration_rgb,
            images=self.images,
            grams=self.grams,
            kinds=self.kinds,
            wheres=self.wheres,
            scoops=self.scoops,
            wall_s=np.array(self.wall_s),
        )
        partial.replace(path)  # a killed worker leaves no half file that looks whole

    @classmethod
    def load(cls, path: Path) -> ScoopImages:
        try:
            data = np.load(path)
            out = cls(
                food=str(data["food"]),
                seed=int(data["seed"]),
                camera=str(data["camera"]),
                calibration_rgb=data["calibration"],
                images=data["images"],
                grams=data["grams"].astype(np.float64),
                kinds=data["kinds"].astype(str),
                wheres=data["wheres"].astype(str),
                scoops=data["scoops"].astype(np.int64),
                wall_s=float(data["wall_s"]),
            )
        except (OSError, KeyError, ValueError) as err:
            raise BadInput(f"{path}: not a spoon scoop file: {err}") from None
        n = len(out.grams)
        if not (len(out.images) == len(out.kinds) == len(out.wheres) == len(out.scoops) == n):
            raise BadInput(f"{path}: its arrays differ in length")
        return out


@dataclass(frozen=True, eq=False)
class SpoonFeatures:
    """One row per image: the Eq. 3 correlation, the masked hue histogram and the truth."""

    food: NDArray[np.str_]
    seed: NDArray[np.int64]
    scoop: NDArray[np.int64]
    kind: NDArray[np.str_]
    where: NDArray[np.str_]
    grams: FloatArray
    correlation: FloatArray
    histogram: FloatArray  # (n, bins)

    def take(self, rows: NDArray[np.bool_] | NDArray[np.intp]) -> SpoonFeatures:
        return SpoonFeatures(
            self.food[rows],
            self.seed[rows],
            self.scoop[rows],
            self.kind[rows],
            self.where[rows],
            self.grams[rows],
            self.correlation[rows],
            self.histogram[rows],
        )

    @property
    def has_food(self) -> NDArray[np.bool_]:
        # A grain or two left after tipping is food on the spoon, as the scale would say.
        return self.grams > 0.0

    def __len__(self) -> int:
        return int(self.grams.size)


def features(collections: list[ScoopImages], bins: int) -> SpoonFeatures:
    """The spoon check's own features (calibrate_spoon, spoon_histogram, Eq. 3), collection by
    collection: each is calibrated on its own empty-spoon image, as each meal is."""
    if not collections:
        raise BadInput("no spoon scoop files to read")
    rows: dict[str, list[object]] = {k: [] for k in ("food", "seed", "scoop", "kind", "where", "grams")}
    correlations: list[float] = []
    histograms: list[FloatArray] = []
    for c in collections:
        cal = calibrate_spoon(c.calibration_rgb, SpoonCalibrationParams(hist_bins=bins))
        for i in range(len(c.grams)):
            h = spoon_histogram(cal, c.images[i])
            histograms.append(h)
            correlations.append(histogram_correlation(cal.histogram, h))
            rows["food"].append(c.food)
            rows["seed"].append(c.seed)
            rows["scoop"].append(int(c.scoops[i]))
            rows["kind"].append(str(c.kinds[i]))
            rows["where"].append(str(c.wheres[i]))
            rows["grams"].append(float(c.grams[i]))
    return SpoonFeatures(
        np.array(rows["food"], dtype=str),
        np.array(rows["seed"], dtype=np.int64),
        np.array(rows["scoop"], dtype=np.int64),
        np.array(rows["kind"], dtype=str),
        np.array(rows["where"], dtype=str),
        np.array(rows["grams"], dtype=np.float64),
        np.array(correlations, dtype=np.float64),
        np.array(histograms, dtype=np.float64),
    )


def load_folder(
    folder: Path, foods: tuple[str, ...] | None = None, camera: str | None = None
) -> list[ScoopImages]:
    """Every scoop file in ``folder`` (of these foods and this camera, if given), sorted by name."""
    out = []
    for path in sorted(folder.glob("*.npz")):
        if path.name.endswith(".partial.npz"):
            continue
        c = ScoopImages.load(path)
        if (foods is None or c.food in foods) and (camera is None or c.camera == camera):
            out.append(c)
    return out
