"""Motion on the 7-DOF Panda model: reach, level spoon, joint speeds, a moving goal, a lost goal,
refusal, slowing near the face, stall and timeout."""

import itertools
import json
import math

import numpy as np
import pytest

from feedd.errors import SafetyFault
from feedd.motion.delivery import DeliveryGeometry, approach_pose, stand_off_pose, tracking_goal
from feedd.motion.limits import SpeedProfile, Workspace
from feedd.motion.motion import Goal, Motion, MotionParams, MotionResult, MotionStep, fixed_goal
from feedd.motion.panda_model import PANDA_READY, PandaKinematics
from feedd.motion.planner import Tolerance
from feedd.motion.rotations import angle_between, quat_to_matrix

DT = 1.0 / 60.0
PANDA = PandaKinematics()
MOUTH = np.array([0.72, 0.10, 0.40])  # the sim's nominal mouth
LEVEL = np.array([0.0, 0.0, 0.0, 1.0])


def run(
    motion: Motion, q: np.ndarray, max_time: float = 40.0, follow: float = 1.0, t0: float = 0.0
) -> tuple[np.ndarray, list[tuple[float, np.ndarray, MotionStep]]]:
    """Tick the motion; the arm moves ``follow`` of the way to each command (1 = reaches it)."""
    steps: list[tuple[float, np.ndarray, MotionStep]] = []
    t = t0
    while t < t0 + max_time:
        step = motion.step(q, t)
        steps.append((t, q.copy(), step))
        q = q + follow * (step.q_command - q)
        t += DT
        if step.done:
            break
    return q, steps


def tool_position(q: np.ndarray) -> np.ndarray:
    return PANDA.tool_pose(q)[:3, 3]


def test_reaches_the_stand_off_pose_level_within_joint_speed_limits() -> None:
    goal_p, goal_q = stand_off_pose(MOUTH)
    motion = Motion("to stand-off", PANDA, fixed_goal(goal_p, goal_q), preferred_posture=PANDA_READY)
    q, steps = run(motion, PANDA_READY.copy())
    final = steps[-1][2]
    assert final.result is MotionResult.REACHED and final.done and final.progress == 1.0
    tol = Tolerance()
    assert np.linalg.norm(tool_position(q) - goal_p) <= tol.position
    assert angle_between(PANDA.tool_pose(q)[:3, :3], quat_to_matrix(goal_q)) <= tol.rotation
    limit = PANDA.limits.max_velocity
    for _, q_measured, step in steps:
        assert np.all(np.abs(step.q_command - q_measured) / DT <= limit + 1e-9)
        assert step.tilt < math.radians(3.0)
    # Nearly a straight line: the tool travelled little more than the distance.
    straight = float(np.linalg.norm(goal_p - tool_position(PANDA_READY)))
    assert straight - tol.position <= final.path_length <= 1.1 * straight
    progress = [s.progress for _, _, s in steps]
    assert progress[0] < 0.05 and all(b >= a - 0.02 for a, b in itertools.pairwise(progress))


def test_tracks_a_goal_that_moves_during_the_motion_and_ends_at_the_new_one() -> None:
    start = tool_position(PANDA_READY)
    old_goal = start + np.array([0.10, 0.15, -0.05])
    new_goal = start + np.array([0.05, -0.20, -0.10])

    def goal(now: float) -> Goal | None:
        return (old_goal if now < 0.8 else new_goal), LEVEL

    q, steps = run(Motion("moving", PANDA, goal, preferred_posture=PANDA_READY), PANDA_READY.copy())
    assert steps[-1][2].result is MotionResult.REACHED
    assert np.linalg.norm(tool_position(q) - new_goal) <= Tolerance().position
    assert np.linalg.norm(tool_position(q) - old_goal) > 0.2
    # It was on its way to the old goal before the switch.
    before = [s for t, _, s in steps if t < 0.8]
    assert before[-1].distance_remaining < before[0].distance_remaining - 0.05


def test_follows_a_mouth_that_keeps_moving_and_stops_where_it_stops() -> None:
    geometry = DeliveryGeometry(distance_to_mouth=0.05)

    def mouth(now: float) -> np.ndarray:
        # The person leans in and to the side for 2 s, then sits still.
        s = min(now, 2.0) / 2.0
        return MOUTH + s * np.array([-0.05, 0.06, -0.03])

    q, _ = run(
        Motion("stand-off", PANDA, fixed_goal(*stand_off_pose(MOUTH)), preferred_posture=PANDA_READY),
        PANDA_READY.copy(),
    )
    goal = tracking_goal(mouth, geometry.distance_to_mouth, geometry)
    q, steps = run(Motion("approach", PANDA, goal, face=mouth, preferred_posture=PANDA_READY), q, t0=0.0)
    assert steps[-1][2].result is MotionResult.REACHED
    final_mouth = mouth(10.0)
    expected, _ = approach_pose(final_mouth, geometry)
    assert np.linalg.norm(tool_position(q) - expected) <= Tolerance().position
    assert np.linalg.norm(tool_position(q) - approach_pose(MOUTH, geometry)[0]) > 0.05


