"""Fit the spoon check on images rendered by the real sim, and print the figures and a config snippet.

    .venv/bin/python bench/fit_spoon.py [--seed 1] [--save data.npz | --load data.npz]

For rice and peanuts (sim/spoon_dataset.py): the spoon calibrated at the config's calibration pose,
then real scoops (the demo replayed at 1/5 speed), grains placed on the spoon, and the empty spoon,
checked above the bowl and in front of the mouth. With the feeding paper's 70/30 split it fits the
correlation -> grams line (validation MSE and r^2; the paper: 1.37, 0.75), the logistic "empty" on the
correlation (the paper: 95.8 %) and the linear SVM on the histogram bins (98.6 %), per food and pooled,
for several histogram bin counts, then picks the "enough food" threshold as the correlation the pooled
line gives for the target bite. Real scoops are held out of the fits and reported on their own.
The collection takes about 4-5 minutes on 2 loaded cores; --load refits a saved one in seconds.
"""

from __future__ import annotations

import argparse
import asyncio
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from feedd.config import PosesConfig, load_config
from feedd.drivers.protocol import DriverOptions, FloatArray
from feedd.motion.delivery import DeliveryGeometry, pose_in_front
from feedd.motion.rotations import pose_matrix
from feedd.vision.spoon import (
    SpoonCalibrationParams,
    calibrate_spoon,
    histogram_correlation,
    spoon_histogram,
)
from feedd.vision.spoon_models import (
    GramsRegression,
    LinearSvm,
    LogisticModel,
    fit_grams_regression,
    fit_linear_svm,
    fit_logistic,
)
from sim.driver import create_driver
from sim.spoon_dataset import (
    CollectionPlan,
    SpoonCollector,
    SpoonDataset,
    SpoonPoses,
    SpoonSample,
    collector_settings,
)

FOODS = ("rice", "peanuts")
BIN_CHOICES = (180, 60, 30, 20)
TRAIN_SHARE = 0.7  # the feeding paper's split
# The cutoff is a floor: scoops above it are served, so the served mean lies above it. The paper served
# 4.8 g of rice per bite with feedback and 3.2 g without (nuts: 3.8 g and 2.7 g); a floor half-way
# between rice's two means rejects scoops worse than a blind one and still lets most good scoops pass.
TARGET_GRAMS = 4.0


# ----------------------------------------------------------------------------------------- collection


def check_poses(config_poses: PosesConfig, distance_to_mouth: float) -> SpoonPoses:
    """The controller's check poses: calibration, above the bowl, and at the taught mouth."""
    position, quaternion = pose_in_front(
        config_poses.delivery_fallback,
        distance_to_mouth,
        DeliveryGeometry(distance_to_mouth=distance_to_mouth),
    )
    return SpoonPoses(
        calibration=pose_matrix(
            np.array(config_poses.spoon_calibration), np.array(config_poses.spoon_calibration_quaternion)
        ),
        above_bowl=pose_matrix(
            np.array(config_poses.above_bowl), np.array(config_poses.above_bowl_quaternion)
        ),
        mouth=pose_matrix(position, quaternion),
        scoop_centre=np.array(config_poses.bowl_scoop_center),
        scoop_rectangle=config_poses.scoop_rectangle_m,
        scoop_yaw=config_poses.scoop_rectangle_yaw_rad,
    )


async def collect(
    foods: tuple[str, ...], plan: CollectionPlan, seed: int, spoon_camera: dict[str, float] | None = None
) -> list[SpoonDataset]:
    config = load_config(environ={})
    poses = check_poses(config.poses, config.meal.distance_to_mouth_m)
    datasets = []
    for index, food in enumerate(foods):
        settings = collector_settings(food)
        if spoon_camera:
            settings["spoon_camera"] = {"rate_hz": 0.0, **spoon_camera}
        driver = await create_driver(DriverOptions(realtime=False, seed=seed, settings=settings))
        try:
            collector = SpoonCollector(driver, poses, plan, seed=seed * 100 + index)
            datasets.append(await collector.collect(lambda line: print(f"  {line}", flush=True)))
        finally:
            await driver.close()
        print(f"  {food}: {len(datasets[-1].samples)} images in {datasets[-1].wall_s:.0f} s", flush=True)
    return datasets


