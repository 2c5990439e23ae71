import math

import numpy as np
import pytest

from feedd.errors import ConfigError, SafetyFault
from feedd.motion.limits import MAX_TOOL_SPEED, SpeedProfile, Workspace


def test_goal_outside_the_box_is_refused_naming_the_axis_and_limit() -> None:
    ws = Workspace(lower=(-0.2, -0.5, 0.0), upper=(0.9, 0.5, 0.8))
    ws.check_goal([0.5, 0.1, 0.3])  # inside: no error
    with pytest.raises(SafetyFault) as err:
        ws.check_goal([0.5, 0.1, -0.01])
    assert "z" in err.value.message and "below" in err.value.message and "0.000" in err.value.message
    assert err.value.code == "safety_fault"
    with pytest.raises(SafetyFault, match=r"y = 0\.600 m is above"):
        ws.check_goal([0.5, 0.6, 0.3])
    with pytest.raises(SafetyFault, match="finite"):
        ws.check_goal([0.5, math.nan, 0.3])


def test_goal_inside_the_base_keep_away_cylinder_is_refused() -> None:
    ws = Workspace(base_keepout_radius=0.2)
    with pytest.raises(SafetyFault, match="keep-away"):
        ws.check_goal([0.1, 0.1, 0.5])
    assert ws.contains([0.25, 0.0, 0.5])
    # A column of limited height lets the spoon pass above it.
    low = Workspace(base_keepout_radius=0.2, base_keepout_height=0.3)
    assert low.contains([0.1, 0.1, 0.5])
    assert not low.contains([0.1, 0.1, 0.2])


def test_safe_target_pushes_radially_out_of_the_cylinder_and_into_the_box() -> None:
    ws = Workspace(lower=(-0.5, -0.5, 0.0), upper=(0.9, 0.5, 0.8), base_keepout_radius=0.2)
    inside = np.array([0.05, 0.1, 0.4])
    pushed = ws.safe_target(inside, current=[0.3, 0.3, 0.4])
    assert math.hypot(*pushed[:2]) == pytest.approx(0.2)
    # Radially: the direction from the axis is kept, height untouched.
    assert np.allclose(pushed[:2] / np.linalg.norm(pushed[:2]), inside[:2] / np.linalg.norm(inside[:2]))
    assert pushed[2] == inside[2]
    # A target on the axis itself goes out on the side the tool is on.
    on_axis = ws.safe_target([0.0, 0.0, 0.4], current=[0.0, -0.3, 0.4])
    assert np.allclose(on_axis, [0.0, -0.2, 0.4])
    # Outside the box: clamped onto it.
    assert np.allclose(ws.safe_target([1.2, 0.0, -0.1], current=[0.5, 0.0, 0.2]), [0.9, 0.0, 0.0])
    outside = np.array([0.5, 0.1, 0.3])
    assert np.array_equal(ws.safe_target(outside, current=outside), outside)


def test_workspace_validates_its_bounds() -> None:
    with pytest.raises(ConfigError, match=r"lower\.x"):
        Workspace(lower=(1.0, -0.5, 0.0), upper=(0.9, 0.5, 0.8))


def test_speed_profile_is_fast_far_slow_near_and_monotone_smooth() -> None:
    profile = SpeedProfile()
    assert profile.speed_at(None) == profile.far_speed == 0.15
    assert profile.speed_at(1.0) == pytest.approx(0.15)
    assert profile.speed_at(0.0) == pytest.approx(0.06)
    assert profile.speed_at(profile.near_distance) == pytest.approx(0.06)
    distances = np.linspace(0.0, 0.5, 501)
    speeds = np.array([profile.speed_at(d) for d in distances])
    assert np.all(np.diff(speeds) >= -1e-15)
    assert speeds.min() >= profile.near_speed - 1e-12 and speeds.max() <= profile.far_speed + 1e-12
    # Smooth: never steeper than twice a straight ramp across the band, and flat where the band meets
    # the constant speeds on either side (no kink a person would feel as a jerk).
    slopes = np.diff(speeds) / np.diff(distances)
    ramp = (profile.far_speed - profile.near_speed) / (profile.far_distance - profile.near_distance)
    assert slopes.max() < 2 * ramp
    ends = (np.abs(distances[:-1] - profile.near_distance) < 0.002) | (
        np.abs(distances[:-1] - profile.far_distance) < 0.002
    )
    assert np.all(slopes[ends] < 0.1 * ramp)
    mid = (profile.near_distance + profile.far_distance) / 2
    assert profile.speed_at(mid) == pytest.approx((profile.near_speed + profile.far_speed) / 2)


def test_braking_speed_lets_the_tool_stop_at_the_goal() -> None:
    profile = SpeedProfile(max_acceleration=0.5)
    assert profile.braking_speed(0.0) == 0.0
    v = profile.braking_speed(0.01)
    assert v**2 / (2 * 0.5) == pytest.approx(0.01)


def test_speed_profile_refuses_inconsistent_or_excessive_speeds() -> None:
    with pytest.raises(ConfigError):
        SpeedProfile(near_speed=0.2, far_speed=0.1)
    with pytest.raises(ConfigError):
        SpeedProfile(far_speed=MAX_TOOL_SPEED + 0.01)
    with pytest.raises(ConfigError):
        SpeedProfile(near_distance=0.3, far_distance=0.1)
    SpeedProfile(near_speed=0.02, far_speed=0.02)  # the slowest user setting is fine
