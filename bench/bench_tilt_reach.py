"""Can the Panda tilt the cup 70 degrees at the lips? Arm postures for the side grasp and its turn.

Usage:
    .venv/bin/python bench/bench_tilt_reach.py [--trials 100] [--seed 1] [--azimuth 45 0] [--json]

The drink's tilt turns the cup about the rim at the lips (feedd.motion.drink.TiltGoal). For each of a
few faces (the sim person's nominal mouth and face normal, moved and turned), the lips pose is solved
from random starting postures (sim.ik.solve_pose) (each solution one arm posture), and from each
posture the whole tilt is run on the kinematic model, nothing else: no sim, no robot. A posture
tilts "clear" when the tilt reaches its end and joints 1-4 (shoulder and elbow, what swings at the
face) each move less than 0.5 rad. Two grasps of the same cup: the sim's side grasp (``CUP_RIM``), and
the hand turned 180 degrees about its approach axis, which holds the same cup with joint 7 half a turn
away (feedd.motion.tools.turned_half; the drink flow's grasp with ``drink.hand_turned``). Each is
tried with the rim point that goes to the lips moved round the cup by each ``--azimuth`` (degrees,
``drink.rim_azimuth_deg``, feedd.motion.tools.round_the_cup): 0 is the driver's CUP_RIM, opposite
the palm.

It prints, per grasp and face, the postures found and how many tilt clear, and joint 7 at the lips and
at the end for the best one.
"""

from __future__ import annotations

import argparse
import json
import math
from typing import Any

import numpy as np

from feedd.drivers.protocol import FloatArray, ToolName
from feedd.motion.drink import TiltGoal, lips_pose
from feedd.motion.motion import Motion, MotionResult
from feedd.motion.panda_model import PandaKinematics
from feedd.motion.rotations import pose_from_rotation, quat_to_matrix
from feedd.motion.tools import round_the_cup, turned_half, with_tool
from sim.ik import UnreachablePose, solve_pose
from sim.tools import tool_frames

TILT_DEG = 70.0
TILT_SPEED_DPS = 8.0
TICK_S = 1.0 / 60.0
SWING_RAD = 0.5  # joints 1-4 may move less than this in a clear tilt
NOMINAL_MOUTH = np.array([0.72, 0.10, 0.40])  # the sim person's mouth, about (seeds 20-32)
NOMINAL_NORMAL_YAW_DEG = 206.0  # the face normal (-0.9, -0.44, 0): toward the robot, turned
FACES = [  # (mouth offset m, face yaw offset degrees)
    ((0.0, 0.0, 0.0), 0.0),
    ((0.0, 0.04, 0.0), 10.0),
    ((-0.03, -0.04, 0.02), -10.0),
]


def _solve(kin: Any, q0: FloatArray, position: FloatArray, quat: FloatArray) -> FloatArray | None:
    target = pose_from_rotation(position, quat_to_matrix(quat))
    try:
        return solve_pose(kin, target, q0)
    except UnreachablePose:
        return None


def _tilt(
    kin: Any, q0: FloatArray, position: FloatArray, quat: FloatArray
) -> tuple[bool, FloatArray, FloatArray]:
    goal = TiltGoal(position.copy(), quat, 0.0, TILT_DEG, TILT_SPEED_DPS)
    motion = Motion("tilt", kin, goal, preferred_posture=q0)
    q, path = q0.copy(), [q0]
    for tick in range(math.ceil((goal.duration + 5.0) / TICK_S)):
        step = motion.step(q, tick * TICK_S)
        q = np.asarray(step.q_command, dtype=np.float64)
        path.append(q)
        if step.done:
            break
    joints = np.array(path)
    swing = joints.max(axis=0) - joints.min(axis=0)
    clear = motion.result is MotionResult.REACHED and float(swing[:4].max()) < SWING_RAD
    return clear, q, swing


def measure(trials: int, seed: int, azimuths: tuple[float, ...] = (45.0, 0.0)) -> dict[str, Any]:
    base = PandaKinematics()
    frames = tool_frames()
    rim, grasp = frames[ToolName.CUP_RIM], frames[ToolName.GRASP]
    grasps = {}
    for azimuth in azimuths:
        grasps[f"side@{azimuth:g}"] = round_the_cup(rim, grasp, azimuth)
        grasps[f"turned@{azimuth:g}"] = round_the_cup(turned_half(rim, grasp), grasp, azimuth)
    lower = np.asarray(base.limits.lower)
    upper = np.asarray(base.limits.upper)
    out: dict[str, Any] = {"trials": trials, "seed": seed, "tilt_deg": TILT_DEG, "grasps": {}}
    out["azimuths_deg"] = list(azimuths)
    for name, frame in grasps.items():
        kin = with_tool(base, frame)
        rng = np.random.default_rng(seed)
        per_face = []
        for offset_m, yaw_deg in FACES:
            yaw = math.radians(NOMINAL_NORMAL_YAW_DEG + yaw_deg)
            mouth = NOMINAL_MOUTH + np.asarray(offset_m)
            position, quat = lips_pose(mouth, (math.cos(yaw), math.sin(yaw), 0.0))
            found = clear = 0
            best: dict[str, Any] | None = None
            for _ in range(trials):
                q = _solve(kin, lower + (upper - lower) * rng.uniform(0.05, 0.95, 7), position, quat)
                if q is None:
                    continue
                found += 1
                ok, end, swing = _tilt(kin, q, position, quat)
                clear += ok
                if ok and (best is None or float(swing[:4].max()) < best["swing_j1_4_rad"]):
                    best = {
                        "q_lips": [round(float(v), 2) for v in q],
                        "joint7_lips_rad": round(float(q[6]), 2),
                        "joint7_end_rad": round(float(end[6]), 2),
                        "swing_j1_4_rad": round(float(swing[:4].max()), 2),
                    }
            per_face.append(
                {
                    "mouth": [round(float(v), 3) for v in mouth],
                    "face_yaw_offset_deg": yaw_deg,
                    "postures": found,
                    "tilt_clear": clear,
                    "best": best,
                }
            )
        out["grasps"][name] = per_face
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=100, help="random starting postures per face")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument(
        "--azimuth", type=float, nargs="+", default=[45.0, 0.0], help="rim points round the cup, degrees"
    )
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    result = measure(args.trials, args.seed, tuple(args.azimuth))
    if args.json:
        print(json.dumps(result, indent=2))
        return
    for name, faces in result["grasps"].items():
        for face in faces:
            best = face["best"]
            tail = (
                f"best: joint 7 {best['joint7_lips_rad']} -> {best['joint7_end_rad']} rad, "
                f"joints 1-4 swing {best['swing_j1_4_rad']} rad"
                if best
                else "none tilts clear"
            )
            print(
                f"{name:17s} face {face['mouth']} yaw {face['face_yaw_offset_deg']:+.0f}: "
                f"{face['tilt_clear']} of {face['postures']} postures tilt {TILT_DEG:.0f} deg clear; {tail}"
            )


if __name__ == "__main__":
    main()
