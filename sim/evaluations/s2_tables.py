"""s2-tables: the portion-control paper's Tables 1-2 and Fig. 7 in the sim.

The paper (Sec. 5): for each of five thresholds on the measure (2D food area A_d, 3D food volume V_d)
and three scoop speeds (10, 15, 30 mm/s), N_e = 10 scoops that stop at the threshold, each weighed:
the mean grams and the relative standard deviation sigma_% per cell, Eq. 8's mean sigma_% per speed,
and Fig. 7's crossover speed where 2D's spread falls below 3D's (about 12.6 mm/s).

Here a run is one fresh sim world of rice (seed S + i) scooped once at each threshold of one measure
and one speed (sim/portion_trials.py: the flow's level drag at Eq. 3's constant speed, the stop
armed after the insertion, the flow's lift, the sim's true grams on the lifted spoon). The thresholds
go in an order drawn from the seed (randomised, not balanced), so the pile's wear is not tied to
the threshold. Each
(measure, speed) gets the same seeds. ``--runs`` is N_e.

The spoon is not the paper's skimmer: its thresholds are scaled to what this spoon camera sees (2D: a
fraction of the empty spoon head's visible area in the 160x120 spoon camera; 3D: cm^3 in the Eq. 6
cylinder round the spoon head), and a spoonful is a few grams where the skimmer took 30-150 g. The
paper's figures stand beside ours by the threshold's rank (its 4000-12000 px, 30-150 cm^3).
"""

from __future__ import annotations

import asyncio
import itertools
import math
import statistics
from dataclasses import asdict
from pathlib import Path
from typing import Any

from feedd.eval.registry import EvalOptions, Evaluation, Report, RunKwargs, RunResult, Table
from feedd.eval.report import fmt
from feedd.motion.scoop import collection_window, constant_speed_demo, level_drag_demo, load_scoop_demo

FOOD = "rice"
SPEEDS_MPS = (0.010, 0.015, 0.030)
# Chosen before any reported run, by bench/fit_portion.py's rule (up to what one whole scoop showed once
# armed, seed 21): 2D, fifths of the most of the spoon head the food covered there (1705 of 2645 px,
# 64 %); 3D, cm^3 across its 4.7-12.1. (A first grid of 30-90 % of the head, read as if that scoop had
# covered all of it, left three of the five 2D columns unreached at seeds 300-302: no 2D scoop covered
# more than 56 % of the head.)
AREA_FRACTIONS = (0.128, 0.256, 0.384, 0.512, 0.64)
VOLUMES_CM3 = (5.0, 6.5, 8.0, 9.5, 11.0)
MODES = ("2d", "3d")

# The paper's Tables 1 and 2: thresholds, then per speed (mm/s) the mean grams and sigma_% per threshold.
PAPER_THRESHOLDS = {"2d": (4000, 6000, 8000, 10000, 12000), "3d": (30, 60, 90, 120, 150)}
PAPER_UNITS = {"2d": "px", "3d": "cm^3"}
PAPER: dict[str, dict[int, tuple[tuple[float, ...], tuple[float, ...]]]] = {
    "2d": {
        10: ((35.5, 56.8, 72.1, 110.4, 140.4), (12.36, 10.05, 7.22, 5.63, 5.38)),
        15: ((33.6, 57.4, 82.7, 112.8, 135.0), (10.66, 9.83, 6.99, 7.57, 5.99)),
        30: ((40.3, 68.1, 89.2, 104.5, 144.8), (14.26, 11.17, 11.04, 5.28, 5.36)),
    },
    "3d": {
        10: ((28.3, 68.2, 95.8, 113.4, 133.2), (15.41, 3.76, 4.22, 6.09, 3.93)),
        15: ((42.3, 58.0, 89.3, 107.4, 125.2), (14.73, 13.31, 7.34, 5.95, 5.21)),
        30: ((25.7, 59.7, 73.5, 111.5, 134.4), (25.7, 13.71, 11.69, 9.09, 10.69)),
    },
}
PAPER_CROSSOVER_MM_S = 12.6
# Below this mean a relative spread says nothing (an empty spoon's grams are noise around 0).
MIN_MEAN_FOR_SIGMA_G = 0.1


def plan(options: EvalOptions) -> list[RunKwargs]:
    return [
        {"seed": options.seed + i, "mode": mode, "speed_mps": speed, "food": FOOD}
        for mode in MODES
        for speed in SPEEDS_MPS
        for i in range(options.runs)
    ]


