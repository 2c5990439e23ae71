"""s2-tables (the portion-control paper's Tables 1-2, Eq. 8, Fig. 7): the report's arithmetic on made-up
runs, and one real sim world's portion trials (a stop at a threshold, a scoop that never reaches one)."""

from __future__ import annotations

import asyncio
import math
import statistics
from pathlib import Path
from typing import Any

import pytest

from feedd.eval.registry import EvalOptions
from feedd.eval.report import write_report
from sim.evaluations import s2_tables


def _trial(grams: float, stopped: bool = True, stop_s: float = 20.0) -> dict[str, Any]:
    return {"grams": grams, "stopped": stopped, "stop_s": stop_s}


def _results(options: EvalOptions, grams_of: Any) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    plan = s2_tables.plan(options)
    results = [
        {
            "tool_area_px": 1700.0,
            "thresholds": [],
            "order": [0, 1, 2, 3, 4],
            "trials": [_trial(grams_of(kw, i)) for i in range(5)],
        }
        for kw in plan
    ]
    return plan, results


def test_the_plan_gives_every_measure_and_speed_the_same_seeds(tmp_path: Path) -> None:
    plan = s2_tables.plan(EvalOptions(runs=2, seed=40, out=tmp_path))
    assert len(plan) == 2 * 3 * 2
    for mode in ("2d", "3d"):
        for speed in (0.010, 0.015, 0.030):
            assert [kw["seed"] for kw in plan if kw["mode"] == mode and kw["speed_mps"] == speed] == [40, 41]


def test_cells_give_mean_and_relative_spread_and_eq8_and_the_crossover(tmp_path: Path) -> None:
    options = EvalOptions(runs=2, seed=1, out=tmp_path)

    # 2D's spread grows with speed, 3D's grows faster: they cross between 10 and 15 mm/s.
    spread = {
        ("2d", 10): 0.2,
        ("2d", 15): 0.3,
        ("2d", 30): 0.4,
        ("3d", 10): 0.1,
        ("3d", 15): 0.5,
        ("3d", 30): 0.9,
    }

    def grams_of(kw: dict[str, Any], i: int) -> float:
        half = spread[kw["mode"], round(1000 * kw["speed_mps"])]
        return (i + 1) * (1.0 + (half if kw["seed"] == 1 else -half))

    plan, results = _results(options, grams_of)
    report = s2_tables.report(options, plan, results)
    cell = report.figures["2d_10mm_s"]
    assert cell["m_avg_g"] == pytest.approx([1, 2, 3, 4, 5])
    # Two scoops at (1 + h) g and (1 - h) g: sd = h * sqrt(2), relative to a mean of 1.
    assert cell["sigma_pct"] == pytest.approx([100 * 0.2 * math.sqrt(2)] * 5)
    assert cell["stopped"] == ["2/2"] * 5
    bars = report.figures["sigma_bar"]
    assert bars["3d"][2] == pytest.approx(100 * 0.9 * math.sqrt(2))
    # 3D - 2D: -0.1 at 10 mm/s, +0.2 at 15: zero a third of the way.
    assert report.figures["crossover_mm_s"] == pytest.approx(10 + 5 / 3)
    eq8 = report.tables[2][1]
    assert eq8.rows[0][2] == f"{statistics.mean((12.36, 10.05, 7.22, 5.63, 5.38)):.2f}"  # the paper's 8.13
    # The paper's own tables cross at 12.8 by the same interpolation (its text reads 12.6 off Fig. 7).
    assert eq8.rows[-1][:3] == ("crossover [mm/s]", "11.7", "12.8 from the tables (the text: 12.6, Fig. 7)")
    paths = write_report(s2_tables.EVALUATION, options, plan, results, report)
    page = paths[0].read_text()
    assert "Table 1 (2D)" in page and "paper 4000 px" in page and "140.4" in page
    assert paths[1].stat().st_size > 10_000  # the PNG was drawn


