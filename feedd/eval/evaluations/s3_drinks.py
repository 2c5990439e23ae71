"""s3-drinks: the drinking paper's success count (13 of 13 runs), from ``feedd demo --flow drink``.

A run is one drink in a fresh sim world seeded seed + i (feedd/demos/drink.py: the demo is the
person, saying go at every gate and less when it has drunk). Success, the demo's own rule: some ml
reached the mouth, at most 5 ml spilled in the run's world, nothing on the table knocked over 1 cm,
and the cup back on its stand.
"""

from __future__ import annotations

import argparse
import asyncio
import statistics
from pathlib import Path

from feedd.eval.registry import EvalOptions, Evaluation, Report, RunKwargs, RunResult, Table
from feedd.eval.report import fmt


def plan(options: EvalOptions) -> list[RunKwargs]:
    return [{"seed": options.seed + i} for i in range(options.runs)]


def run(seed: int) -> RunResult:
    from feedd.demos import drink
    from feedd.eval.demo_config import demo_config

    config, scratch = demo_config(seed)
    with scratch:
        summary = asyncio.run(drink.run(config, argparse.Namespace(runs=1)))
    result = dict(summary["per_run"][0])
    return result


def report(options: EvalOptions, plan_: list[RunKwargs], results: list[RunResult]) -> Report:
    ok = [r for r in results if r["ok"]]
    durations = [float(r["duration_s"]) for r in ok]
    table = Table(
        ("measure", "sim", "paper"),
        (
            ("successful drinks", f"{len(ok)} of {len(results)}", "13 of 13"),
            (
                "time per drink (sim s, median)",
                fmt(statistics.median(durations) if durations else None, 1),
                "120-180",
            ),
            ("ml drunk per run (mean)", fmt(statistics.mean([float(r["ml"]) for r in results]), 1), "n/g"),
            (
                "ml spilled per run (mean)",
                fmt(statistics.mean([float(r["spilled_ml"]) for r in results]), 1),
                "n/g",
            ),
        ),
    )
    per_run = Table(
        ("seed", "ok", "sips", "ml", "spilled ml", "sim s", "stopped"),
        tuple(
            (
                str(r.get("seed", k["seed"])),
                "yes" if r["ok"] else "no",
                str(r["sips"]),
                fmt(float(r["ml"]), 1),
                fmt(float(r["spilled_ml"]), 1),
                fmt(float(r["duration_s"]), 1),
                str(
                    r.get("stopped")
                    or r.get("refused")
                    or (f"knocked {r['knocked_mm']} mm" if r.get("knocked_mm") else "")
                ),
            )
            for k, r in zip(plan_, results, strict=True)
        ),
    )

    def plot(path: Path) -> None:
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(6, 3.5))
        seeds = [k["seed"] for k in plan_]
        ax.bar(
            [str(s) for s in seeds],
            [float(r["duration_s"]) for r in results],
            color=["tab:green" if r["ok"] else "tab:red" for r in results],
        )
        ax.set_xlabel("seed")
        ax.set_ylabel("sim seconds, drink command to home")
        ax.set_title(f"Drinks: {len(ok)} of {len(results)} succeeded (green)")
        fig.tight_layout()
        fig.savefig(path, dpi=110)
        plt.close(fig)

    notes = (
        f"{len(results)} runs, seeds {options.seed}..{options.seed + len(results) - 1} (the paper: 13 runs).",
    )
    return Report(
        (("Drink success", table), ("Per run", per_run)),
        plot,
        notes,
        {"succeeded": len(ok), "runs": len(results)},
    )


EVALUATION = Evaluation(
    name="s3-drinks",
    title="drink success count",
    source="autonomous robotic assistant for drinking, experiments (13/13 runs)",
    default_runs=13,
    plan=plan,
    run=run,
    report=report,
)