def save(path: Path, datasets: list[SpoonDataset]) -> None:
    arrays: dict[str, NDArray[np.generic]] = {"foods": np.array([d.food for d in datasets])}
    for d in datasets:
        arrays[f"{d.food}.calibration"] = d.calibration_rgb
        arrays[f"{d.food}.images"] = np.array(d.images())
        arrays[f"{d.food}.grams"] = d.grams()
        arrays[f"{d.food}.grains"] = np.array([s.grains for s in d.samples])
        arrays[f"{d.food}.kinds"] = np.array([s.kind for s in d.samples])
        arrays[f"{d.food}.wheres"] = np.array([s.where for s in d.samples])
        arrays[f"{d.food}.wall_s"] = np.array(d.wall_s)
    np.savez_compressed(path, **arrays)  # type: ignore[arg-type]


def load(path: Path) -> list[SpoonDataset]:
    data = np.load(path)
    datasets = []
    for food in (str(f) for f in data["foods"]):
        samples = tuple(
            SpoonSample(str(kind), str(where), float(grams), int(grains), rgb)  # type: ignore[arg-type]
            for kind, where, grams, grains, rgb in zip(
                data[f"{food}.kinds"],
                data[f"{food}.wheres"],
                data[f"{food}.grams"],
                data[f"{food}.grains"],
                data[f"{food}.images"],
                strict=True,
            )
        )
        datasets.append(
            SpoonDataset(food, data[f"{food}.calibration"], samples, float(data[f"{food}.wall_s"]))
        )
    return datasets


# ----------------------------------------------------------------------------------------- fitting


@dataclass(frozen=True, eq=False)
class Features:
    """One row per image: the Eq. 3 correlation, the masked hue histogram, and the truth."""

    food: NDArray[np.str_]
    kind: NDArray[np.str_]
    where: NDArray[np.str_]
    grams: FloatArray
    correlation: FloatArray
    histogram: FloatArray  # (n, bins)

    def take(self, rows: NDArray[np.bool_] | NDArray[np.intp]) -> Features:
        return Features(
            self.food[rows],
            self.kind[rows],
            self.where[rows],
            self.grams[rows],
            self.correlation[rows],
            self.histogram[rows],
        )

    @property
    def has_food(self) -> NDArray[np.bool_]:
        return self.grams > 0.0

    def __len__(self) -> int:
        return int(self.grams.size)


def features(datasets: list[SpoonDataset], bins: int) -> Features:
    food, kind, where, grams, correlation, histograms = [], [], [], [], [], []
    for d in datasets:
        cal = calibrate_spoon(d.calibration_rgb, SpoonCalibrationParams(hist_bins=bins))
        for s in d.samples:
            h = spoon_histogram(cal, s.rgb)
            food.append(d.food)
            kind.append(s.kind)
            where.append(s.where)
            grams.append(s.grams)
            correlation.append(histogram_correlation(cal.histogram, h))  # Eq. 3, as check_spoon does
            histograms.append(h)
    return Features(
        np.array(food),
        np.array(kind),
        np.array(where),
        np.array(grams),
        np.array(correlation),
        np.array(histograms),
    )


def split(data: Features, seed: int) -> tuple[Features, Features]:
    """70/30, drawn within each (food, kind, where) group so every group is in both parts."""
    rng = np.random.default_rng(seed)
    train = np.zeros(len(data), dtype=bool)
    groups = {(f, k, w) for f, k, w in zip(data.food, data.kind, data.where, strict=True)}
    for f, k, w in sorted(groups):
        rows = np.flatnonzero((data.food == f) & (data.kind == k) & (data.where == w))
        rng.shuffle(rows)
        train[rows[: round(TRAIN_SHARE * rows.size)]] = True
    return data.take(train), data.take(~train)