def test_an_empty_spoon_has_no_relative_spread_and_no_crossover_is_claimed(tmp_path: Path) -> None:
    options = EvalOptions(runs=2, seed=1, out=tmp_path)
    plan, results = _results(options, lambda kw, i: 0.0 if i == 0 else 1.0 + 0.1 * kw["seed"])
    report = s2_tables.report(options, plan, results)
    assert report.figures["2d_15mm_s"]["sigma_pct"][0] is None  # under 0.1 g on average: n/a
    assert report.figures["sigma_bar"]["2d"] == [None, None, None]  # Eq. 8 needs every threshold
    assert report.figures["crossover_mm_s"] is None
    assert report.tables[0][1].rows[1][2] == "n/a"


def _armed_from(speed_mps: float) -> float:
    from feedd.motion.scoop import collection_window, constant_speed_demo, level_drag_demo, load_scoop_demo

    return collection_window(constant_speed_demo(level_drag_demo(load_scoop_demo()), speed_mps))[0]


def test_only_scoops_that_stopped_count_and_an_early_stop_is_counted(tmp_path: Path) -> None:
    options = EvalOptions(runs=3, seed=1, out=tmp_path)
    plan = s2_tables.plan(options)
    early = _armed_from(0.010) + 0.01  # stopped on the first armed frame
    later = _armed_from(0.010) + 3.0  # 3 s into the drag

    def result(kw: dict[str, Any]) -> dict[str, Any]:
        seed = kw["seed"]
        # Threshold 0: the third seed ran its whole drag (9 g, no stop); the first stopped at arming.
        first = (
            _trial(9.0, stopped=False)
            if seed == 3
            else _trial(1.0 + seed, stop_s=early if seed == 1 else later)
        )
        return {
            "tool_area_px": 1700.0,
            "thresholds": [],
            "order": [4, 3, 2, 1, 0],
            "trials": [first] + [_trial(1.0)] * 4,
        }

    report = s2_tables.report(options, plan, [result(kw) for kw in plan])
    cell = report.figures["2d_10mm_s"]
    assert cell["m_avg_g"][0] == pytest.approx(2.5)  # (2 + 3) / 2: the 9 g whole drag is not in it
    assert cell["stopped"][0] == "2/3" and cell["at_arming"][0] == "1"
    table = report.tables[0][1]
    assert table.rows[4][1].startswith("sim g of scoops that never") and table.rows[4][2] == "9.00"


def test_a_crossover_the_wrong_way_is_not_called_one() -> None:
    # 3D steadier at speed, 2D at the slow end: the reverse of the paper's finding.
    assert s2_tables._crossing([10, 15, 30], [5.0, 5.0, 5.0], [6.0, 4.0, 1.0]) is None
    assert s2_tables._crossing([10, 15, 30], [5.0, 5.0, 5.0], [6.0, 4.0, 1.0], rising=False) == pytest.approx(
        12.5
    )
    assert s2_tables._crossing([10, 15, 30], [5.0, 5.0, 5.0], [5.0, 6.0, 7.0]) is None  # never 3D-better
    assert s2_tables._crossing([10, 15, 30], [5.0, None, 5.0], [4.0, 9.0, 6.0]) == pytest.approx(10 + 20 / 2)


@pytest.mark.sim
@pytest.mark.slow
def test_a_portion_trial_stops_at_its_threshold_and_one_out_of_reach_runs_its_whole_drag() -> None:
    from sim.portion_trials import PortionRig

    async def trials() -> tuple[Any, Any, float]:
        async with PortionRig("rice", 7, 30.0) as rig:
            assert rig.head is not None
            low = await rig.scoop("2d", 0.3 * rig.head.tool_area_px, 0.03)
            never = await rig.scoop("3d", 1e9, 0.03)
            return low, never, float(rig.head.tool_area_px)

    low, never, tool_area = asyncio.run(trials())
    assert low.stopped and low.area_px >= 0.3 * tool_area
    assert low.stop_s >= _armed_from(0.03)  # no stop before the insertion ended
    assert not never.stopped
    assert low.stop_s < never.stop_s  # the whole drag is longer than a stopped one
    assert math.isfinite(low.grams) and low.grams >= 0.0 and math.isfinite(never.grams)
