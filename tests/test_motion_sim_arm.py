"""The motion package on the sim's own arm model (Panda + side-mounted spoon, PyBullet kinematics):
the delivery cycle between the taught poses, and the recorded scoop once it exists."""

import math
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest

from feedd.drivers.protocol import KinematicModel
from feedd.motion.delivery import retreat_pose, stand_off_pose, tracking_goal
from feedd.motion.limits import SpeedProfile
from feedd.motion.motion import GoalProvider, Motion, MotionResult, fixed_goal
from feedd.motion.rotations import matrix_to_quat, rotation_vector_to_matrix
from feedd.motion.scoop import DEFAULT_DEMO_PATH, ScoopReplay, load_scoop_demo, parse_scoop_demo

sim_world = pytest.importorskip("sim.world")
sim_taught_poses = pytest.importorskip("sim.taught_poses")
sim_kinematics = pytest.importorskip("sim.kinematics")

DT = 1.0 / 60.0
pytestmark = pytest.mark.sim


@pytest.fixture(scope="module")
def arm() -> Iterator[tuple[KinematicModel, np.ndarray, Any]]:
    poses = sim_taught_poses.taught_poses()
    model = sim_kinematics.PandaKinematics()
    yield model, np.asarray(poses.home_joints), poses
    model.close()


def drive(
    model: KinematicModel, q: np.ndarray, goal: GoalProvider, home: np.ndarray, **kwargs: object
) -> tuple[np.ndarray, float]:
    motion = Motion("sim", model, goal, preferred_posture=home, **kwargs)  # type: ignore[arg-type]
    t, worst_tilt = 0.0, 0.0
    limit = model.limits.max_velocity
    while True:
        step = motion.step(q, t)
        assert np.all(np.abs(step.q_command - q) / DT <= limit + 1e-9)
        worst_tilt = max(worst_tilt, step.tilt)
        q, t = step.q_command, t + DT
        if step.done:
            break
    assert step.result is MotionResult.REACHED, step.detail
    return q, worst_tilt


def test_delivery_cycle_between_the_taught_poses_keeps_the_spoon_level(
    arm: tuple[KinematicModel, np.ndarray, Any],
) -> None:
    model, home, poses = arm
    mouth_nominal = sim_world.MOUTH_NOMINAL

    def mouth(now: float) -> np.ndarray:  # the person drifts sideways during the approach
        return mouth_nominal + np.array([0.0, 0.03 * math.sin(now), 0.0])

    q = home.copy()
    q, tilt_bowl = drive(model, q, fixed_goal(poses.above_bowl.position, poses.above_bowl.quaternion), home)
    q, tilt_stand = drive(model, q, fixed_goal(*stand_off_pose(mouth_nominal)), home)
    q, tilt_approach = drive(model, q, tracking_goal(mouth, 0.05), home, face=mouth)
    q, tilt_retreat = drive(model, q, fixed_goal(*retreat_pose(mouth_nominal)), home, face=mouth)
    q, tilt_home = drive(model, q, fixed_goal(poses.home.position, poses.home.quaternion), home)
    assert max(tilt_bowl, tilt_stand, tilt_approach, tilt_retreat, tilt_home) < math.radians(3.0)
    assert np.linalg.norm(model.tool_pose(q)[:3, 3] - poses.home.position) < 0.005


def test_a_dip_tilt_and_lift_scoop_replays_on_the_sim_arm(
    arm: tuple[KinematicModel, np.ndarray, Any],
) -> None:
    model, home, _ = arm
    samples = []
    for t in np.arange(0.0, 2.0 + 1e-9, 0.02):  # 2 s at 50 Hz: 2 cm under the surface, tipped 0.5 rad
        s = t / 2.0
        dip = 0.07 * math.sin(math.pi * min(s / 0.8, 1.0))
        position = [-0.04 + 0.08 * s, 0.0, 0.05 - dip + 0.2 * max(0.0, s - 0.8)]
        tip = matrix_to_quat(
            rotation_vector_to_matrix([0.0, 0.5 * math.sin(math.pi * min(s / 0.7, 1.0)), 0.0])
        )
        samples.append({"t": float(t), "position": position, "quaternion": tip.tolist()})
    demo = parse_scoop_demo({"rate_hz": 50, "frame": "test", "samples": samples})
    surface = sim_world.BOWL_CENTRE + np.array([0.0, 0.0, sim_world.BOWL_FLOOR + 0.02])
    replay = ScoopReplay(demo, surface)
    q, _ = drive(model, home.copy(), fixed_goal(*replay.start_pose()), home)
    q, _ = drive(model, q, replay.goal(), home, speed=replay.tracking_speed(SpeedProfile()))
    assert np.linalg.norm(model.tool_pose(q)[:3, 3] - replay.end_pose()[0]) < 0.005


@pytest.mark.skipif(
    not DEFAULT_DEMO_PATH.exists(), reason="the sim has not recorded feedd/data/scoop_demo.json yet"
)
def test_the_recorded_scoop_replays_on_the_sim_arm(arm: tuple[KinematicModel, np.ndarray, Any]) -> None:
    model, home, _ = arm
    surface = sim_world.BOWL_CENTRE + np.array([0.0, 0.0, sim_world.BOWL_FLOOR + 0.02])
    replay = ScoopReplay(load_scoop_demo(), surface)
    q = home.copy()
    q, _ = drive(model, q, fixed_goal(*replay.start_pose()), home)
    q, _ = drive(model, q, replay.goal(), home, speed=replay.tracking_speed(SpeedProfile()))
    assert np.linalg.norm(model.tool_pose(q)[:3, 3] - replay.end_pose()[0]) < 0.005
