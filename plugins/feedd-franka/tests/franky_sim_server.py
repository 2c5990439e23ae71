"""Run franky-sim (MuJoCo, headless) for one robot on the loopback address given: the tests' robot."""

from __future__ import annotations

import sys

import franky_sim
from franky_sim.mujoco_simulator import MujocoSimulator


def main() -> None:
    host = sys.argv[1]
    with MujocoSimulator(enable_visualization=False) as sim:
        robot = sim.add_robot()
        with franky_sim.SimulationServer(sim, hostname_candidates=[host]) as server:
            print("READY", robot.hostname, flush=True)
            server.run_forever()


if __name__ == "__main__":
    main()
