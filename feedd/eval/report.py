"""Writes an evaluation's page: NAME.md (the tables, the command that reproduces them, the notes),
NAME.png beside it (matplotlib, Agg backend: no display) and NAME.json (the runs' raw results)."""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from feedd.errors import BadInput
from feedd.eval.registry import EvalOptions, Evaluation, Report, RunKwargs, RunResult


def command_line(evaluation: Evaluation, options: EvalOptions) -> str:
    """The exact command that gives these figures again (Ray or not, the runs are the same)."""
    return f"feedd eval {evaluation.name} --runs {options.runs} --seed {options.seed} --out {options.out}"


def _jsonable(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if hasattr(value, "tolist"):
        return _jsonable(value.tolist())
    return value


def markdown(evaluation: Evaluation, options: EvalOptions, report: Report) -> str:
    lines = [f"## {evaluation.name}: {evaluation.title}", "", f"Reproduces: {evaluation.source}.", ""]
    lines += ["```", command_line(evaluation, options), "```", ""]
    for caption, table in report.tables:
        lines += [f"**{caption}**", "", table.markdown(), ""]
    lines += [f"![{evaluation.name}]({evaluation.name}.png)", ""]
    lines += [f"- {note}" for note in report.notes]
    return "\n".join(lines).rstrip() + "\n"


def write_report(
    evaluation: Evaluation,
    options: EvalOptions,
    plan: Sequence[RunKwargs],
    results: Sequence[RunResult],
    report: Report,
) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")  # before pyplot is imported anywhere: no display on a server or in CI
    options.out.mkdir(parents=True, exist_ok=True)
    md = options.out / f"{evaluation.name}.md"
    png = options.out / f"{evaluation.name}.png"
    raw = options.out / f"{evaluation.name}.json"
    report.plot(png)
    md.write_text(markdown(evaluation, options, report), encoding="utf-8")
    document = {
        "evaluation": evaluation.name,
        "command": command_line(evaluation, options),
        "figures": report.figures,
        "runs": [{"kwargs": k, "result": r} for k, r in zip(plan, results, strict=True)],
    }
    raw.write_text(json.dumps(_jsonable(document), indent=1) + "\n", encoding="utf-8")
    return [md, png, raw]


def saved_runs(evaluation: Evaluation, options: EvalOptions, plan: Sequence[RunKwargs]) -> list[RunResult]:
    """The results kept in OUT/NAME.json by an earlier run of the same plan (for ``--report-only``). A
    file of another plan (other --runs or --seed) is refused with the command that made it. The
    results come back as the JSON holds them: a non-finite number is None there."""
    raw = options.out / f"{evaluation.name}.json"
    try:
        document = json.loads(raw.read_text(encoding="utf-8"))
        runs = document["runs"]
        kept = [run["kwargs"] for run in runs]
        results = [run["result"] for run in runs]
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise BadInput(f"no runs to report in {raw} ({type(err).__name__}: {err}); run it first") from None
    if kept != _jsonable(list(plan)):
        made_by = document.get("command", "another plan")
        raise BadInput(f"{raw} holds the runs of `{made_by}`: give the same --runs and --seed")
    return results


def _plain(value: Any) -> Any:
    if hasattr(value, "tolist"):
        return value.tolist()
    raise TypeError(f"{type(value).__name__} is not JSON")


class Checkpoint:
    """OUT/NAME.partial.jsonl: each run's result as it ends, so a run cut short (a crash, a config
    edited under its workers) loses only the runs in flight; ``--resume`` takes the kept results of the
    same plan. Non-finite numbers stay as they were (Python's JSON writes NaN), unlike NAME.json."""

    def __init__(self, evaluation: Evaluation, options: EvalOptions, plan: Sequence[RunKwargs]) -> None:
        self.path = options.out / f"{evaluation.name}.partial.jsonl"
        self._plan = _jsonable(list(plan))  # as saved_runs compares NAME.json's

    def kept(self) -> dict[int, RunResult]:
        """The results of this plan's runs kept so far, by index (a line of another plan is skipped)."""
        found: dict[int, RunResult] = {}
        try:
            lines = self.path.read_text(encoding="utf-8").splitlines()
        except FileNotFoundError:
            return found
        for line in lines:
            try:
                entry = json.loads(line)
                index = int(entry["index"])
            except (ValueError, KeyError, TypeError):
                continue  # a line cut short by the crash itself
            if 0 <= index < len(self._plan) and entry.get("kwargs") == self._plan[index]:
                found[index] = entry["result"]
        return found

    def start(self, resume: bool) -> dict[int, RunResult]:
        """The kept results when resuming; otherwise none, and the file starts empty."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if resume:
            return self.kept()
        self.path.write_text("", encoding="utf-8")
        return {}

    def add(self, index: int, result: RunResult) -> None:
        line = json.dumps({"index": index, "kwargs": self._plan[index], "result": result}, default=_plain)
        with self.path.open("a", encoding="utf-8") as handle:
            handle.write(line + "\n")

    def remove(self) -> None:
        self.path.unlink(missing_ok=True)


def fmt(value: float | None, digits: int = 2, unit: str = "") -> str:
    """A figure for a table cell: n/a for a missing one."""
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "n/a"
    return f"{value:.{digits}f}{unit}"
