"""The evaluation harness (feedd/eval): the registry, the page it writes, the local worker pool, and
``feedd eval`` refusing what it cannot run."""

from __future__ import annotations

import importlib
import json
import sys
from pathlib import Path

import pytest

from feedd import cli
from feedd.errors import BadInput
from feedd.eval.registry import EvalOptions, Evaluation, Report, Table, evaluations, get_evaluation
from feedd.eval.report import command_line, saved_runs, write_report
from feedd.eval.runner import run_local, run_plan

NAMES = {"s1-ablation", "s1-classifiers", "s2-tables", "s3-drinks", "s3-occlusion"}


def square_and_tag(x: int, tag: str) -> dict[str, object]:
    """A run for the worker pool: module-level, so a forkserver worker imports it by name."""
    import os

    return {"value": x * x, "tag": tag, "pid": os.getpid()}


def test_every_evaluation_is_registered_with_a_module_level_run() -> None:
    found = evaluations()
    assert set(found) >= NAMES
    for name, evaluation in found.items():
        assert evaluation.name == name
        assert evaluation.default_runs >= 1
        # Importable by a worker by name: a module of the package, or one an entry point names (the sim's).
        assert evaluation.run.__module__.startswith(("feedd.eval.evaluations.", "sim.evaluations."))
        module = importlib.import_module(evaluation.run.__module__)
        assert getattr(module, evaluation.run.__name__) is evaluation.run


