"""Fit the spoon check per food on real sim scoops and write feedd/data/spoon_<food>.json.

    .venv/bin/python bench/fit_spoon.py [--foods rice peanuts peas] [--seeds 1 2] [--scoops 10]
                                        [--collect] [--write] [--splits 5]

The data: real scoops of the sim (sim/spoon_dataset.py, ``SpoonCollector.real_scoop``), the
demonstrated scoop replayed at a random point of the bowl's scoop rectangle, imaged above the bowl
after the lift (the flow's check) and in front of the mouth (what reaches the person), then tipped
out and imaged again; each image with the grams truly on the spoon. --collect makes the missing
collections in two worker processes (one file per food and seed, in the cache: ~/.cache/feedd or
$FEEDD_CACHE; about a minute per scoop on 2 loaded cores); the files already there are reused.

Per food, scikit-learn fits (feedd/eval/spoon_fit.py) the correlation -> grams line (x: the image
above the bowl, y: the grams that reached the mouth), the logistic "empty" on the correlation and the
linear SVM on the 30 histogram bins. Scores are the mean over --splits 70/30 splits by scoop (a
scoop's images are never on both sides); the model written is fitted on every scoop of the seeds
given. Held-out checks of the written models are meals at other seeds:
``feedd demo --bites N --food F --seed S --json`` (per_bite: true_grams, estimated_grams).
"""

from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from feedd.eval.spoon_data import ScoopImages, features, scoop_folder
from feedd.eval.spoon_fit import FitScores, fit_and_score, fit_model, group_split, regression_rows
from feedd.vision.spoon import SpoonCheckParams
from feedd.vision.spoon_models import GramsRegression, SpoonModel, save_spoon_model

BINS = 30  # config vision.spoon.hist_bins


def _pct(x: float) -> str:
    return f"{100 * x:5.1f} %"


def describe(collections: list[ScoopImages]) -> None:
    print("Collections (true grams on the spoon)")
    for c in collections:
        above = (c.kinds == "scooped") & (c.wheres == "above_bowl")
        mouth = (c.kinds == "scooped") & (c.wheres == "mouth")
        lost = c.grams[above] - c.grams[mouth]
        rest = c.grams[~(above | mouth)]
        print(
            f"  {c.food:8s} seed {c.seed} {c.camera}: {int(above.sum())} scoops in {c.wall_s:.0f} s; "
            f"above the bowl {c.grams[above].mean():.2f} g (range {c.grams[above].min():.2f}-"
            f"{c.grams[above].max():.2f}), at the mouth {c.grams[mouth].mean():.2f} g, "
            f"lost on the way {lost.mean():.2f} g; tipped out: {np.count_nonzero(rest > 0)} "
            f"of {rest.size} images still had food"
        )


def scores(food: str, data, splits: int, feature: str) -> list[FitScores]:  # type: ignore[no-untyped-def]
    out = []
    for split_seed in range(splits):
        train, test = group_split(data, split_seed)
        out.append(fit_and_score(food, train, test, split_seed, feature))
    return out


def with_food_models(argv: list[str]) -> int:
    """``feedd demo ARGV`` with the flow's spoon check taking the meal's food's fitted model: the one-line
    change proposed for feedd/flows/feed.py (FeedFlow._spoon_params returns
    ``SpoonCheckParams(...).for_food(<the bite's food>)``), applied in this process only, because the
    flows are not this bench's to edit. Without the change, ``feedd demo`` shows the config's line."""
    from feedd import cli
    from feedd.flows import feed

    plain = feed.FeedFlow._spoon_params

    def per_food(self: feed.FeedFlow) -> SpoonCheckParams:
        return plain(self).for_food(self._bite_food()["food"])

    feed.FeedFlow._spoon_params = per_food  # type: ignore[method-assign]
    return cli.main(["demo", *argv])


