"""The named evaluations: every module of feedd/eval/evaluations/ that defines ``EVALUATION``, and every
``Evaluation`` registered under the entry-point group ``feedd.evaluations``.

Adding one is one new module there; nothing else names it. An evaluation that drives a simulator's
internals (``s2-tables`` scoops with the sim's IK) lives in that simulator's package and registers by
entry point, as drivers do, so the core never imports the sim. The modules import their heavy parts
(the daemon, the sim's driver, scikit-learn) inside their functions, so listing the names is cheap.
"""

from __future__ import annotations

import importlib
import pkgutil
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from importlib.metadata import entry_points
from pathlib import Path
from typing import Any

from feedd.errors import BadInput

RunKwargs = dict[str, Any]
RunResult = dict[str, Any]


@dataclass(frozen=True)
class EvalOptions:
    """What the command line asked for: the same for every evaluation."""

    runs: int
    seed: int
    out: Path
    workers: int = 2
    ray_address: str | None = None

    def __post_init__(self) -> None:
        if self.runs < 1:
            raise BadInput(f"--runs must be at least 1, got {self.runs}")
        if self.workers < 0:
            raise BadInput(f"--workers must be 0 (in this process) or more, got {self.workers}")


@dataclass(frozen=True)
class Table:
    """A Markdown table: the sim's figures and the paper's side by side, one row per measure."""

    headers: tuple[str, ...]
    rows: tuple[tuple[str, ...], ...]

    def __post_init__(self) -> None:
        for row in self.rows:
            if len(row) != len(self.headers):
                raise BadInput(f"a row of {len(row)} cells in a table of {len(self.headers)} columns")

    def markdown(self) -> str:
        def line(cells: Sequence[str]) -> str:
            return "| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |"

        return "\n".join(
            [line(self.headers), line(["---"] * len(self.headers)), *(line(r) for r in self.rows)]
        )


@dataclass(frozen=True)
class Report:
    """What an evaluation gives back for its page: tables, a plot, and what a reader must know."""

    tables: tuple[tuple[str, Table], ...]  # (caption, table)
    plot: Callable[[Path], None]  # draws the PNG at the path (matplotlib, Agg)
    notes: tuple[str, ...] = ()
    figures: Mapping[str, Any] = field(default_factory=dict)  # the headline numbers, for the JSON


@dataclass(frozen=True)
class Evaluation:
    """A named evaluation: which runs to make, one run (in a worker process), and the report.

    ``run`` must be a module-level function (a worker imports it by name); its keyword arguments and
    result must be picklable (plain data)."""

    name: str
    title: str
    source: str  # the paper and table it reproduces
    default_runs: int
    plan: Callable[[EvalOptions], list[RunKwargs]]
    run: Callable[..., RunResult]
    report: Callable[[EvalOptions, list[RunKwargs], list[RunResult]], Report]


def _modules() -> list[str]:
    package = importlib.import_module("feedd.eval.evaluations")
    return sorted(m.name for m in pkgutil.iter_modules(package.__path__) if not m.name.startswith("_"))


ENTRY_POINT_GROUP = "feedd.evaluations"


def evaluations() -> dict[str, Evaluation]:
    """Every registered evaluation by name. An entry point that cannot be loaded, gives no Evaluation,
    or names it otherwise, and two evaluations of one name, are refused saying where they came from
    (a broken plugin is a configuration problem, not a traceback)."""
    found: dict[str, Evaluation] = {}
    origin: dict[str, str] = {}

    def add(evaluation: object, where: str, name: str | None = None) -> None:
        if not isinstance(evaluation, Evaluation):
            raise BadInput(f"{where} does not give an Evaluation")
        if name is not None and name != evaluation.name:
            raise BadInput(f"{where} gives the evaluation {evaluation.name!r} under the name {name!r}")
        if evaluation.name in found:
            raise BadInput(
                f"two evaluations are named {evaluation.name!r}: {origin[evaluation.name]} and {where}"
            )
        found[evaluation.name] = evaluation
        origin[evaluation.name] = where

    for module_name in _modules():
        module = importlib.import_module(f"feedd.eval.evaluations.{module_name}")
        if hasattr(module, "EVALUATION"):  # else a helper module of the package
            add(module.EVALUATION, module.__name__)
    for point in entry_points(group=ENTRY_POINT_GROUP):
        where = f"the entry point {point.name} = {point.value}"
        try:
            loaded = point.load()
        except Exception as err:
            raise BadInput(f"{where} cannot be loaded: {type(err).__name__}: {err}") from None
        add(loaded, where, point.name)
    return found


def get_evaluation(name: str) -> Evaluation:
    """The evaluation called ``name``; an unknown name is refused with the list of names."""
    known = evaluations()
    if name not in known:
        raise BadInput(f"no evaluation named {name!r}; the evaluations are: {', '.join(sorted(known))}")
    return known[name]