@dataclass(frozen=True, eq=False)
class Fit:
    name: str
    n_train: int
    n_test: int
    grams: GramsRegression
    test_mse: float  # g^2
    test_r2: float
    empty: LogisticModel
    logistic_accuracy: float
    logistic_confusion: tuple[int, int, int, int]  # food->food, food->empty, empty->food, empty->empty
    svm: LinearSvm
    svm_accuracy: float
    svm_confusion: tuple[int, int, int, int]


def _confusion(truth_food: NDArray[np.bool_], said_food: NDArray[np.bool_]) -> tuple[int, int, int, int]:
    return (
        int(np.sum(truth_food & said_food)),
        int(np.sum(truth_food & ~said_food)),
        int(np.sum(~truth_food & said_food)),
        int(np.sum(~truth_food & ~said_food)),
    )


def fit_empty_logistic(correlation: FloatArray, empty: NDArray[np.bool_]) -> LogisticModel:
    """The logistic on a standardised correlation, mapped back to raw correlation units.

    The correlations of interest span a few hundredths below 1, so the slope in raw units is in the
    hundreds; fit_logistic's L2 penalty (meant for a feature of unit scale) would hold it far below
    that and the model would call everything food. Standardising first puts the penalty where it belongs.
    """
    mean, scale = float(correlation.mean()), float(correlation.std()) or 1.0
    z = fit_logistic((correlation - mean) / scale, empty)
    return LogisticModel(z.intercept - z.slope * mean / scale, z.slope / scale)


def fit(name: str, train: Features, test: Features, seed: int) -> Fit:
    grams = fit_grams_regression(train.correlation, train.grams)
    residual = test.grams - grams.predict(test.correlation)
    total = float(np.sum((test.grams - test.grams.mean()) ** 2))
    empty = fit_empty_logistic(train.correlation, ~train.has_food)
    said_food_logistic = ~empty.predict(test.correlation)
    svm = fit_linear_svm(train.histogram, train.has_food, seed=seed)
    said_food_svm = svm.predict(test.histogram)
    return Fit(
        name=name,
        n_train=len(train),
        n_test=len(test),
        grams=grams,
        test_mse=float(np.mean(residual**2)),
        test_r2=1.0 - float(np.sum(residual**2)) / total if total > 0 else math.nan,
        empty=empty,
        logistic_accuracy=float(np.mean(said_food_logistic == test.has_food)),
        logistic_confusion=_confusion(test.has_food, said_food_logistic),
        svm=svm,
        svm_accuracy=float(np.mean(said_food_svm == test.has_food)),
        svm_confusion=_confusion(test.has_food, said_food_svm),
    )


def fits_for(data: Features, seed: int) -> list[Fit]:
    """Per food and pooled, on placed and empty images (real scoops are held out)."""
    fitted = data.take(np.isin(data.kind, ("placed", "empty")))
    train, test = split(fitted, seed)
    out = []
    for food in sorted(set(fitted.food)):
        out.append(fit(food, train.take(train.food == food), test.take(test.food == food), seed))
    out.append(fit("pooled", train, test, seed))
    return out


# ----------------------------------------------------------------------------------------- report


def _pct(x: float) -> str:
    return f"{100 * x:5.1f} %"


