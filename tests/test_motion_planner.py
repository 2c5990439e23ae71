"""The gradient planner on a real 7-DOF arm: the numpy Franka Panda (checked against pybullet's URDF in
test_motion_panda_model.py)."""

import math

import numpy as np
import pytest

from feedd.errors import ConfigError
from feedd.motion.limits import Workspace
from feedd.motion.motion import Motion, MotionStep, fixed_goal
from feedd.motion.panda_model import PANDA_READY, PandaKinematics
from feedd.motion.planner import GradientPlanner, PlannerParams
from feedd.motion.rotations import (
    angle_between,
    matrix_to_quat,
    quat_to_matrix,
    rotation_between,
    rotation_vector_to_matrix,
    yaw_matrix,
)

DT = 1.0 / 60.0
LEVEL = np.array([0.0, 0.0, 0.0, 1.0])
PANDA = PandaKinematics()


def run(
    motion: Motion, q: np.ndarray, max_time: float = 30.0
) -> tuple[np.ndarray, list[tuple[np.ndarray, MotionStep]]]:
    """Tick the motion with an arm that reaches every command (the sim's arm does within a tick)."""
    steps: list[tuple[np.ndarray, MotionStep]] = []
    t = 0.0
    while t < max_time:
        step = motion.step(q, t)
        steps.append((q.copy(), step))
        q = step.q_command
        t += DT
        if step.done:
            break
    return q, steps


def test_panda_jacobian_matches_finite_differences_of_the_tool_pose() -> None:
    rng = np.random.default_rng(0)
    eps = 1e-6
    for _ in range(5):
        q = rng.uniform(PANDA.limits.lower, PANDA.limits.upper)
        numeric = np.zeros((6, 7))
        for i in range(7):
            dq = np.zeros(7)
            dq[i] = eps
            ahead, behind = PANDA.tool_pose(q + dq), PANDA.tool_pose(q - dq)
            numeric[:3, i] = (ahead[:3, 3] - behind[:3, 3]) / (2 * eps)
            numeric[3:, i] = rotation_between(behind[:3, :3], ahead[:3, :3]) / (2 * eps)
        assert np.allclose(PANDA.jacobian(q), numeric, atol=1e-7)


def test_ready_posture_holds_the_spoon_level_pointing_along_x() -> None:
    pose = PANDA.tool_pose(PANDA_READY)
    assert np.allclose(pose[:3, :3], np.eye(3), atol=1e-9)
    assert 0.3 < pose[0, 3] < 0.6 and abs(pose[1, 3]) < 1e-9 and pose[2, 3] > 0.3


def test_one_step_moves_the_tool_a_translation_step_along_the_straight_line() -> None:
    planner = GradientPlanner(PANDA, preferred_posture=PANDA_READY)
    start = PANDA.tool_pose(PANDA_READY)[:3, 3]
    goal = start + np.array([0.1, 0.2, -0.15])
    plan = planner.step(PANDA_READY, goal, LEVEL, translation_step=0.002, rotation_step=0.01, dt=DT)
    moved = PANDA.tool_pose(plan.q_next)[:3, 3] - start
    assert np.linalg.norm(moved) == pytest.approx(0.002, rel=0.02)
    direction = (goal - start) / np.linalg.norm(goal - start)
    assert float(np.dot(moved, direction)) / np.linalg.norm(moved) > 0.999
    assert plan.position_error == pytest.approx(np.linalg.norm(goal - start))
    assert not plan.reached


def test_the_rotation_step_bounds_the_turn_per_tick() -> None:
    planner = GradientPlanner(PANDA, preferred_posture=PANDA_READY)
    start = PANDA.tool_pose(PANDA_READY)
    goal_rotation = rotation_vector_to_matrix([0.0, 0.0, 1.0]) @ start[:3, :3]
    plan = planner.step(
        PANDA_READY,
        start[:3, 3],
        matrix_to_quat(goal_rotation),
        translation_step=0.0,
        rotation_step=0.01,
        dt=DT,
    )
    turned = angle_between(start[:3, :3], PANDA.tool_pose(plan.q_next)[:3, :3])
    assert turned == pytest.approx(0.01, rel=0.03)
    assert plan.rotation_error == pytest.approx(1.0)


def test_joint_steps_never_exceed_the_velocity_limits_and_keep_the_direction() -> None:
    params = PlannerParams(velocity_fraction=0.8)
    planner = GradientPlanner(PANDA, params, preferred_posture=PANDA_READY)
    start = PANDA.tool_pose(PANDA_READY)[:3, 3]
    goal = start + np.array([0.0, 0.3, -0.1])
    # Ask for far more than the joints can do in one tick.
    plan = planner.step(PANDA_READY, goal, LEVEL, translation_step=0.2, rotation_step=0.01, dt=0.002)
    joint_speed = np.abs(plan.q_next - PANDA_READY) / 0.002
    assert np.all(joint_speed <= PANDA.limits.max_velocity * 0.8 + 1e-9)
    assert plan.velocity_scale < 1.0
    moved = PANDA.tool_pose(plan.q_next)[:3, 3] - start
    direction = (goal - start) / np.linalg.norm(goal - start)
    assert float(np.dot(moved, direction)) / np.linalg.norm(moved) > 0.99