def test_an_entry_point_that_gives_no_evaluation_is_refused_with_where_it_came_from(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    from importlib.metadata import EntryPoint

    from feedd.eval import registry

    group = registry.ENTRY_POINT_GROUP
    bad = EntryPoint("broken", "feedd.errors:BadInput", group)
    monkeypatch.setattr(
        registry, "entry_points", lambda group: [bad] if group == registry.ENTRY_POINT_GROUP else []
    )
    with pytest.raises(
        BadInput, match=r"the entry point broken = feedd\.errors:BadInput does not give an Evaluation"
    ):
        evaluations()
    for point, message in (
        (
            EntryPoint("gone", "no_such_module:EVALUATION", group),
            "gone = no_such_module:EVALUATION cannot be loaded",
        ),
        (EntryPoint("other", "sim.evaluations.s2_tables:EVALUATION", group), "under the name 'other'"),
        (EntryPoint("s3-drinks", "feedd.eval.evaluations.s3_drinks:EVALUATION", group), "two evaluations"),
    ):
        monkeypatch.setattr(registry, "entry_points", lambda group, p=point: [p])
        with pytest.raises(BadInput, match=message):
            evaluations()


def test_an_unknown_name_is_refused_with_the_list_of_names() -> None:
    with pytest.raises(BadInput) as err:
        get_evaluation("s9-nothing")
    assert "no evaluation named 's9-nothing'" in err.value.message
    for name in NAMES:
        assert name in err.value.message


@pytest.mark.parametrize("runs", [0, -3])
def test_fewer_than_one_run_is_refused(runs: int, tmp_path: Path) -> None:
    with pytest.raises(BadInput, match="--runs must be at least 1"):
        EvalOptions(runs=runs, seed=1, out=tmp_path)


def test_the_command_line_refuses_an_unknown_name_and_zero_runs(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert cli.main(["eval", "nope", "--out", str(tmp_path)]) == 2
    assert "the evaluations are: s1-ablation, s1-classifiers" in capsys.readouterr().err
    assert cli.main(["eval", "s3-drinks", "--runs", "0", "--out", str(tmp_path)]) == 2
    assert "--runs must be at least 1, got 0" in capsys.readouterr().err
    assert not list(tmp_path.iterdir())  # nothing ran, nothing was written


def test_a_table_is_markdown_and_refuses_a_short_row() -> None:
    table = Table(("food", "sim", "paper"), (("rice", "4.1 | 0.2", "4.8"),))
    assert table.markdown().splitlines() == [
        "| food | sim | paper |",
        "| --- | --- | --- |",
        "| rice | 4.1 \\| 0.2 | 4.8 |",
    ]
    with pytest.raises(BadInput, match="a row of 2 cells in a table of 3 columns"):
        Table(("a", "b", "c"), (("1", "2"),))


def _toy_evaluation() -> Evaluation:
    def plan(options: EvalOptions) -> list[dict[str, object]]:
        return [{"x": options.seed + i, "tag": "t"} for i in range(options.runs)]

    def report(options, plan_, results):  # type: ignore[no-untyped-def]
        def plot(path: Path) -> None:
            import matplotlib.pyplot as plt

            fig, ax = plt.subplots()
            ax.plot([r["value"] for r in results])
            fig.savefig(path)
            plt.close(fig)

        rows = tuple((str(k["x"]), str(r["value"]), "n/a") for k, r in zip(plan_, results, strict=True))
        return Report(
            (("squares", Table(("x", "sim", "paper"), rows)),), plot, ("a note",), {"n": len(results)}
        )

    return Evaluation("toy", "squares", "no paper", 2, plan, square_and_tag, report)


def test_runs_go_to_worker_processes_in_plan_order_and_the_page_is_written(tmp_path: Path) -> None:
    import os

    evaluation = _toy_evaluation()
    options = EvalOptions(runs=3, seed=4, out=tmp_path / "out", workers=2)
    plan = evaluation.plan(options)
    results = run_plan(evaluation.run, plan, options.workers)
    assert [r["value"] for r in results] == [16, 25, 36]
    assert all(r["pid"] != os.getpid() for r in results)  # not in this process
    assert "ray" not in sys.modules  # never imported unless asked
    paths = write_report(evaluation, options, plan, results, evaluation.report(options, plan, results))
    md, png, raw = paths
    text = md.read_text(encoding="utf-8")
    assert f"feedd eval toy --runs 3 --seed 4 --out {tmp_path / 'out'}" in text
    assert "| 5 | 25 | n/a |" in text and "![toy](toy.png)" in text and "- a note" in text
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    document = json.loads(raw.read_text(encoding="utf-8"))
    assert document["command"] == command_line(evaluation, options)
    assert [run["result"]["value"] for run in document["runs"]] == [16, 25, 36]
    # --report-only: the same plan's results back from the JSON, and another plan's refused.
    assert [r["value"] for r in saved_runs(evaluation, options, plan)] == [16, 25, 36]
    other = EvalOptions(runs=3, seed=5, out=options.out)
    with pytest.raises(BadInput, match="holds the runs of `feedd eval toy --runs 3 --seed 4"):
        saved_runs(evaluation, other, evaluation.plan(other))
    with pytest.raises(BadInput, match="no runs to report"):
        saved_runs(evaluation, EvalOptions(runs=1, seed=1, out=tmp_path / "empty"), [])


def test_zero_workers_run_in_this_process() -> None:
    import os

    results = run_local(square_and_tag, [{"x": 2, "tag": "a"}], workers=0)
    assert results[0]["pid"] == os.getpid()


def test_a_ray_address_without_ray_installed_is_refused(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "ray", None)  # as if not installed, even where it is
    with pytest.raises(BadInput, match="Ray is not installed"):
        run_plan(square_and_tag, [{"x": 1, "tag": "a"}], workers=1, address="ray://head:10001")
    monkeypatch.setenv("FEEDD_RAY_ADDRESS", "ray://head:10001")
    with pytest.raises(BadInput, match="Ray is not installed"):
        run_plan(square_and_tag, [{"x": 1, "tag": "a"}], workers=1)


def test_each_run_is_kept_as_it_ends_and_resume_makes_only_the_rest(tmp_path: Path) -> None:
    from feedd.eval.main import _run_with_checkpoint
    from feedd.eval.report import Checkpoint

    evaluation = _toy_evaluation()
    options = EvalOptions(runs=3, seed=4, out=tmp_path, workers=0)
    plan = evaluation.plan(options)
    checkpoint = Checkpoint(evaluation, options, plan)
    results = _run_with_checkpoint(evaluation, plan, options, checkpoint, resume=False)
    assert [r["value"] for r in results] == [16, 25, 36]
    assert sorted(checkpoint.kept()) == [0, 1, 2]  # written as each run ended
    # A crash after two runs (one marked so it shows it was not made again), a line of another plan
    # and a line the crash cut short: resume keeps the two and makes the third.
    checkpoint.start(resume=False)
    checkpoint.add(0, {"value": -1, "tag": "kept"})
    checkpoint.add(1, {"value": float("nan"), "tag": "kept"})
    with checkpoint.path.open("a", encoding="utf-8") as handle:
        handle.write(
            '{"index": 2, "kwargs": {"x": 99, "tag": "t"}, "result": {"value": 0}}\n{"index": 2, "kw'
        )
    resumed = _run_with_checkpoint(evaluation, plan, options, checkpoint, resume=True)
    assert resumed[0]["value"] == -1 and resumed[1]["tag"] == "kept" and resumed[2]["value"] == 36
    assert resumed[1]["value"] != resumed[1]["value"]  # NaN came back as NaN
    # Without --resume the checkpoint starts over: everything is made again.
    assert [
        r["value"] for r in _run_with_checkpoint(evaluation, plan, options, checkpoint, resume=False)
    ] == [16, 25, 36]
