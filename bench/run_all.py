"""Every benchmark of the issue's list, in one run, on this machine: `python bench/run_all.py`.

Prints medians (and ratios against the budget they must fit in): the control tick (planner + driver
command), the spoon check and mouth finder per frame, each camera's render, the physics step with the
grains in the bowl, and a whole simulated bite with the cameras at their configured rates, in lockstep
and in real time: the real-time factor per phase, tick compute, loop lag, frames per second per camera
(bench_runtime). The per-part scripts print more detail.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent


def run(script: str, *args: str) -> None:
    print(f"\n## {script} {' '.join(args)}".rstrip(), flush=True)
    subprocess.run([sys.executable, str(HERE / script), *args], check=True)


def main() -> None:
    run("bench_motion.py")
    run("bench_vision.py", "--repeats", "30")
    run("bench_sim.py")
    run("bench_runtime.py")  # a whole rice bite, lockstep and real time: per phase, loop lag, cameras


if __name__ == "__main__":
    main()