def test_joints_stay_inside_their_limits_with_the_margin() -> None:
    planner = GradientPlanner(PANDA, PlannerParams(joint_margin=0.05), preferred_posture=PANDA_READY)
    lower, upper = PANDA.limits.lower + 0.05, PANDA.limits.upper - 0.05
    # Low and close to the base: the elbow (joint 4) folds into its limit on the way.
    goal = np.array([0.3, 0.0, 0.05])
    q = PANDA_READY.copy()
    frozen = set()
    for _ in range(300):
        plan = planner.step(q, goal, LEVEL, translation_step=0.002, rotation_step=0.01, dt=DT)
        assert np.all(plan.q_next >= lower - 1e-12) and np.all(plan.q_next <= upper + 1e-12)
        frozen |= set(plan.joints_at_limit)
        q = plan.q_next
    assert 3 in frozen  # the limit was really pressed
    assert q[3] == pytest.approx(lower[3])


def test_a_joint_outside_its_margin_comes_back_in_and_never_goes_further_out() -> None:
    planner = GradientPlanner(PANDA, PlannerParams(joint_margin=0.1), preferred_posture=PANDA_READY)
    q = PANDA_READY.copy()
    q[5] = PANDA.limits.lower[5] + 0.02  # joint 6 inside the 0.1 rad margin
    goal = PANDA.tool_pose(q)[:3, 3] + [0.05, 0.05, 0.0]
    lowest = q[5]
    for _ in range(200):
        plan = planner.step(q, goal, LEVEL, translation_step=0.002, rotation_step=0.01, dt=DT)
        assert plan.q_next[5] >= lowest - 1e-12
        lowest = min(lowest, plan.q_next[5])
        q = plan.q_next
    assert q[5] >= PANDA.limits.lower[5] + 0.1 - 1e-6


def test_keep_away_cylinder_makes_the_path_go_round_the_base() -> None:
    start_goal = np.array([0.15, -0.4, 0.35])
    end_goal = np.array([0.15, 0.4, 0.35])
    # The straight line between them passes 0.15 m from the base axis.
    for radius, expect_inside in ((0.25, False), (0.0, True)):
        ws = Workspace(base_keepout_radius=radius)
        q, _ = run(
            Motion(
                "start", PANDA, fixed_goal(start_goal, LEVEL), workspace=ws, preferred_posture=PANDA_READY
            ),
            PANDA_READY.copy(),
        )
        q, steps = run(
            Motion("across", PANDA, fixed_goal(end_goal, LEVEL), workspace=ws, preferred_posture=PANDA_READY),
            q,
        )
        assert steps[-1][1].result == "reached"
        closest = min(math.hypot(*s.tool_position[:2]) for _, s in steps)
        if expect_inside:
            assert closest < 0.2
        else:
            assert closest >= 0.25 - 0.002


def test_null_space_posture_term_stops_redundancy_drift() -> None:
    """A 7-DOF arm driven round a closed loop of tool poses comes back in another posture each lap
    unless the null-space term pulls it toward the preferred one."""
    home = PANDA.tool_pose(PANDA_READY)[:3, 3]
    loop = [
        home + offset
        for offset in np.array([[0.1, 0.3, -0.2], [0.05, -0.15, -0.25], [0.2, -0.3, 0.1], [0, 0, 0]])
    ]
    drift = {}
    for gain in (0.0, 1.0):
        q = PANDA_READY.copy()
        for _ in range(3):
            for corner in loop:
                heading = matrix_to_quat(yaw_matrix(0.5 * (corner[1] - home[1])))
                motion = Motion(
                    "lap",
                    PANDA,
                    fixed_goal(corner, heading),
                    planner=PlannerParams(posture_gain=gain),
                    preferred_posture=PANDA_READY,
                )
                q, steps = run(motion, q)
                assert steps[-1][1].result == "reached"
        drift[gain] = float(np.linalg.norm(q - PANDA_READY))
    assert drift[0.0] > 0.3  # the drift is real
    assert drift[1.0] < 0.1


def test_preferred_posture_must_match_the_arm() -> None:
    with pytest.raises(ConfigError):
        GradientPlanner(PANDA, preferred_posture=np.zeros(6))


def test_reached_reports_both_tolerances() -> None:
    planner = GradientPlanner(PANDA)
    pose = PANDA.tool_pose(PANDA_READY)
    here = matrix_to_quat(pose[:3, :3])
    assert planner.step(
        PANDA_READY, pose[:3, 3], here, translation_step=0.01, rotation_step=0.01, dt=DT
    ).reached
    tilted = matrix_to_quat(rotation_vector_to_matrix([0.1, 0.0, 0.0]) @ pose[:3, :3])
    plan = planner.step(PANDA_READY, pose[:3, 3], tilted, translation_step=0.01, rotation_step=0.01, dt=DT)
    assert not plan.reached and plan.rotation_error == pytest.approx(0.1)
    assert angle_between(quat_to_matrix(tilted), pose[:3, :3]) == pytest.approx(0.1)
