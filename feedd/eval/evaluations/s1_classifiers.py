"""s1-classifiers: the spoon check's regression and classifiers on real sim scoops (the feeding paper,
Food Detection: Fig. 6-8).

A run is one 70/30 split of the scoops (by scoop, per food) drawn from seed + i, fitted with
scikit-learn (feedd/eval/spoon_fit.py) and scored on its 30 %. The images are the real-scoop
collections of the cache (``python -m sim.spoon_dataset``, which this evaluation does not run: the
core does not import the sim, and the collection takes tens of minutes).
"""

from __future__ import annotations

import statistics
from pathlib import Path
from typing import Any

import numpy as np

from feedd.errors import BadInput
from feedd.eval.registry import EvalOptions, Evaluation, Report, RunKwargs, RunResult, Table
from feedd.eval.report import fmt

BINS = 30  # config vision.spoon.hist_bins: the daemon's histogram
FOODS = ("rice", "peanuts", "peas")
PAPER = {"mse": 1.37, "r2": 0.75, "logistic": 0.958, "svm": 0.986}  # rice and peanuts together


def _collections(folder: str | None) -> list[Any]:
    from feedd.eval.spoon_data import load_folder, scoop_folder

    path = Path(folder) if folder else scoop_folder()
    found = load_folder(path, FOODS) if path.exists() else []
    if not found:
        raise BadInput(
            f"no real-scoop collections in {path}: collect them first with "
            "`python -m sim.spoon_dataset --foods rice peanuts peas --seeds 1 2 --scoops 10`"
        )
    return found


def plan(options: EvalOptions) -> list[RunKwargs]:
    _collections(None)  # refuse at once, before any worker starts
    return [{"split_seed": options.seed + i, "folder": None} for i in range(options.runs)]


def run(split_seed: int, folder: str | None) -> RunResult:
    from feedd.eval.spoon_data import features
    from feedd.eval.spoon_fit import fit_and_score, group_split

    data = features(_collections(folder), BINS)
    out: dict[str, Any] = {}
    train, test = group_split(data, split_seed)
    groups = [*sorted(set(data.food)), "pooled"]
    for name in groups:
        rows_train = train.food == name if name != "pooled" else np.ones(len(train), dtype=bool)
        rows_test = test.food == name if name != "pooled" else np.ones(len(test), dtype=bool)
        if name == "pooled":  # the paper's foods: rice and peanuts together
            rows_train &= np.isin(train.food, ("rice", "peanuts"))
            rows_test &= np.isin(test.food, ("rice", "peanuts"))
        part_train, part_test = train.take(rows_train), test.take(rows_test)
        s = fit_and_score(name, part_train, part_test, split_seed)
        root = fit_and_score(name, part_train, part_test, split_seed, "sqrt_one_minus_correlation")
        out[name] = {
            "train_scoops": s.n_train_scoops,
            "test_scoops": s.n_test_scoops,
            "test_images": int(np.count_nonzero(rows_test)),
            "mse": s.test_mse,
            "r2": s.test_r2,
            "intercept": s.grams.intercept,
            "slope": s.grams.slope,
            "mse_sqrt": root.test_mse,
            "r2_sqrt": root.test_r2,
            "intercept_sqrt": root.grams.intercept,
            "slope_sqrt": root.grams.slope,
            "mean_test_grams": float(np.mean(s.test_grams)) if s.test_grams.size else None,
            "logistic": s.logistic_accuracy,
            "logistic_confusion": list(s.logistic_confusion),
            "svm": s.svm_accuracy,
            "svm_confusion": list(s.svm_confusion),
            "test_correlation": s.test_correlation.tolist(),
            "test_grams": s.test_grams.tolist(),
            "train_correlation": s.train_correlation.tolist(),
            "train_grams": s.train_grams.tolist(),
        }
    return out


def _mean(results: list[RunResult], group: str, key: str) -> float:
    values = [float(r[group][key]) for r in results if r[group][key] is not None]
    return statistics.mean(values) if values else float("nan")


def _spread(results: list[RunResult], group: str, key: str, scale: float = 1.0, digits: int = 2) -> str:
    values = [scale * float(r[group][key]) for r in results if r[group][key] is not None]
    if not values:
        return "n/a"
    if len(values) == 1:
        return fmt(values[0], digits)
    return f"{statistics.mean(values):.{digits}f} ± {statistics.stdev(values):.{digits}f}"


def _confusion_sum(results: list[RunResult], group: str, key: str) -> str:
    total = np.sum([r[group][key] for r in results], axis=0)
    return "food→food {} · food→empty {} · empty→food {} · empty→empty {}".format(*(int(v) for v in total))


