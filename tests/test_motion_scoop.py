"""The scoop replay: demo file parsing, interpolation, offsets and speed, the scoop point policy, and
tracking the replay with the planner on the 7-DOF Panda model."""

import itertools
import json
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from feedd.errors import ConfigError
from feedd.motion.limits import MAX_TOOL_SPEED, SpeedProfile
from feedd.motion.motion import Motion, MotionResult, MotionStep, fixed_goal
from feedd.motion.panda_model import PANDA_READY, PandaKinematics
from feedd.motion.rotations import (
    angle_between,
    matrix_to_quat,
    quat_to_matrix,
    rotation_vector_to_matrix,
    tilt_from_level,
)
from feedd.motion.scoop import (
    DEFAULT_DEMO_PATH,
    ScoopDemo,
    ScoopPointPolicy,
    ScoopReplay,
    choose_scoop_point,
    load_scoop_demo,
    parse_scoop_demo,
)

DT = 1.0 / 60.0
PANDA = PandaKinematics()
SCOOP_CENTRE = np.array([0.45, -0.20, 0.03])  # the sim's bowl, on the food surface


def synthetic_demo(rate_hz: float = 50.0, duration: float = 2.0) -> dict[str, Any]:
    """A scoop like a person's: from above and behind the point, tip down into the food, drag
    forward under the surface, turn level again (the food stays on) and lift."""
    samples = []
    for t in np.arange(0.0, duration + 1e-9, 1.0 / rate_hz):
        s = t / duration
        x = -0.04 + 0.08 * s
        z = 0.05 - 0.07 * math.sin(math.pi * min(s / 0.8, 1.0)) + (0.04 * (s - 0.8) / 0.2 if s > 0.8 else 0.0)
        pitch = 0.5 * math.sin(math.pi * min(s / 0.7, 1.0))  # rotating about y tips the spoon's x down
        quaternion = matrix_to_quat(rotation_vector_to_matrix([0.0, pitch, 0.0]))
        samples.append({"t": round(float(t), 6), "position": [x, 0.0, z], "quaternion": quaternion.tolist()})
    return {
        "rate_hz": rate_hz,
        "frame": "relative to the scoop point on the food surface; base-frame axes",
        "samples": samples,
    }


def write(tmp_path: Path, document: object) -> Path:
    path = tmp_path / "scoop_demo.json"
    path.write_text(json.dumps(document))
    return path


def test_loads_a_demo_file_and_interpolates_between_samples(tmp_path: Path) -> None:
    document = synthetic_demo()
    demo = load_scoop_demo(write(tmp_path, document))
    assert demo.rate_hz == 50.0 and demo.duration == pytest.approx(2.0)
    assert demo.positions.shape == (101, 3) and demo.quaternions.shape == (101, 4)
    for i in (0, 17, 100):
        sample = document["samples"][i]
        position, quaternion = demo.pose_at(sample["t"])
        assert np.allclose(position, sample["position"])
        assert angle_between(quat_to_matrix(quaternion), quat_to_matrix(sample["quaternion"])) < 1e-9
    a, b = document["samples"][30], document["samples"][31]
    position, quaternion = demo.pose_at((a["t"] + b["t"]) / 2)
    assert np.allclose(position, (np.array(a["position"]) + b["position"]) / 2)
    ra, rb, mid = quat_to_matrix(a["quaternion"]), quat_to_matrix(b["quaternion"]), quat_to_matrix(quaternion)
    assert angle_between(ra, mid) == pytest.approx(angle_between(ra, rb) / 2, abs=1e-9)
    # Held at the ends.
    assert np.allclose(demo.pose_at(-1.0)[0], document["samples"][0]["position"])
    assert np.allclose(demo.pose_at(99.0)[0], document["samples"][-1]["position"])


def test_opposite_quaternion_signs_in_the_file_do_not_make_the_spoon_spin() -> None:
    document = synthetic_demo()
    unflipped = parse_scoop_demo(synthetic_demo())
    for sample in document["samples"][1::2]:
        sample["quaternion"] = [-v for v in sample["quaternion"]]
    demo = parse_scoop_demo(document)
    times = np.linspace(0.0, demo.duration, 400)
    rotations = [quat_to_matrix(demo.pose_at(t)[1]) for t in times]
    steps = [angle_between(a, b) for a, b in itertools.pairwise(rotations)]
    assert max(steps) < 0.02
    assert demo.peak_angular_speed() == pytest.approx(unflipped.peak_angular_speed())
    # The synthetic scoop tips by 0.5 sin(pi t / 1.4) rad: its peak rate is 0.5 pi / 1.4 rad/s.
    assert demo.peak_angular_speed() == pytest.approx(0.5 * math.pi / 1.4, rel=0.01)


