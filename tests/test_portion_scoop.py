"""Eq. 3's scoop: the demo at a constant speed V, a goal the estimate can stop, and the lift after it."""

from __future__ import annotations

import numpy as np
import pytest

from feedd.errors import ConfigError
from feedd.motion.rotations import quat_to_matrix
from feedd.motion.scoop import (
    ScoopReplay,
    StoppableScoopGoal,
    collection_window,
    constant_speed_demo,
    insertion_end,
    level_drag_demo,
    lift_after_stop,
    load_scoop_demo,
)


def test_the_retimed_demo_moves_along_the_same_path_at_the_constant_speed() -> None:
    demo = load_scoop_demo()
    fast = constant_speed_demo(demo, 0.015, lever_m=0.0)
    assert np.array_equal(fast.positions, demo.positions)
    steps = np.linalg.norm(np.diff(fast.positions, axis=0), axis=1) / np.diff(fast.times)
    moving = np.linalg.norm(np.diff(demo.positions, axis=0), axis=1) > 1e-5
    assert np.allclose(steps[moving], 0.015, rtol=1e-6)
    path = float(np.sum(np.linalg.norm(np.diff(demo.positions, axis=0), axis=1)))
    assert fast.duration == pytest.approx(path / 0.015, rel=1e-3)
    with pytest.raises(ConfigError):
        constant_speed_demo(demo, 0.0)


def test_a_stopped_goal_stands_still_from_the_stop_and_counts_as_finished() -> None:
    replay = ScoopReplay(constant_speed_demo(load_scoop_demo(), 0.015), np.array([0.45, -0.2, 0.016]), 1.0)
    goal = StoppableScoopGoal(replay)
    tick = 1.0 / 60.0
    poses = [goal(10.0 + k * tick)[0] for k in range(60)]
    assert np.linalg.norm(poses[-1] - poses[-2]) > 1e-5, "moving before the stop"
    assert not goal.finished(10.0 + 60 * tick)
    stop_at = 10.0 + 60 * tick
    held = goal(stop_at)[0]
    goal.stop(stop_at, "target")
    after = [goal(stop_at + k * tick)[0] for k in range(1, 30)]
    assert all(np.allclose(p, held) for p in after), "the goal does not move after the stop"
    assert goal.finished(stop_at + tick) and goal.progress(stop_at + tick) == 1.0
    assert goal.schedule_time(stop_at + 5.0) == pytest.approx(60 * tick)


def test_the_insertion_ends_at_the_deepest_point_and_the_lift_turns_the_bowl_up_before_rising() -> None:
    demo = load_scoop_demo()
    deepest = insertion_end(demo)
    assert 0.0 < deepest < demo.duration
    assert demo.pose_at(deepest)[0][2] == pytest.approx(float(np.min(demo.positions[:, 2])))
    stop = np.array([0.45, -0.2, 0.012])
    (turn_at, turn_q), (rise_at, rise_q) = lift_after_stop(stop, demo, rise_m=0.02)
    assert np.allclose(turn_at, stop) and np.allclose(rise_at, stop + np.array([0.0, 0.0, 0.02]))
    tip_up = quat_to_matrix(turn_q)[2, 0]  # z of the spoon's axis: > 0 is the tip above the bowl
    assert tip_up > 0.0 and np.allclose(turn_q, rise_q)


def test_the_portion_scoop_drags_the_spoon_level_under_the_surface_between_insertion_and_lift() -> None:
    demo = load_scoop_demo()
    drag = constant_speed_demo(level_drag_demo(demo, drag_m=0.04, depth_m=0.004), 0.015)
    start, end = collection_window(drag)
    assert end - start == pytest.approx(0.04 / 0.015, rel=0.02)
    for t in np.linspace(start, end, 9):
        position, quaternion = drag.pose_at(float(t))
        assert position[2] == pytest.approx(-0.004, abs=1e-6)
        assert quat_to_matrix(quaternion)[2, 2] == pytest.approx(1.0, abs=1e-6), "level while it drags"
    assert drag.positions[-1][2] > 0.05, "then lifted out of the food"
    assert insertion_end(drag) == start
