"""The numpy Panda the motion tests run on agrees with pybullet's franka_panda/panda.urdf."""

from collections.abc import Iterator

import numpy as np
import pybullet
import pybullet_data
import pytest

from feedd.motion.panda_model import PANDA_LIMITS, PandaKinematics
from feedd.motion.rotations import angle_between, quat_to_matrix

GRASP_TARGET_LINK = 11


@pytest.fixture(scope="module")
def panda() -> Iterator[tuple[int, int, list[int]]]:
    client = pybullet.connect(pybullet.DIRECT)
    body = pybullet.loadURDF(
        pybullet_data.getDataPath() + "/franka_panda/panda.urdf", useFixedBase=True, physicsClientId=client
    )
    movable = [
        j
        for j in range(pybullet.getNumJoints(body, physicsClientId=client))
        if pybullet.getJointInfo(body, j, physicsClientId=client)[2] != pybullet.JOINT_FIXED
    ]
    yield client, body, movable
    pybullet.disconnect(client)


@pytest.mark.sim
def test_grasp_target_pose_and_jacobian_match_pybullet(panda: tuple[int, int, list[int]]) -> None:
    client, body, movable = panda
    model = PandaKinematics(tool_offset=np.eye(4))  # tool = the grasp target itself
    rng = np.random.default_rng(3)
    for _ in range(10):
        q = rng.uniform(PANDA_LIMITS.lower, PANDA_LIMITS.upper)
        for joint, angle in zip(movable[:7], q, strict=True):
            pybullet.resetJointState(body, joint, angle, physicsClientId=client)
        state = pybullet.getLinkState(
            body, GRASP_TARGET_LINK, computeForwardKinematics=True, physicsClientId=client
        )
        pose = model.tool_pose(q)
        assert np.allclose(pose[:3, 3], state[4], atol=1e-6)
        assert angle_between(pose[:3, :3], quat_to_matrix(state[5])) < 1e-6
        angles = [*q.tolist(), 0.0, 0.0]  # pybullet wants every movable joint, fingers included
        linear, angular = pybullet.calculateJacobian(
            body, GRASP_TARGET_LINK, [0.0, 0.0, 0.0], angles, [0.0] * 9, [0.0] * 9, physicsClientId=client
        )
        expected = np.vstack([np.array(linear)[:, :7], np.array(angular)[:, :7]])
        assert np.allclose(model.jacobian(q), expected, atol=1e-6)