@pytest.mark.parametrize(
    ("mutate", "key"),
    [
        (lambda d: d.pop("rate_hz"), "rate_hz"),
        (lambda d: d.update(samples=d["samples"][:1]), "samples"),
        (lambda d: d["samples"][3].update(t=d["samples"][2]["t"]), r"samples\[3\]\.t"),
        (lambda d: d["samples"][4].update(position=[0.0, 0.1]), r"samples\[4\]\.position"),
        (lambda d: d["samples"][5].update(quaternion=[0.0, 0.0, 0.0, 2.0]), r"samples\[5\]\.quaternion"),
        (lambda d: d["samples"][6].update(position=[0.0, "a", 0.0]), r"samples\[6\]\.position"),
    ],
)
def test_a_malformed_demo_is_refused_naming_the_key(
    tmp_path: Path, mutate: Callable[[dict[str, Any]], object], key: str
) -> None:
    document = synthetic_demo()
    mutate(document)
    with pytest.raises(ConfigError, match=key):
        load_scoop_demo(write(tmp_path, document))


def test_a_demo_written_as_text_reads_back_to_the_same_poses() -> None:
    demo = parse_scoop_demo(synthetic_demo())
    text = demo.to_text()
    assert text.count("\n") == len(demo.times) + 4  # one sample a line: re-recordings diff readably
    again = parse_scoop_demo(json.loads(text))
    assert again.rate_hz == demo.rate_hz and again.frame == demo.frame
    assert np.allclose(again.times, demo.times, atol=1e-6)
    for t in np.linspace(0.0, demo.duration, 37):
        (p0, q0), (p1, q1) = demo.pose_at(t), again.pose_at(t)
        assert np.allclose(p0, p1, atol=1e-6)
        assert angle_between(quat_to_matrix(q0), quat_to_matrix(q1)) < 1e-5


def test_an_unreadable_demo_file_is_a_config_error(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="cannot read"):
        load_scoop_demo(tmp_path / "missing.json")
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(ConfigError, match="not JSON"):
        load_scoop_demo(bad)


def test_replay_offsets_by_the_scoop_point_and_slows_down() -> None:
    demo = parse_scoop_demo(synthetic_demo())
    replay = ScoopReplay(demo, SCOOP_CENTRE, speed_factor=0.2)
    assert replay.duration == pytest.approx(demo.duration * 5)
    for t in (0.0, 1.3, 4.9, 10.0):
        position, quaternion = replay.pose_at(t)
        expected_position, expected_quaternion = demo.pose_at(t * 0.2)
        assert np.allclose(position, SCOOP_CENTRE + expected_position)
        assert np.allclose(quaternion, expected_quaternion)
    assert np.allclose(replay.start_pose()[0], SCOOP_CENTRE + demo.positions[0])
    assert np.allclose(replay.end_pose()[0], SCOOP_CENTRE + demo.positions[-1])
    assert replay.peak_speed() == pytest.approx(demo.peak_speed() * 0.2)
    with pytest.raises(ConfigError):
        ScoopReplay(demo, SCOOP_CENTRE, speed_factor=0.0)


def test_scoop_goal_starts_its_clock_on_first_use_and_reports_the_schedule() -> None:
    replay = ScoopReplay(parse_scoop_demo(synthetic_demo()), SCOOP_CENTRE)
    goal = replay.goal()
    assert goal.progress(100.0) == 0.0 and not goal.finished(100.0)
    assert np.allclose(goal(100.0)[0], replay.start_pose()[0])
    assert goal.progress(100.0 + replay.duration / 2) == pytest.approx(0.5)
    assert not goal.finished(100.0 + replay.duration - 0.01) and goal.finished(100.0 + replay.duration)
    assert np.allclose(goal(100.0 + 2.0)[0], replay.pose_at(2.0)[0])


def track(
    replay: ScoopReplay, speed: SpeedProfile
) -> tuple[np.ndarray, list[MotionStep], np.ndarray, np.ndarray]:
    """Bring the spoon to the replay's start, then follow the replay; return the per-tick errors."""
    q = PANDA_READY.copy()
    to_start = Motion(
        "to scoop start", PANDA, fixed_goal(*replay.start_pose()), preferred_posture=PANDA_READY
    )
    t = 0.0
    while not (step := to_start.step(q, t)).done:
        q, t = step.q_command, t + DT
    assert step.result is MotionResult.REACHED
    goal = replay.goal()
    motion = Motion("scoop", PANDA, goal, speed=speed, preferred_posture=PANDA_READY)
    position_lag, rotation_lag, steps = [], [], []
    while t < 60.0:
        step = motion.step(q, t)
        steps.append(step)
        assert goal.start_time is not None
        target_position, target_quaternion = replay.pose_at(t - goal.start_time)
        pose = PANDA.tool_pose(q)
        position_lag.append(float(np.linalg.norm(pose[:3, 3] - target_position)))
        rotation_lag.append(angle_between(pose[:3, :3], quat_to_matrix(target_quaternion)))
        q, t = step.q_command, t + DT
        if step.done:
            break
    return q, steps, np.array(position_lag), np.array(rotation_lag)


