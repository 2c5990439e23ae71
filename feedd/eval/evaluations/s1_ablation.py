"""s1-ablation: grams per bite with and without the spoon feedback (re-scoop when the check says too
little), scooping at a random or a fixed point (the feeding paper, ablation study, Fig. 9).

A run is one meal of BITES bites of rice in a fresh sim world, as ``feedd demo`` serves it; each of
the four conditions gets the same seeds (the paper: the same random seed for every trial). Without
feedback the flow never re-scoops (meal.max_rescoops = 0): the scoop is served as it came, and an
empty one counts 0 g (the paper weighed every scoop).
"""

from __future__ import annotations

import asyncio
import statistics
from pathlib import Path

from feedd.eval.registry import EvalOptions, Evaluation, Report, RunKwargs, RunResult, Table
from feedd.eval.report import fmt

BITES = 2
FOOD = "rice"
CONDITIONS = (  # (feedback, policy)
    (True, "random"),
    (False, "random"),
    (True, "fixed"),
    (False, "fixed"),
)
# The paper's rice: first 20 bites of three trials; only the random-location pair is given as numbers.
PAPER_G = {(True, "random"): "4.8", (False, "random"): "3.2", (True, "fixed"): "n/g", (False, "fixed"): "n/g"}


def plan(options: EvalOptions) -> list[RunKwargs]:
    return [
        {"seed": options.seed + i, "feedback": feedback, "policy": policy, "bites": BITES, "food": FOOD}
        for feedback, policy in CONDITIONS
        for i in range(options.runs)
    ]


def run(seed: int, feedback: bool, policy: str, bites: int, food: str) -> RunResult:
    from feedd.cli import run_demo
    from feedd.eval.demo_config import demo_config

    meal: dict[str, object] = {"scoop_policy": policy}
    if not feedback:
        meal["max_rescoops"] = 0
    config, scratch = demo_config(seed, {"food": food}, meal)
    with scratch:
        summary = asyncio.run(run_demo(config, bites))
    served = [
        float(b["true_grams"] or 0.0) if b["result"] == "taken" else 0.0
        for b in summary["per_bite"]
        if b["result"] in ("taken", "no_food")
    ]
    return {
        "served_g": served,
        "estimated_g": [b["estimated_grams"] for b in summary["per_bite"]],
        "results": [b["result"] for b in summary["per_bite"]],
        "rescoops": summary["rescoops"],
        "spoon_path_m": summary["spoon_path_m"],
        "sim_time_s": summary["sim_time_s"],
        "wall_time_s": summary["wall_time_s"],
    }


def _label(feedback: bool, policy: str) -> str:
    return f"{policy} location, {'with' if feedback else 'without'} feedback"


def report(options: EvalOptions, plan_: list[RunKwargs], results: list[RunResult]) -> Report:
    by_condition: dict[tuple[bool, str], list[RunResult]] = {}
    for kwargs, result in zip(plan_, results, strict=True):
        by_condition.setdefault((kwargs["feedback"], kwargs["policy"]), []).append(result)
    rows = []
    figures: dict[str, object] = {}
    for condition in CONDITIONS:
        runs = by_condition.get(condition, [])
        grams = [g for r in runs for g in r["served_g"]]
        path = sum(r["spoon_path_m"] for r in runs)
        mean = statistics.mean(grams) if grams else None
        std = statistics.stdev(grams) if len(grams) > 1 else None
        rows.append(
            (
                _label(*condition),
                str(len(grams)),
                fmt(mean) + ("" if std is None else f" ± {std:.2f}"),
                PAPER_G[condition],
                str(sum(r["rescoops"] for r in runs)),
                fmt(sum(grams) / path if path > 0 else None),
            )
        )
        figures[_label(*condition)] = {"grams_per_bite": mean, "bites": len(grams)}
    table = Table(
        (
            "condition",
            "bites",
            "sim: g per bite (mean ± std)",
            "paper: g per bite (rice)",
            "re-scoops",
            "g per m of spoon path",
        ),
        tuple(rows),
    )

    def plot(path: Path) -> None:
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(6.5, 4))
        for condition in CONDITIONS:
            total_g, total_m, xs, ys = 0.0, 0.0, [0.0], [0.0]
            for r in by_condition.get(condition, []):
                per = r["spoon_path_m"] / max(1, len(r["served_g"]))
                for g in r["served_g"]:
                    total_g += g
                    total_m += per
                    xs.append(total_m)
                    ys.append(total_g)
            style = "-" if condition[1] == "random" else ":"
            colour = "tab:green" if condition[0] else "tab:red"
            ax.plot(xs, ys, style, color=colour, label=_label(*condition))
        ax.set_xlabel("spoon path (m), re-scoops included")
        ax.set_ylabel("grams served")
        ax.set_title(f"{FOOD}: food served against distance (as Fig. 9)")
        ax.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(path, dpi=110)
        plt.close(fig)

    notes = (
        f"{options.runs} meal(s) of {BITES} bites of {FOOD} per condition, seeds {options.seed}.."
        f"{options.seed + options.runs - 1} (the paper: the first 20 bites of 3 trials).",
        "Grams are the sim's truth: what the person ate at the mouth (a no-food bite counts 0 g). The "
        "spoon path includes the trips to the mouth and back (the paper dumped on a scale and added 49 cm "
        "each way).",
    )
    return Report((("Grams per bite", table),), plot, notes, figures)


EVALUATION = Evaluation(
    name="s1-ablation",
    title="grams per bite with/without spoon feedback, random/fixed scoop location",
    source="vision-augmented robot feeding, ablation study (Fig. 9; rice 4.8 g vs 3.2 g)",
    default_runs=1,
    plan=plan,
    run=run,
    report=report,
)