def held_out_meal(food: str, seed: int, bites: int, use_models: bool, scratch: str) -> dict:  # type: ignore[type-arg]
    """One held-out meal, ``feedd demo --bites N --food F --seed S --json``, in its own process: with the
    food's fitted model (``with_food_models``) or with the config as shipped."""
    import json
    import os
    import subprocess

    demo = ["--bites", str(bites), "--food", food, "--seed", str(seed), "--json", "--data-dir", scratch]
    if use_models:
        command = [sys.executable, str(Path(__file__).resolve()), "--demo-with-models", *demo]
    else:
        command = [sys.executable, "-m", "feedd.cli", "demo", *demo]
    env = {k: v for k, v in os.environ.items() if not k.startswith("FEEDD_")}
    # The driver's watchdog counts wall time; in lockstep the sim does not move while the daemon is
    # late, and on 2 loaded cores 0.25 s tripped mid-meal: the maximum, as feedd eval sets it.
    env["FEEDD_CONTROL__WATCHDOG_S"] = "1.0"
    done = subprocess.run(["nice", "-n", "5", *command], capture_output=True, text=True, env=env, check=False)
    if not done.stdout.strip().startswith("{"):
        last = [line for line in done.stderr.splitlines() if line.strip()][-1:] or ["no output"]
        return {"failed": last[0]}
    return json.loads(done.stdout)


def check_held_out(foods: list[str], seeds: list[int], bites: int, use_models: bool, workers: int) -> None:
    import tempfile
    from concurrent.futures import ThreadPoolExecutor

    jobs = [(food, seed) for food in foods for seed in seeds]
    with tempfile.TemporaryDirectory() as scratch, ThreadPoolExecutor(max_workers=workers) as pool:
        futures = []
        for i, (food, seed) in enumerate(jobs):
            folder = Path(scratch) / str(i)
            folder.mkdir()
            futures.append(pool.submit(held_out_meal, food, seed, bites, use_models, str(folder)))
        print(
            f"\nHeld-out meals ({'fitted models' if use_models else 'config as shipped'}), {bites} bites each"
        )
        for (food, seed), future in zip(jobs, futures, strict=True):
            summary = future.result()
            if "failed" in summary:
                print(f"  {food:8s} seed {seed}: the meal did not finish: {summary['failed']}", flush=True)
                continue
            taken = [b for b in summary["per_bite"] if b["result"] == "taken" and b["true_grams"]]
            rel = [abs(b["estimated_grams"] - b["true_grams"]) / b["true_grams"] for b in taken]
            pairs = ", ".join(f"{b['estimated_grams']:.2f}/{b['true_grams']:.2f}" for b in taken)
            mean_true = statistics.mean(b["true_grams"] for b in taken) if taken else float("nan")
            mean_est = statistics.mean(b["estimated_grams"] for b in taken) if taken else float("nan")
            within = sum(r <= 0.15 for r in rel)
            off = 100 * abs(mean_est - mean_true) / mean_true
            median = 100 * statistics.median(rel) if rel else float("nan")
            print(f"  {food:8s} seed {seed}: {len(taken)} of {summary['bites']} bites taken")
            print(f"    estimated/true g per bite: {pairs}")
            print(f"    meal mean {mean_est:.2f}/{mean_true:.2f} g ({off:.0f} % off)")
            print(f"    bites within 15 %: {within} of {len(rel)} (median error {median:.0f} %)", flush=True)


