"""The config of a simulated run, built as ``feedd demo`` builds it: lockstep sim, no network inputs,
and the meal log in a scratch folder of its own (parallel runs never share one SQLite file)."""

from __future__ import annotations

import tempfile
from typing import Any

from feedd.config import Config, load_config


def demo_config(
    seed: int, settings: dict[str, Any] | None = None, meal: dict[str, Any] | None = None
) -> tuple[Config, tempfile.TemporaryDirectory[str]]:
    """The config and the scratch folder of its meal log (the caller cleans it up)."""
    scratch = tempfile.TemporaryDirectory(prefix="feedd-eval-")
    overrides: dict[str, Any] = {
        "driver": {"realtime": False, "seed": seed, "settings": dict(settings or {})},
        "inputs": {"udp": {"enabled": False}, "lsl": {"enabled": False}},
        "store": {"data_dir": scratch.name},
        # The driver's watchdog counts wall time. In lockstep the sim does not move while the daemon is
        # late, and on a loaded machine 0.25 s tripped mid-meal: evaluations take its maximum.
        "control": {"watchdog_s": 1.0},
    }
    if meal:
        overrides["meal"] = dict(meal)
    # environ={}: a FEEDD_* variable of the caller's shell must not change an evaluation's figures
    return load_config(environ={}, overrides=overrides), scratch