def print_dataset(datasets: list[SpoonDataset]) -> None:
    print("\nDataset (true grams on the spoon when the image was taken)")
    for d in datasets:
        grams = d.grams()
        kinds = np.array([s.kind for s in d.samples])
        wheres = np.array([s.where for s in d.samples])
        cal = calibrate_spoon(d.calibration_rgb)
        print(
            f"  {d.food:8s} {len(grams)} images in {d.wall_s:.0f} s; "
            f"spoon mask {100 * cal.area_fraction:.1f} % of the image"
        )
        for kind in ("placed", "scooped", "tipped", "empty"):
            for where in ("above_bowl", "mouth"):
                g = grams[(kinds == kind) & (wheres == where)]
                if g.size:
                    print(
                        f"    {kind:8s} {where:10s} n={g.size:3d}  grams {g.min():4.2f}-{g.max():4.2f} "
                        f"(mean {g.mean():4.2f}); with food {np.count_nonzero(g > 0)}"
                    )


def print_bin_table(datasets: list[SpoonDataset], seed: int) -> None:
    print("\nHistogram bins (pooled; validation = the 30 % part)")
    print(
        f"  {'bins':>4}  {'empty corr min':>14}  {'food corr 5-95 %':>17}  {'MSE g^2':>8}  {'r^2':>5}  "
        f"{'logistic':>8}  {'SVM':>7}"
    )
    for bins in BIN_CHOICES:
        data = features(datasets, bins)
        pooled = fits_for(data, seed)[-1]
        empty = data.correlation[(data.grams == 0) & (data.kind == "empty")]
        food = data.correlation[data.has_food & (data.kind == "placed")]
        lo, hi = np.percentile(food, [5, 95])
        print(
            f"  {bins:4d}  {empty.min():14.4f}  {lo:8.3f}-{hi:8.3f}  {pooled.test_mse:8.2f}  "
            f"{pooled.test_r2:5.2f}  {_pct(pooled.logistic_accuracy):>8}  {_pct(pooled.svm_accuracy):>7}"
        )


def print_fits(fits: list[Fit], bins: int) -> None:
    print(
        f"\nFits at {bins} bins (70 % train / 30 % validation; confusion: food->food food->empty "
        "empty->food empty->empty)"
    )
    for f in fits:
        g = f.grams
        print(
            f"  {f.name:8s} n={f.n_train}/{f.n_test}  grams = {g.intercept:7.2f} {g.slope:+8.2f} * corr  "
            f"val MSE {f.test_mse:5.2f} g^2 (RMSE {math.sqrt(f.test_mse):4.2f} g)  r^2 {f.test_r2:4.2f}"
        )
        print(
            f"  {'':8s} logistic empty = sigmoid({f.empty.intercept:.1f} {f.empty.slope:+.1f} * corr), "
            f"boundary {f.empty.boundary:.4f}: {_pct(f.logistic_accuracy)} {f.logistic_confusion};  "
            f"SVM {_pct(f.svm_accuracy)} {f.svm_confusion}"
        )


def print_held_out(data: Features, pooled: Fit, threshold: float) -> None:
    real = data.take(np.isin(data.kind, ("scooped", "tipped")))
    if not len(real):
        return
    print("\nReal scoops (held out): true grams, correlation, pooled line's grams, served at the threshold")
    for food, kind, grams, corr in zip(real.food, real.kind, real.grams, real.correlation, strict=True):
        predicted = pooled.grams.grams(float(corr))
        served = "served" if corr < threshold else "re-scoop"
        print(f"  {food:8s} {kind:8s} {grams:5.2f} g  corr {corr:.4f}  -> {predicted:5.2f} g  {served}")


def print_where(data: Features) -> None:
    print("\nEmpty spoon by where it is checked (the face can hide the spoon's tip at the mouth)")
    for where in ("above_bowl", "mouth"):
        c = data.correlation[(data.kind == "empty") & (data.where == where)]
        if c.size:
            print(f"  {where:10s} n={c.size:3d}  corr min {c.min():.4f}  median {np.median(c):.4f}")


