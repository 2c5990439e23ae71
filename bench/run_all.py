"""Every benchmark of the issue's list, in one run, on this machine: `python bench/run_all.py`.

Prints medians (and ratios against the budget they must fit in): the control tick (planner + driver
command), the spoon check and mouth finder per frame, each camera's render, the physics step with the
grains in the bowl, and the sim's real-time factor during a whole simulated bite with the cameras at
their configured rates. The per-part scripts (bench_motion, bench_vision, bench_sim) print more detail.
"""

from __future__ import annotations

import asyncio
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent


def run(script: str, *args: str) -> None:
    print(f"\n## {script} {' '.join(args)}".rstrip(), flush=True)
    subprocess.run([sys.executable, str(HERE / script), *args], check=True)


async def meal_figures() -> None:
    from feedd.cli import run_demo
    from feedd.config import load_config, parse_config

    data = load_config(environ={}).model_dump(mode="json")
    data["driver"]["realtime"] = False
    data["inputs"]["udp"]["enabled"] = False
    with tempfile.TemporaryDirectory() as tmp:
        data["store"]["data_dir"] = tmp
        config = parse_config(data)
        s = await run_demo(config, bites=1)
    budget_ms = 1e3 / config.control.tick_hz
    tick = s["control_tick_median_ms"]
    print("\n## one simulated bite, default settings, fast (lockstep) mode")
    print(f"control tick (planner + joint command), median {tick} ms = {tick / budget_ms:.1%} of a tick")
    print(f"sim {s['sim_time_s']} s in {s['wall_time_s']} s wall: real-time factor {s['real_time_factor']}")
    print(
        f"bites taken {s['bites_taken']}, re-scoops {s['rescoops']}, spoon-mouth {s['mouth_error_max_m']} m"
    )


def main() -> None:
    run("bench_motion.py")
    run("bench_vision.py", "--repeats", "30")
    run("bench_sim.py")
    asyncio.run(meal_figures())


if __name__ == "__main__":
    main()