def test_the_planner_tracks_the_replay_in_position_and_orientation() -> None:
    replay = ScoopReplay(parse_scoop_demo(synthetic_demo()), SCOOP_CENTRE, speed_factor=0.2)
    speed = replay.tracking_speed(SpeedProfile())
    q, steps, position_lag, rotation_lag = track(replay, speed)
    assert steps[-1].result is MotionResult.REACHED
    assert steps[-1].elapsed >= replay.duration
    assert position_lag.max() < 0.01 and rotation_lag.max() < math.radians(5.0)
    assert np.linalg.norm(PANDA.tool_pose(q)[:3, 3] - replay.end_pose()[0]) < 0.005
    progress = [s.progress for s in steps]
    assert progress[0] < 0.05 and max(progress[:-1]) <= 0.99 and progress[-1] == 1.0
    # The tool really went under the food surface (the demo dips 2 cm below it).
    assert min(s.tool_position[2] for s in steps) < SCOOP_CENTRE[2] - 0.01


def test_tracking_speed_gives_the_planner_the_headroom_the_replay_needs() -> None:
    replay = ScoopReplay(parse_scoop_demo(synthetic_demo()), SCOOP_CENTRE, speed_factor=0.5)
    assert replay.peak_speed() > 0.06
    slow = SpeedProfile(far_speed=replay.peak_speed() / 3, near_speed=0.02, angular_speed=0.2)
    fitted = replay.tracking_speed(slow)
    assert (
        fitted.far_speed >= 1.5 * replay.peak_speed()
        and fitted.angular_speed >= 1.5 * replay.peak_angular_speed()
    )
    _, _, lag_slow, _ = track(replay, slow)
    _, _, lag_fitted, _ = track(replay, fitted)
    assert lag_fitted.max() < 0.01 < lag_slow.max()
    # Too fast a replay for the tool speed ceiling is a configuration error, not a fast spoon.
    fast = ScoopReplay(replay.demo, SCOOP_CENTRE, speed_factor=1.0)
    assert 2.0 * fast.peak_speed() > MAX_TOOL_SPEED
    with pytest.raises(ConfigError):
        fast.tracking_speed(SpeedProfile(), headroom=2.0)


def test_random_scoop_points_fill_the_rectangle_and_repeat_with_the_seed() -> None:
    policy = ScoopPointPolicy()
    points = np.array([choose_scoop_point(SCOOP_CENTRE, policy, np.random.default_rng(7)) for _ in range(1)])
    rng = np.random.default_rng(7)
    draws = np.array([choose_scoop_point(SCOOP_CENTRE, policy, rng) for _ in range(2000)])
    assert np.allclose(draws[0], points[0])  # same seed, same first point
    offsets = draws - SCOOP_CENTRE
    assert np.all(np.abs(offsets[:, 0]) <= 0.03) and np.all(np.abs(offsets[:, 1]) <= 0.015)
    assert offsets[:, 0].max() > 0.029 and offsets[:, 0].min() < -0.029
    assert offsets[:, 1].max() > 0.0145 and offsets[:, 1].min() < -0.0145
    assert np.all(offsets[:, 2] == 0.0)
    assert abs(offsets[:, 0].mean()) < 0.002 and abs(offsets[:, 1].mean()) < 0.001
    turned = np.array(
        [choose_scoop_point(SCOOP_CENTRE, ScoopPointPolicy(yaw=math.pi / 2), rng) for _ in range(500)]
    )
    assert np.abs(turned[:, 0] - SCOOP_CENTRE[0]).max() <= 0.015 + 1e-12
    assert np.abs(turned[:, 1] - SCOOP_CENTRE[1]).max() > 0.02


def test_fixed_scoop_point_policy_always_gives_the_centre() -> None:
    rng = np.random.default_rng(0)
    assert np.array_equal(choose_scoop_point(SCOOP_CENTRE, ScoopPointPolicy(mode="fixed"), rng), SCOOP_CENTRE)
    with pytest.raises(ConfigError):
        ScoopPointPolicy(mode="sometimes")  # type: ignore[arg-type]


@pytest.mark.skipif(
    not DEFAULT_DEMO_PATH.exists(), reason="the sim has not recorded feedd/data/scoop_demo.json yet"
)
def test_the_recorded_demo_file_is_well_formed_and_trackable() -> None:
    raw = json.loads(DEFAULT_DEMO_PATH.read_text())
    assert set(raw) >= {"rate_hz", "frame", "samples"}
    demo = load_scoop_demo()
    assert isinstance(demo, ScoopDemo)
    assert demo.rate_hz == 50
    assert np.allclose(np.diff(demo.times), 1.0 / demo.rate_hz, atol=0.25 / demo.rate_hz)
    assert demo.duration > 0.5
    # A scoop: it goes down to the food surface and comes out level with the spoon up.
    assert demo.positions[:, 2].min() < 0.01
    assert tilt_from_level(quat_to_matrix(demo.quaternions[-1])) < math.radians(10.0)
    replay = ScoopReplay(demo, SCOOP_CENTRE)
    replay.tracking_speed(SpeedProfile())  # fits under the tool speed ceiling at 1/5 speed
    assert replay.peak_speed() <= MAX_TOOL_SPEED