def main() -> None:
    if sys.argv[1:2] == ["--demo-with-models"]:
        sys.exit(with_food_models(sys.argv[2:]))
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--foods", nargs="+", default=["rice", "peanuts", "peas"])
    parser.add_argument("--seeds", nargs="+", type=int, default=[1, 2])
    parser.add_argument("--scoops", type=int, default=10, help="scoops per food and seed")
    parser.add_argument("--collect", action="store_true", help="collect the missing files (2 workers)")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--splits", type=int, default=5)
    parser.add_argument("--write", action="store_true", help="write feedd/data/spoon_<food>.json")
    parser.add_argument("--cache", type=Path, default=None, help="default: ~/.cache/feedd/spoon_scoops")
    parser.add_argument("--held-out-seeds", nargs="+", type=int, default=[], help="then meals at these seeds")
    parser.add_argument("--bites", type=int, default=4, help="bites per held-out meal")
    parser.add_argument("--shipped", action="store_true", help="held-out meals with the config as shipped")
    args = parser.parse_args()
    if args.held_out_seeds and not args.write:
        check_held_out(args.foods, args.held_out_seeds, args.bites, not args.shipped, args.workers)
        return

    folder = args.cache or scoop_folder()
    if args.collect:
        from sim.spoon_dataset import collect_parallel

        collect_parallel(folder, args.foods, args.seeds, args.scoops, args.workers)
    collections = [
        ScoopImages.load(p)
        for food in args.foods
        for seed in args.seeds
        for p in sorted(folder.glob(f"{food}-*-seed{seed}-n{args.scoops}.npz"))
    ]
    if not collections:
        sys.exit(f"no collections in {folder}: run with --collect")
    describe(collections)
    cameras = {c.camera for c in collections}
    if len(cameras) != 1:
        sys.exit(f"collections of several cameras ({sorted(cameras)}): fit one camera at a time")
    camera = cameras.pop()

    print(f"\nFits at {BINS} bins, mean over {args.splits} 70/30 splits by scoop (test part)")
    for food in args.foods:
        mine = [c for c in collections if c.food == food]
        if not mine:
            continue
        data = features(mine, BINS)
        chosen, best = "correlation", float("inf")
        for feature in ("correlation", "sqrt_one_minus_correlation"):
            fitted = scores(food, data, args.splits, feature)
            mse = statistics.mean(f.test_mse for f in fitted)
            r2 = statistics.mean(f.test_r2 for f in fitted)
            rel = statistics.mean(
                float(np.mean(np.abs(f.grams.predict(f.test_correlation) - f.test_grams)))
                / max(float(np.mean(f.test_grams)), 1e-9)
                for f in fitted
            )
            print(
                f"  {food:8s} line in {feature}: MSE {mse:.3f} g^2, r^2 {r2:.2f}, mean |error| {_pct(rel)} "
                f"of the mean bite; logistic {_pct(statistics.mean(f.logistic_accuracy for f in fitted))}, "
                f"SVM {_pct(statistics.mean(f.svm_accuracy for f in fitted))}"
            )
            if mse < best:
                chosen, best, best_r2 = feature, mse, r2
        mse, r2 = best, best_r2
        x, y = regression_rows(data)
        model = fit_model(
            food,
            data,
            camera,
            BINS,
            {
                "grams_feature_chosen_by": "the lower MSE on the splits above",
                "data": "real sim scoops (sim/spoon_dataset.py SpoonCollector.real_scoop)",
                "seeds": [int(s) for s in args.seeds],
                "scoops": int(x.size),
                "images": len(data),
                "grams_range_g": [round(float(y.min()), 3), round(float(y.max()), 3)],
                "command": "python bench/fit_spoon.py --foods "
                + " ".join(args.foods)
                + f" --seeds {' '.join(map(str, args.seeds))} --scoops {args.scoops} --write",
            },
            chosen,
        )
        # the validation figures in the file are the splits', not the fit's own residuals
        model = SpoonModel(
            model.food,
            model.camera,
            model.hist_bins,
            GramsRegression(model.grams.intercept, model.grams.slope, mse, r2, model.grams.feature),
            model.empty,
            model.svm,
            model.provenance,
        )
        print(
            f"  {'':8s} model: grams = {model.grams.intercept:.2f} {model.grams.slope:+.2f} * {chosen} "
            f"(on {x.size} scoops); empty when corr > {model.empty.boundary:.5f}"
        )
        if args.write:
            print(f"  {'':8s} -> {save_spoon_model(model)}")


if __name__ == "__main__":
    main()
