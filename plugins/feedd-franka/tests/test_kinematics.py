"""The numpy Panda model against the sim's PyBullet model of the same URDF and spoon mount."""

from __future__ import annotations

import numpy as np
import pytest
from feedd.drivers.protocol import JointLimits

from feedd_franka.kinematics import PandaKinematics
from feedd_franka.settings import parse_settings


@pytest.fixture(scope="module")
def models() -> tuple[PandaKinematics, object]:
    kinematics = pytest.importorskip("sim.kinematics", reason="the sim's PyBullet model is the reference")
    reference = kinematics.PandaKinematics()
    settings = parse_settings({"host": "127.0.0.1"})
    limits = JointLimits(settings.lower(), settings.upper(), np.array(settings.max_joint_velocity))
    return PandaKinematics(settings.spoon_mount.matrix(), limits), reference


def _configurations(count: int) -> np.ndarray:
    rng = np.random.default_rng(7)
    settings = parse_settings({"host": "127.0.0.1"})
    return rng.uniform(settings.lower(), settings.upper(), size=(count, 7))


def test_tool_pose_matches_pybullet_to_a_micrometre(models: tuple[PandaKinematics, object]) -> None:
    ours, reference = models
    for q in _configurations(25):
        error = np.abs(ours.tool_pose(q) - reference.tool_pose(q)).max()  # type: ignore[attr-defined]
        assert error < 1e-6, f"q = {q}: differs by {error:.2e}"


def test_jacobian_matches_pybullet(models: tuple[PandaKinematics, object]) -> None:
    ours, reference = models
    for q in _configurations(10):
        error = np.abs(ours.jacobian(q) - reference.jacobian(q)).max()  # type: ignore[attr-defined]
        assert error < 1e-6, f"q = {q}: differs by {error:.2e}"


def test_a_bad_joint_vector_is_refused(models: tuple[PandaKinematics, object]) -> None:
    ours, _ = models
    with pytest.raises(ValueError, match="7 finite joint angles"):
        ours.tool_pose(np.array([0.0, 0.0, np.nan, -1.5, 0.0, 1.5, 0.0]))
