"""Fit portion control's f2D and f3D (food area / volume at the stop -> grams) on real sim scoops.

    .venv/bin/python bench/fit_portion.py [--food rice] [--scoops 24] [--seeds 11 12] [--speed 0.015]
                                          [--save trials.json | --load trials.json] [--write]

The paper's procedure (Sec. 5): scoop at Eq. 3's constant speed V, stop when the estimate passes a
threshold, lift, weigh; f is the curve from the measure at the stop to the grams weighed. Each scoop
is a trial of sim/portion_trials.py (the demonstrated scoop made a level drag and re-timed to V, as
the feed flow does; both measures every frame; the flow's lift after a stop; the sim's true grams).
Half the scoops stop on an area threshold and half on a volume threshold, each drawn uniformly up to
what a whole scoop reached. Scoops that ran to their end without reaching the threshold are
reported and left out of the fit (they are the flow's "ended short").

Both measures at every stop go into both fits (the volume at an area-triggered stop is still a volume
at a stop). ``fit_monotone`` refuses a curve whose grams fall with the measure, with the reason; the
held-out check fits on the even trials and reports the odd ones. ``--write`` stores the fit in
feedd/data/portion_<food>.json, with the seeds: check it on other seeds (feedd demo --portion 2d).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import sys
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from feedd.config import load_config
from feedd.errors import BadInput
from feedd.vision.portion import fit_monotone
from feedd.vision.portion.stored import calibration_path
from sim.portion_trials import PortionRig, SeriesRow, Trial, describe


async def scoops_on_seed(
    food: str,
    count: int,
    seed: int,
    speed: float,
    rate_hz: float,
    whole_first: bool,
    series: list[SeriesRow] | None = None,
) -> list[Trial]:
    trials: list[Trial] = []
    async with PortionRig(food, seed, rate_hz) as rig:
        assert rig.head is not None
        # Thresholds are drawn between the least and the most a whole scoop showed once it was past its
        # insertion (the flow stops no scoop before that: PortionWatch.armed_from_s).
        ranges = {"2d": (0.3 * rig.head.tool_area_px, 0.9 * rig.head.tool_area_px), "3d": (0.5, 6.0)}
        for index in range(count):
            whole = whole_first and index == 0
            trigger = "run" if whole else ("2d" if index % 2 == 0 else "3d")
            threshold = math.inf if whole else float(rig.rng.uniform(*ranges[trigger]))
            trial = await rig.scoop(trigger, threshold, speed, series=series if whole else None)
            if whole and math.isfinite(trial.armed_area_px[0]):
                ranges = {"2d": trial.armed_area_px, "3d": trial.armed_volume_cm3}
                print(f"  thresholds drawn in: {ranges}")
            trials.append(trial)
            print("  " + describe(trial), flush=True)
    return trials


def fit_report(trials: list[Trial]) -> dict[str, object]:
    """Fit f2D and f3D on the stopped trials; the held-out error on every other trial."""
    used = [t for t in trials if t.stopped and math.isfinite(t.volume_cm3) and math.isfinite(t.grams)]
    grams = np.array([t.grams for t in used])
    out: dict[str, object] = {"trials": len(trials), "stopped": len(used)}
    for key, unit, values in (
        ("f2d", "px", np.array([t.area_px for t in used])),
        ("f3d", "cm3", np.array([t.volume_cm3 for t in used])),
    ):
        try:
            full = fit_monotone(values, grams, unit=unit)
            half = fit_monotone(values[::2], grams[::2], unit=unit)
        except BadInput as exc:
            print(f"  {key}: refused: {exc.message}")
            out[key] = None
            continue
        predicted = np.array([half.grams(v) for v in values[1::2]])
        truth = np.maximum(
            grams[1::2], 0.5
        )  # relative to at least half a gram: an empty stop is not infinitely off
        error = np.abs(predicted - grams[1::2]) / truth
        r = float(np.corrcoef(values, grams)[0, 1]) if len(used) > 2 else math.nan
        print(
            f"  {key}: {len(used)} stops, r {r:.3f}; fitted on the even, the odd: mean |error| "
            f"{100 * error.mean():.1f} %, worst {100 * error.max():.1f} %; knots "
            f"{np.round(full.knots_x, 2).tolist()} -> {np.round(full.knots_grams, 2).tolist()}"
        )
        out[key] = {
            **full.as_config(),
            "held_out_mean_error": round(float(error.mean()), 4),
            "held_out_worst_error": round(float(error.max()), 4),
            "r": round(r, 4),
        }
    out["capacity_grams"] = round(float(grams.max()), 3) if used else 0.0
    return out


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--food", default="rice")
    parser.add_argument("--scoops", type=int, default=24, help="scoops per seed (the first runs whole)")
    parser.add_argument("--seeds", type=int, nargs="+", default=[11, 12])
    parser.add_argument("--speed", type=float, default=None, help="Eq. 3's V, m/s (default: the config's)")
    parser.add_argument("--save", default=None, help="write the trials to this JSON file")
    parser.add_argument("--load", default=None, help="refit trials saved with --save")
    parser.add_argument("--series", action="store_true", help="print the first (whole) scoop frame by frame")
    parser.add_argument(
        "--write", action="store_true", help="store the fit in feedd/data/portion_<food>.json"
    )
    args = parser.parse_args()
    config = load_config(environ={})
    speed = args.speed or config.meal.portion_speed_mps
    started = time.perf_counter()
    if args.load:
        trials = [Trial(**row) for row in json.loads(Path(args.load).read_text())["trials"]]
    else:
        trials = []
        series: list[SeriesRow] | None = [] if args.series else None
        for seed in args.seeds:
            trials += asyncio.run(
                scoops_on_seed(
                    args.food, args.scoops, seed, speed, config.vision.portion.rate_hz, True, series
                )
            )
        for t, area, volume, grams, tilt in series or []:
            print(
                f"  t {t:5.2f} s  area {area:5.0f} px  volume {volume:5.2f} cm3  {grams:5.2f} g  "
                f"tilt {tilt:4.1f}"
            )
    wall = time.perf_counter() - started
    print(f"{len(trials)} scoops of {args.food} at {1000 * speed:.0f} mm/s in {wall:.0f} s")
    if args.save:
        Path(args.save).write_text(json.dumps({"trials": [asdict(t) for t in trials]}, indent=1))
    report = fit_report(trials)
    if not args.write:
        return
    if report.get("f2d") is None:
        raise SystemExit("f2D was refused: nothing written")
    seeds = sorted({t.seed for t in trials})
    document = {
        "food": args.food,
        "camera": [160, 120],
        "speed_mps": speed,
        "capacity_grams": report["capacity_grams"],
        "f2d": report["f2d"],
        "f3d": report["f3d"],
        "fit": {
            "command": f"python bench/fit_portion.py --food {args.food} --scoops {args.scoops} "
            f"--seeds {' '.join(map(str, seeds))} --write",
            "seeds": seeds,
            "scoops": report["trials"],
            "stopped": report["stopped"],
            "note": "stops at thresholds drawn up to a whole scoop's measure; measure at the stop -> true "
            "grams on the lifted spoon (the sim's ground truth)",
        },
    }
    path = calibration_path(args.food)
    path.write_text(json.dumps(document, indent=1) + "\n")
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
