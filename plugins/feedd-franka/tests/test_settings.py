"""Strict settings: every bad key is a ConfigError naming it; nothing is coerced."""

from __future__ import annotations

import numpy as np
import pytest
from feedd.drivers.protocol import ToolName
from feedd.drivers.registry import load_driver_declaration
from feedd.errors import ConfigError

from feedd_franka.driver import tool_frames
from feedd_franka.settings import FrankaSettings, parse_settings


def test_the_defaults_need_only_a_host() -> None:
    settings = parse_settings({"host": "172.16.0.2"})
    assert settings.max_joint_velocity == [1.0] * 7
    assert np.all(settings.lower() < settings.upper())


@pytest.mark.parametrize(
    ("raw", "message"),
    [
        ({}, r"driver\.settings\.host: Field required"),
        ({"host": "not a host!"}, r"driver\.settings\.host: .*neither an IP address nor a host name"),
        ({"host": "10.0.0.2", "speed": 1}, r"driver\.settings\.speed: unknown setting"),
        ({"host": "10.0.0.2", "max_joint_velocity": [3.0] * 7}, r"max_joint_velocity: .*joint 1: 3\.0 rad/s"),
        ({"host": "10.0.0.2", "max_joint_velocity": [1.0] * 6}, r"driver\.settings\.max_joint_velocity: "),
        (
            {"host": "10.0.0.2", "joint_upper": [3.0, 1.7, 2.8, -0.1, 2.8, 3.7, 2.8]},
            r"leaves the robot's range",
        ),
        ({"host": "10.0.0.2", "spoon_mount": {"xyz": [0.1, 0.0, 0.9]}}, r"spoon_mount\.xyz: .*0\.5 m"),
        ({"host": "10.0.0.2", "control_rate_hz": "100"}, r"driver\.settings\.control_rate_hz: "),
        ({"host": "10.0.0.2", "grasp_force": float("nan")}, r"driver\.settings: |grasp_force"),
    ],
)
def test_a_bad_setting_names_its_key(raw: dict[str, object], message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        parse_settings(raw)


def test_the_declaration_is_registered_as_a_third_party_would() -> None:
    declaration = load_driver_declaration("franka")
    assert declaration.settings_model is FrankaSettings and declaration.arm_dof == 7


def test_tool_frames_put_the_grasp_point_where_the_mounts_say() -> None:
    settings = parse_settings({"host": "10.0.0.2"})
    frames = tool_frames(settings)
    spoon_in_hand = settings.spoon_mount.matrix()
    grasp_in_hand = spoon_in_hand @ frames[ToolName.GRASP].offset
    np.testing.assert_allclose(grasp_in_hand, settings.grasp_point.matrix(), atol=1e-12)