def print_threshold(data: Features, pooled: Fit, fits: list[Fit], target: float) -> float:
    threshold = pooled.grams.correlation_for(target)
    print(f"\nThreshold: the correlation at which the line gives {target:.1f} g")
    for f in fits:
        marks = ", ".join(f"{g:.1f} g -> {f.grams.correlation_for(g):.4f}" for g in (3.2, target, 4.8))
        print(f"  {f.name:8s} {marks}")
    placed = data.take(data.kind == "placed")
    enough = placed.grams >= target
    said = placed.correlation < threshold
    print(
        f"  pooled {threshold:.4f} on the placed images: says enough for "
        f"{_pct(float(np.mean(said[enough])))} of >= {target:.1f} g and for "
        f"{_pct(float(np.mean(said[~enough])))} of < {target:.1f} g"
    )
    print(f"  one gram moves the correlation by {1.0 / abs(pooled.grams.slope):.4f}")
    return float(threshold)


def print_toml(pooled: Fit, threshold: float, bins: int, target: float) -> None:
    g, e = pooled.grams, pooled.empty
    print(
        f"""
# ---- config/default.toml (fitted by bench/fit_spoon.py on the sim's rice and peanuts, pooled) ----
[meal]
spoon_threshold = {threshold:.3f}  # correlation at which the fitted line gives {target:.1f} g

[vision.spoon]
hist_bins = {bins}          # NEW KEY: H histogram bins for calibrate_spoon (SpoonCalibrationParams.hist_bins)
grams_intercept = {g.intercept:.3f}
grams_slope = {g.slope:.3f}
empty_logit_intercept = {e.intercept:.3f}
empty_logit_slope = {e.slope:.3f}
check_frames = 3"""
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--foods", nargs="+", default=list(FOODS), choices=FOODS)
    parser.add_argument("--placed", type=int, default=CollectionPlan.placed)
    parser.add_argument("--placed-at-mouth", type=int, default=CollectionPlan.placed_at_mouth)
    parser.add_argument("--empty", type=int, default=CollectionPlan.empty)
    parser.add_argument("--empty-at-mouth", type=int, default=CollectionPlan.empty_at_mouth)
    parser.add_argument("--scoops", type=int, default=CollectionPlan.scoops)
    parser.add_argument("--bins", type=int, default=30, help="histogram bins of the fits and the snippet")
    parser.add_argument("--target-grams", type=float, default=TARGET_GRAMS)
    parser.add_argument(
        "--spoon-fov", type=float, help="spoon camera's vertical field of view, deg (sim: 60)"
    )
    parser.add_argument("--spoon-size", help="spoon camera's WIDTHxHEIGHT in pixels (sim: 160x120)")
    parser.add_argument("--save", type=Path, help="write the collected images here (.npz)")
    parser.add_argument("--load", type=Path, help="fit images saved by --save instead of collecting")
    args = parser.parse_args()

    if args.load:
        datasets = load(args.load)
    else:
        plan = CollectionPlan(
            placed=args.placed,
            placed_at_mouth=args.placed_at_mouth,
            empty=args.empty,
            empty_at_mouth=args.empty_at_mouth,
            scoops=args.scoops,
        )
        print(f"Collecting in the sim (seed {args.seed}): {plan}", flush=True)
        started = time.perf_counter()
        camera: dict[str, float] = {}
        if args.spoon_fov:
            camera["vertical_fov_deg"] = args.spoon_fov
        if args.spoon_size:
            width, height = (int(v) for v in args.spoon_size.lower().split("x"))
            camera.update(width=width, height=height)
        datasets = asyncio.run(collect(tuple(args.foods), plan, args.seed, camera))
        print(f"  collected in {time.perf_counter() - started:.0f} s wall")
        if args.save:
            save(args.save, datasets)

    print_dataset(datasets)
    print_bin_table(datasets, args.seed)
    data = features(datasets, args.bins)
    fits = fits_for(data, args.seed)
    print_fits(fits, args.bins)
    print_where(data)
    threshold = print_threshold(data, fits[-1], fits, args.target_grams)
    print_held_out(data, fits[-1], threshold)
    print_toml(fits[-1], threshold, args.bins, args.target_grams)


if __name__ == "__main__":
    main()