def run(seed: int, mode: str, speed_mps: float, food: str) -> RunResult:
    return asyncio.run(_run(seed, mode, speed_mps, food))


async def _run(seed: int, mode: str, speed_mps: float, food: str) -> RunResult:
    from feedd.config import load_config
    from sim.portion_trials import PortionRig

    rate_hz = load_config(environ={}).vision.portion.rate_hz
    async with PortionRig(food, seed, rate_hz) as rig:
        assert rig.head is not None
        tool_area = float(rig.head.tool_area_px)
        thresholds = [f * tool_area for f in AREA_FRACTIONS] if mode == "2d" else list(VOLUMES_CM3)
        order = [int(i) for i in rig.rng.permutation(len(thresholds))]
        trials: dict[int, dict[str, Any]] = {}
        for i in order:
            trials[i] = asdict(await rig.scoop(mode, thresholds[i], speed_mps))
    return {
        "tool_area_px": tool_area,
        "thresholds": thresholds,
        "order": order,
        "trials": [trials[i] for i in range(len(thresholds))],
    }


def _finite(value: object) -> bool:
    return isinstance(value, int | float) and math.isfinite(value)


def _stopped_grams(trials: list[dict[str, Any]]) -> list[float]:
    """The grams of the scoops that stopped at their threshold: the paper's experiment. A scoop that ran
    its whole drag without reaching it did not measure the threshold (it is counted apart)."""
    return [float(t["grams"]) for t in trials if t["stopped"] and _finite(t["grams"])]


def _mean_sigma(grams: list[float]) -> tuple[float | None, float | None]:
    """The mean and the relative standard deviation sigma_% (sample sd over the mean, in %)."""
    if not grams:
        return None, None
    mean = statistics.mean(grams)
    if len(grams) < 2 or mean < MIN_MEAN_FOR_SIGMA_G:
        return mean, None
    return mean, 100.0 * statistics.stdev(grams) / mean


def _crossing(
    speeds_mm: list[float], two_d: list[float | None], three_d: list[float | None], rising: bool = True
) -> float | None:
    """Fig. 7's crossover: the speed (mm/s, linear between the measured speeds) where 3D's mean spread
    goes from below 2D's (3D better, slower) to at or above it (2D better, faster). ``rising=False``
    finds the reverse (3D better at the faster speed), which is no crossover in the paper's sense."""
    points = [
        (v, (b - a) if rising else (a - b))
        for v, a, b in zip(speeds_mm, two_d, three_d, strict=True)
        if a is not None and b is not None
    ]
    for (v0, d0), (v1, d1) in itertools.pairwise(points):
        if d0 < 0.0 <= d1:
            return v0 + (v1 - v0) * -d0 / (d1 - d0)
    return None


def _paper_mean_sigma(mode: str, speed_mm: int) -> float:
    return statistics.mean(PAPER[mode][speed_mm][1])


def _armed_from_s(speed_mps: float) -> float:
    """When the stop is first armed in a scoop at this speed: the end of the insertion."""
    return collection_window(constant_speed_demo(level_drag_demo(load_scoop_demo()), speed_mps))[0]