def test_holds_position_while_the_goal_is_lost_then_carries_on() -> None:
    start = tool_position(PANDA_READY)
    goal_p = start + np.array([0.1, 0.2, -0.1])

    def goal(now: float) -> Goal | None:
        return None if 0.5 <= now < 1.0 else (goal_p, LEVEL)

    q, steps = run(Motion("blink", PANDA, goal, preferred_posture=PANDA_READY), PANDA_READY.copy())
    held = [(q_meas, s) for t, q_meas, s in steps if 0.5 <= t < 1.0]
    assert held and all(s.holding and not s.done for _, s in held)
    assert all(math.isnan(s.distance_remaining) for _, s in held)
    # The same joint target the whole time, and the arm did not move.
    assert all(np.array_equal(s.q_command, held[0][1].q_command) for _, s in held)
    assert all(np.allclose(q_meas, held[0][0]) for q_meas, _ in held[1:])
    assert "lost" in held[0][1].detail
    assert steps[-1][2].result is MotionResult.REACHED
    assert np.linalg.norm(tool_position(q) - goal_p) <= Tolerance().position


def test_a_goal_lost_for_longer_than_the_grace_ends_the_motion_holding() -> None:
    start = tool_position(PANDA_READY)
    goal_p = start + np.array([0.2, 0.2, -0.1])
    params = MotionParams(goal_lost_grace=0.5)

    def goal(now: float) -> Goal | None:
        return (goal_p, LEVEL) if now < 0.4 else None

    motion = Motion("lost", PANDA, goal, params=params, preferred_posture=PANDA_READY)
    q, steps = run(motion, PANDA_READY.copy())
    final = steps[-1][2]
    assert final.result is MotionResult.GOAL_LOST and final.holding
    assert 0.9 <= steps[-1][0] <= 1.0
    assert 0.0 < final.progress < 1.0
    at_loss = next(q_meas for t, q_meas, _ in steps if t >= 0.4)
    assert np.allclose(q, at_loss)
    # Once done, it keeps answering with the same final step.
    assert motion.step(q + 0.1, 5.0) is final and motion.result is MotionResult.GOAL_LOST


def test_a_goal_outside_the_workspace_is_refused_without_moving() -> None:
    ws = Workspace(upper=(0.95, 0.70, 0.60))
    with pytest.raises(SafetyFault, match="z"):
        ws.check_goal([0.5, 0.0, 0.7])
    motion = Motion("too high", PANDA, fixed_goal([0.5, 0.0, 0.7], LEVEL), workspace=ws)
    step = motion.step(PANDA_READY, 0.0)
    assert step.done and step.result is MotionResult.REFUSED
    assert "z = 0.700 m is above" in step.detail
    assert np.array_equal(step.q_command, PANDA_READY)
    assert motion.step(PANDA_READY + 0.1, 0.1) is step


def test_a_goal_that_moves_out_of_the_workspace_mid_motion_stops_the_motion() -> None:
    start = tool_position(PANDA_READY)

    def goal(now: float) -> Goal | None:
        return (start + np.array([0.1, 0.0, 0.0]) if now < 0.5 else np.array([0.5, 0.9, 0.3])), LEVEL

    _, steps = run(Motion("escaping", PANDA, goal, preferred_posture=PANDA_READY), PANDA_READY.copy())
    final = steps[-1][2]
    assert final.result is MotionResult.REFUSED and "y" in final.detail
    assert np.allclose(final.q_command, steps[-2][2].q_command)  # holds the last target


def test_a_malformed_goal_orientation_is_refused() -> None:
    step = Motion("bad", PANDA, lambda now: (tool_position(PANDA_READY), np.full(4, np.nan))).step(
        PANDA_READY, 0.0
    )
    assert step.result is MotionResult.REFUSED and "quaternion" in step.detail
    assert np.array_equal(step.q_command, PANDA_READY)


def test_a_goal_provider_can_refuse_with_a_safety_fault() -> None:
    def goal(now: float) -> Goal | None:
        raise SafetyFault("mouth estimate too old")

    step = Motion("stale", PANDA, goal).step(PANDA_READY, 0.0)
    assert step.result is MotionResult.REFUSED and step.detail == "mouth estimate too old"


