"""Hand-overs in the sim: time per hand-over and success over the table's objects.

    .venv/bin/python bench/bench_give.py [--seed 1] [--repeats 1] [--fast]

One daemon per hand-over (the real give flow, lockstep sim), the demo person saying "open" at the
hand-over pose. Prints, per phrase: handed over or why not, sim seconds, and the table's position
error against the sim's truth; then the median time per hand-over and the success rate. ``--fast``:
the arm at its top speed (0.25 m/s) and no mouth tracker, as the tests run it. Asserts nothing.
"""

from __future__ import annotations

import argparse
import asyncio
import statistics
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from feedd.config import load_config
from feedd.demos import give as demo

PHRASES = (
    "give me the red jar on the left",
    "give me the medicine jar with the blue cover",
    "give me the thermometer",
    "give me the bottle",
    "give me the apple",
    "give me the bread",
)


async def one(say: str, seed: int, fast: bool, data_dir: str) -> dict[str, Any]:
    overrides: dict[str, Any] = {
        "driver": {"realtime": False, "seed": seed},
        "store": {"data_dir": data_dir},
        "inputs": {"udp": {"enabled": False}, "lsl": {"enabled": False}},
        # As in the sim tests: on a shared 2-core machine the 0.1 s watchdog trips under load.
        "control": {"watchdog_s": 0.5},
    }
    if fast:
        overrides["meal"] = {"speed_far_mps": 0.25, "speed_near_mps": 0.15}
        overrides["vision"] = {"scene_rate_hz": 0.0}
    config = load_config(None, overrides=overrides)
    return await demo.run(config, argparse.Namespace(say=say))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument("--fast", action="store_true")
    parser.add_argument("--data-dir", default="/tmp/feedd-bench-give")
    args = parser.parse_args()
    times, wall, done, total = [], [], 0, 0
    print(f"{'phrase':46s} {'result':14s} {'sim s':>6s} {'wall s':>6s} {'error cm':>8s}")
    for repeat in range(args.repeats):
        for say in PHRASES:
            started = time.perf_counter()
            summary = asyncio.run(one(say, args.seed + repeat, args.fast, args.data_dir))
            total += 1
            error = summary.get("position_error_m")
            result = "handed over" if summary["handed_over"] else str(summary["result"])
            print(
                f"{say:46s} {result:14s} {summary.get('sim_s', 0):6.1f} {time.perf_counter() - started:6.1f} "
                f"{'' if error is None else f'{100 * error:8.2f}'}"
            )
            if summary["handed_over"]:
                done += 1
                times.append(float(summary["duration_s"]))
                wall.append(time.perf_counter() - started)
            elif summary.get("reason"):
                print(f"    {summary['reason']}")
    if times:
        print(
            f"median time per hand-over (command to release) {statistics.median(times):.1f} s sim "
            f"({statistics.median(wall):.1f} s wall, with the daemon's start)"
        )
    print(f"handed over {done} of {total} ({100 * done / max(total, 1):.0f} %)")


if __name__ == "__main__":
    main()