def report(options: EvalOptions, plan_: list[RunKwargs], results: list[RunResult]) -> Report:
    from feedd.config import load_config

    rate_hz = load_config(environ={}).vision.portion.rate_hz
    # cells[mode][speed_mm][threshold index] -> trials (each run lists its trials by threshold index)
    cells: dict[str, dict[int, list[list[dict[str, Any]]]]] = {
        m: {round(1000 * v): [[] for _ in range(5)] for v in SPEEDS_MPS} for m in MODES
    }
    tool_areas: list[float] = []
    for kwargs, result in zip(plan_, results, strict=True):
        speed_mm = round(1000 * kwargs["speed_mps"])
        tool_areas.append(result["tool_area_px"])
        for i, trial in enumerate(result["trials"]):
            cells[kwargs["mode"]][speed_mm][i].append(trial)
    area_px = statistics.median(tool_areas) if tool_areas else math.nan
    armed_from = {round(1000 * v): _armed_from_s(v) for v in SPEEDS_MPS}

    def at_arming(trial: dict[str, Any], speed_mm: int) -> bool:
        # Stopped by the first frame or two once armed: the threshold was passed before the drag began.
        return bool(trial["stopped"]) and float(trial["stop_s"]) - armed_from[speed_mm] < 2.0 / rate_hz

    tables: list[tuple[str, Table]] = []
    sigma_bar: dict[str, list[float | None]] = {}
    figures: dict[str, Any] = {}
    for mode in MODES:
        if mode == "2d":
            labels = [f"{100 * f:.0f} % ({f * area_px:.0f} px)" for f in AREA_FRACTIONS]
            title = "Table 1 (2D): grams at the stop by A_d (share of the spoon head's area) and V"
        else:
            labels = [f"{v:g} cm^3" for v in VOLUMES_CM3]
            title = "Table 2 (3D): grams at the stop by V_d and V"
        paper_labels = [f"{t} {PAPER_UNITS[mode]}" for t in PAPER_THRESHOLDS[mode]]
        headers = (
            "V [mm/s]",
            "row",
            *(f"{a} / paper {b}" for a, b in zip(labels, paper_labels, strict=True)),
        )
        rows: list[tuple[str, ...]] = []
        sigma_bar[mode] = []
        for speed_mm, by_threshold in cells[mode].items():
            means, sigmas, stopped, early, ran_out = [], [], [], [], []
            for trials in by_threshold:
                mean, sigma = _mean_sigma(_stopped_grams(trials))
                means.append(mean)
                sigmas.append(sigma)
                stopped.append(f"{sum(bool(t['stopped']) for t in trials)}/{len(trials)}")
                early.append(str(sum(at_arming(t, speed_mm) for t in trials)))
                out = [float(t["grams"]) for t in trials if not t["stopped"] and _finite(t["grams"])]
                ran_out.append(", ".join(f"{g:.2f}" for g in out) or "-")
            known = [s for s in sigmas if s is not None]
            sigma_bar[mode].append(statistics.mean(known) if len(known) == len(sigmas) else None)
            paper_m, paper_s = PAPER[mode][speed_mm]
            rows.append((str(speed_mm), "sim m_avg [g], stopped scoops", *(fmt(m) for m in means)))
            rows.append((str(speed_mm), "sim sigma_%", *(fmt(s, 1) for s in sigmas)))
            rows.append((str(speed_mm), "sim stopped at the threshold", *stopped))
            rows.append((str(speed_mm), "  of them within 2 frames of arming", *early))
            rows.append((str(speed_mm), "sim g of scoops that never reached it", *ran_out))
            rows.append((str(speed_mm), "paper m_avg [g]", *(f"{m:g}" for m in paper_m)))
            rows.append((str(speed_mm), "paper sigma_%", *(f"{s:g}" for s in paper_s)))
            figures[f"{mode}_{speed_mm}mm_s"] = {
                "m_avg_g": means,
                "sigma_pct": sigmas,
                "stopped": stopped,
                "at_arming": early,
            }
        tables.append((title, Table(headers, tuple(rows))))

    speeds_mm = [1000 * v for v in SPEEDS_MPS]
    crossover = _crossing(speeds_mm, sigma_bar["2d"], sigma_bar["3d"])
    reversed_at = _crossing(speeds_mm, sigma_bar["2d"], sigma_bar["3d"], rising=False)
    paper_2d = [_paper_mean_sigma("2d", round(v)) for v in speeds_mm]
    paper_3d = [_paper_mean_sigma("3d", round(v)) for v in speeds_mm]
    paper_crossover = _crossing(speeds_mm, list(paper_2d), list(paper_3d))
    eq8_rows = []
    for k, speed_mm in enumerate(round(v) for v in speeds_mm):
        eq8_rows.append(
            (
                str(speed_mm),
                fmt(sigma_bar["2d"][k], 1),
                f"{paper_2d[k]:.2f}",
                fmt(sigma_bar["3d"][k], 1),
                f"{paper_3d[k]:.2f}",
            )
        )
    sim_cross = fmt(crossover, 1)
    if crossover is None and reversed_at is not None:
        sim_cross = f"none (reversed: 3D steadier above {reversed_at:.1f})"
    paper_cross = f"{fmt(paper_crossover, 1)} from the tables (the text: {PAPER_CROSSOVER_MM_S:g}, Fig. 7)"
    eq8_rows.append(("crossover [mm/s]", sim_cross, paper_cross, "", ""))
    tables.append(
        (
            "Eq. 8 and Fig. 7: mean sigma_% over the thresholds per speed, and the crossover",
            Table(("V [mm/s]", "sim 2D", "paper 2D", "sim 3D", "paper 3D"), tuple(eq8_rows)),
        )
    )
    figures["sigma_bar"] = sigma_bar
    figures["crossover_mm_s"] = crossover
    figures["reversed_crossover_mm_s"] = reversed_at

    def plot(path: Path) -> None:
        import matplotlib.pyplot as plt

        fig, axes = plt.subplots(1, 3, figsize=(13, 4))
        for ax, mode in zip(axes[:2], MODES, strict=True):
            xs = [100 * f for f in AREA_FRACTIONS] if mode == "2d" else list(VOLUMES_CM3)
            for speed_mm, by_threshold in cells[mode].items():
                grams = [_stopped_grams(trials) for trials in by_threshold]
                means = [statistics.mean(g) if g else math.nan for g in grams]
                stds = [statistics.stdev(g) if len(g) > 1 else 0.0 for g in grams]
                ax.errorbar(xs, means, yerr=stds, marker="o", capsize=3, label=f"{speed_mm} mm/s")
            ax.set_xlabel("A_d (% of the spoon head)" if mode == "2d" else "V_d (cm^3)")
            ax.set_ylabel("grams on the lifted spoon (sim truth)")
            ax.set_title(f"{mode.upper()}: grams of stopped scoops (as Fig. 6)")
            ax.legend(fontsize=8)
        ax = axes[2]
        for mode, colour, paper in (("2d", "tab:blue", paper_2d), ("3d", "tab:orange", paper_3d)):
            sim = [math.nan if s is None else s for s in sigma_bar[mode]]
            ax.plot(speeds_mm, sim, "o-", color=colour, label=f"sim {mode.upper()}")
            ax.plot(speeds_mm, paper, "s:", color=colour, label=f"paper {mode.upper()}")
        ax.set_xlabel("scoop speed V (mm/s)")
        ax.set_ylabel("mean sigma_% over the thresholds (Eq. 8)")
        ax.set_title("speed against spread (as Fig. 7)")
        ax.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(path, dpi=110)
        plt.close(fig)

    notes = (
        f"N_e = {options.runs} scoop(s) per cell (the paper: 10), seeds {options.seed}.."
        f"{options.seed + options.runs - 1}, each (measure, speed) on the same seeds and scoop points; "
        f"{FOOD}. With {options.runs} scoops a standard deviation is known to within a factor of several, "
        "so Eq. 8's means and the crossover are indications, not findings.",
        "Not the paper's tool: a spoonful is a few grams where its skimmer took 30-150 g, so the sim's "
        "columns stand beside the paper's by the threshold's rank only (its 4000-12000 px of a 640x480 "
        "wrist camera, 30-150 cm^3; ours a share of the empty spoon head's area in the 160x120 spoon "
        "camera, and cm^3 in Eq. 6's cylinder round the spoon head).",
        f"Both measures run at the flow's portion rate, {rate_hz:g} Hz, and the lockstep sim waits for "
        "each estimate, so a stop is never late for computing: the paper's reason for 3D's overshoot at "
        "speed (3D at 10 Hz against 2D at 60 Hz) is absent here.",
        "Grams are the sim's truth on the spoon, lifted as the flow lifts a stopped scoop and held above "
        "the bowl (the paper poured each into a bowl on a scale). m_avg and sigma_% are over the scoops "
        "that stopped at their threshold; those that ran their whole drag without reaching it are listed "
        "apart. 'Within 2 frames of arming': the measure had passed the threshold before the drag began "
        "(the food round the spoon at the end of its insertion), so that stop measured the pile, not the "
        "spoon's load.",
        f"sigma_% is n/a under two stopped scoops or a mean under {MIN_MEAN_FOR_SIGMA_G} g; Eq. 8's mean "
        "needs every threshold's sigma_%. The five thresholds go in an order drawn from each seed "
        "(randomised, not balanced: with few seeds a threshold can keep its place in the order).",
        "The mountain case (a 7 cm peak of food) is not run: the sim's rice grains are spheres that do "
        "not hold a heap (550 grains dropped as a peak settle to 0.7 cm of relief in the 7 cm bowl).",
    )
    return Report(tuple(tables), plot, notes, figures)


EVALUATION = Evaluation(
    name="s2-tables",
    title="portion control: grams and spread by threshold and speed, 2D and 3D",
    source="vision-based portion control, Tables 1-2, Eq. 8 and Fig. 7 (crossover about 12.6 mm/s)",
    default_runs=3,
    plan=plan,
    run=run,
    report=report,
)