def report(options: EvalOptions, plan_: list[RunKwargs], results: list[RunResult]) -> Report:
    groups = [g for g in results[0] if g != "pooled"] + ["pooled"]
    rows = []
    for g in groups:
        first = results[0][g]
        rows.append(
            (
                g if g != "pooled" else "rice + peanuts",
                f"{first['train_scoops']}/{first['test_scoops']}",
                _spread(results, g, "mse"),
                _spread(results, g, "r2"),
                _spread(results, g, "mse_sqrt"),
                _spread(results, g, "r2_sqrt"),
                _spread(results, g, "logistic", 100.0, 1),
                _spread(results, g, "svm", 100.0, 1),
            )
        )
    rows.append(
        ("paper (rice + peanuts)", "387 points; 119 + 118 images", "1.37", "0.75", "-", "-", "95.8", "98.6")
    )
    table = Table(
        (
            "food",
            "scoops train/test",
            "line in r: MSE (g²)",
            "r²",
            "line in √(1−r): MSE (g²)",
            "r²",
            "logistic accuracy (%)",
            "SVM accuracy (%)",
        ),
        tuple(rows),
    )
    confusions = Table(
        ("food", "logistic (summed over the runs' test sets)", "SVM"),
        tuple(
            (
                g if g != "pooled" else "rice + peanuts",
                _confusion_sum(results, g, "logistic_confusion"),
                _confusion_sum(results, g, "svm_confusion"),
            )
            for g in groups
        ),
    )

    def plot(path: Path) -> None:
        import matplotlib.pyplot as plt

        fig, axes = plt.subplots(1, len(groups) - 1, figsize=(4.2 * (len(groups) - 1), 3.6), squeeze=False)
        r0 = results[0]
        for ax, g in zip(axes[0], groups[:-1], strict=True):
            d = r0[g]
            ax.scatter(d["train_correlation"], d["train_grams"], c="tab:red", s=14, label="train")
            ax.scatter(d["test_correlation"], d["test_grams"], c="black", s=14, label="test")
            xs = np.linspace(min(d["train_correlation"] + d["test_correlation"]), 1.0, 50)
            ax.plot(xs, d["intercept"] + d["slope"] * xs, c="tab:blue", label="line in r (paper)")
            ax.plot(
                xs,
                d["intercept_sqrt"] + d["slope_sqrt"] * np.sqrt(1.0 - xs),
                c="tab:green",
                label="line in √(1−r)",
            )
            ax.set_title(
                f"{g}: test MSE {fmt(d['mse'])} g² (r), {fmt(d['mse_sqrt'])} g² (√(1−r))", fontsize=9
            )
            ax.set_xlabel("Eq. 3 correlation (above the bowl)")
            ax.set_ylabel("grams reaching the mouth")
            ax.legend(fontsize=7)
        fig.suptitle(
            f"Correlation → grams on real sim scoops (split seed {plan_[0]['split_seed']}), as Fig. 6"
        )
        fig.tight_layout()
        fig.savefig(path, dpi=110)
        plt.close(fig)

    last = options.seed + len(results) - 1
    notes = (
        f"{len(results)} random 70/30 splits by scoop (seeds {options.seed}..{last}); "
        "mean ± std over the splits. Each food is fitted and scored on its own; 'rice + peanuts' pools "
        "the paper's two foods.",
        "The regression's x is the correlation of the image above the bowl after the lift (the flow's "
        "check) and its y the grams that reached the mouth; the classifiers see every image (above the "
        "bowl and at the mouth, full and tipped out), labelled empty when no grain was on the spoon.",
        "Two grams lines: the paper's, linear in the correlation r, and one linear in √(1−r) (Pearson's r "
        "of a histogram with a share p of new hues falls as p², so 1−r grows with the square of the "
        "food's area); the daemon's per-food model files use whichever scored better on the fit's splits.",
    )
    figures = {
        g: {k: _mean(results, g, k) for k in ("mse", "r2", "mse_sqrt", "r2_sqrt", "logistic", "svm")}
        for g in groups
    }
    return Report(
        (("Regression and classifiers, test part", table), ("Confusion matrices", confusions)),
        plot,
        notes,
        figures,
    )


EVALUATION = Evaluation(
    name="s1-classifiers",
    title="spoon check regression MSE, logistic and SVM accuracy",
    source="vision-augmented robot feeding, Food Detection results (Fig. 6-8)",
    default_runs=5,
    plan=plan,
    run=run,
    report=report,
)
