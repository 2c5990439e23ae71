"""The named evaluations: every module of feedd/eval/evaluations/ that defines ``EVALUATION``.

Adding one (``s2-tables``, say) is one new module there; nothing else names it. The modules import
their heavy parts (the daemon, the sim's driver, scikit-learn) inside their functions, so listing
the names is cheap.
"""

from __future__ import annotations

import importlib
import pkgutil
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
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


def evaluations() -> dict[str, Evaluation]:
    """Every registered evaluation by name."""
    found: dict[str, Evaluation] = {}
    for module_name in _modules():
        module = importlib.import_module(f"feedd.eval.evaluations.{module_name}")
        evaluation = getattr(module, "EVALUATION", None)
        if not isinstance(evaluation, Evaluation):
            continue
        if evaluation.name in found:
            raise BadInput(f"two evaluations are named {evaluation.name!r}")
        found[evaluation.name] = evaluation
    return found


def get_evaluation(name: str) -> Evaluation:
    """The evaluation called ``name``; an unknown name is refused with the list of names."""
    known = evaluations()
    if name not in known:
        raise BadInput(f"no evaluation named {name!r}; the evaluations are: {', '.join(sorted(known))}")
    return known[name]