def test_slows_near_the_face() -> None:
    profile = SpeedProfile()
    geometry = DeliveryGeometry(distance_to_mouth=0.02)
    q_stand_off, _ = run(
        Motion("stand-off", PANDA, fixed_goal(*stand_off_pose(MOUTH)), preferred_posture=PANDA_READY),
        PANDA_READY.copy(),
    )
    durations, speeds_near = {}, {}
    for face in (lambda now: MOUTH, None):
        goal = fixed_goal(*approach_pose(MOUTH, geometry))
        motion = Motion("approach", PANDA, goal, speed=profile, face=face, preferred_posture=PANDA_READY)
        _, steps = run(motion, q_stand_off.copy())
        assert steps[-1][2].result is MotionResult.REACHED
        positions = np.array([tool_position(q) for _, q, _ in steps])
        speed = np.linalg.norm(np.diff(positions, axis=0), axis=1) / DT
        distance = np.linalg.norm(positions[:-1] - MOUTH, axis=1)
        if face is not None:
            # Every tick within the profile for the distance it started at.
            allowed = np.array([profile.speed_at(d) for d in distance])
            assert np.all(speed <= allowed * 1.02 + 1e-4)
        speeds_near[face is None] = float(np.max(speed[distance < 0.08]))
        durations[face is None] = steps[-1][0]
    assert speeds_near[False] <= profile.speed_at(0.08) * 1.02
    assert speeds_near[True] > 1.3 * speeds_near[False]  # without the face it would go faster there
    assert durations[False] > durations[True]


def test_a_face_provider_that_loses_the_face_means_slow() -> None:
    profile = SpeedProfile()
    start = tool_position(PANDA_READY)
    goal = fixed_goal(start + np.array([0.0, 0.3, 0.0]), LEVEL)
    motion = Motion("blind", PANDA, goal, speed=profile, face=lambda now: None, preferred_posture=PANDA_READY)
    _, steps = run(motion, PANDA_READY.copy())
    assert max(s.speed_limit for _, _, s in steps) == pytest.approx(profile.near_speed)


def test_an_unreachable_goal_stalls_with_the_reason() -> None:
    ws = Workspace(upper=(1.3, 0.7, 0.9))
    params = MotionParams(stall_window=1.0)
    motion = Motion(
        "too far",
        PANDA,
        fixed_goal([1.15, 0.0, 0.3], LEVEL),
        workspace=ws,
        params=params,
        preferred_posture=PANDA_READY,
    )
    _, steps = run(motion, PANDA_READY.copy())
    final = steps[-1][2]
    assert final.result is MotionResult.STALLED
    assert "no progress" in final.detail
    assert final.distance_remaining > 0.1
    assert np.array_equal(final.q_command, steps[-2][2].q_command)


def test_times_out() -> None:
    params = MotionParams(timeout=0.5)
    goal = fixed_goal(tool_position(PANDA_READY) + np.array([0.0, 0.3, 0.0]), LEVEL)
    _, steps = run(Motion("slow", PANDA, goal, params=params), PANDA_READY.copy())
    final = steps[-1][2]
    assert final.result is MotionResult.TIMEOUT and 0.5 < final.elapsed <= 0.5 + 2 * DT
    assert 0.0 < final.progress < 1.0


def test_a_lagging_arm_still_gets_there() -> None:
    goal_p, goal_q = stand_off_pose(MOUTH)
    motion = Motion("laggy", PANDA, fixed_goal(goal_p, goal_q), preferred_posture=PANDA_READY)
    _, steps = run(motion, PANDA_READY.copy(), follow=0.4)
    assert steps[-1][2].result is MotionResult.REACHED


def test_progress_fields_are_the_same_for_every_motion_and_json_ready() -> None:
    reached = Motion("a", PANDA, fixed_goal(*stand_off_pose(MOUTH)), preferred_posture=PANDA_READY)
    _, steps = run(reached, PANDA_READY.copy())
    refused = Motion("b", PANDA, fixed_goal([0.5, 0.0, 5.0], LEVEL)).step(PANDA_READY, 0.0)
    lost = Motion("c", PANDA, lambda now: None).step(PANDA_READY, 0.0)
    records = [
        steps[1][2].as_event_data(),
        steps[-1][2].as_event_data(),
        refused.as_event_data(),
        lost.as_event_data(),
    ]
    assert all(r.keys() == records[0].keys() for r in records)
    decoded = json.loads(json.dumps(records))
    assert decoded[1]["result"] == "reached" and decoded[2]["result"] == "refused"
    assert decoded[3]["distance_remaining"] is None and decoded[3]["holding"] is True
    assert decoded[1]["path_length"] == pytest.approx(reached.path_length) and reached.path_length > 0.05
