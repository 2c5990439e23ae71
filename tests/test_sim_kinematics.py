"""The kinematic model agrees with the simulated arm; the taught poses are reachable and level."""

from __future__ import annotations

import numpy as np
import pytest

from feedd.drivers.protocol import DriverOptions, KinematicModel
from feedd.motion.rotations import pose_matrix
from sim import operations, world
from sim.driver import create_driver, sim_handle
from sim.ik import UnreachablePose, rotation_error, solve_pose
from sim.kinematics import shared_kinematics
from sim.scoop_demo import move_joints
from sim.taught_poses import taught_poses


def test_model_is_a_kinematic_model_with_the_pandas_limits() -> None:
    model = shared_kinematics()
    assert isinstance(model, KinematicModel)
    assert model.dof == 7
    assert model.jacobian(world.IK_SEED).shape == (6, 7)
    # Joint 4 of the Panda only bends one way; joint 6 nearly so.
    assert model.limits.upper[3] <= 0.0
    assert model.limits.lower[5] < 0.0 < model.limits.upper[5]


def test_tool_frame_is_the_spoon_with_the_hand_pointing_down() -> None:
    """Transit orientation (tool = base axes) is the hand pointing down, the Panda's natural posture."""
    model = shared_kinematics()
    q = solve_pose(model, pose_matrix(world.HOME_TOOL_POSITION, world.LEVEL_QUATERNION), world.IK_SEED)
    pose = model.tool_pose(q)
    assert np.allclose(pose[:3, :3], np.eye(3), atol=1e-4)
    assert np.allclose(pose[:3, 3], world.HOME_TOOL_POSITION, atol=1e-5)


def test_ik_round_trip_from_a_nearby_seed() -> None:
    model = shared_kinematics()
    rng = np.random.default_rng(7)
    for _ in range(5):
        q_true = np.clip(world.IK_SEED + rng.normal(0, 0.3, 7), model.limits.lower, model.limits.upper)
        target = model.tool_pose(q_true)
        q = solve_pose(model, target, q_true + rng.normal(0, 0.05, 7))
        reached = model.tool_pose(q)
        assert np.linalg.norm(reached[:3, 3] - target[:3, 3]) < 1e-4
        assert np.linalg.norm(rotation_error(target[:3, :3], reached[:3, :3])) < 1e-3


def test_ik_refuses_a_pose_out_of_reach() -> None:
    far = pose_matrix(np.array([1.5, 0.0, 0.3]), world.LEVEL_QUATERNION)
    with pytest.raises(UnreachablePose):
        solve_pose(shared_kinematics(), far, world.IK_SEED, max_iterations=50)


def test_taught_poses_are_reached_by_their_joints_and_level() -> None:
    poses = taught_poses()
    model = shared_kinematics()
    for name in ("home", "above_bowl", "spoon_calibration"):
        taught = getattr(poses, name)
        assert taught.joints is not None
        reached = model.tool_pose(taught.joints)
        assert np.linalg.norm(reached[:3, 3] - taught.position) < 1e-4, name
        assert reached[2, 2] > np.cos(np.radians(0.5)), f"{name} is not level"
    assert poses.home.joints is not None and np.allclose(poses.home_joints, poses.home.joints)
    camera = pose_matrix(poses.scene_camera.position, poses.scene_camera.quaternion)
    to_mouth = poses.mouth_nominal - camera[:3, 3]
    assert np.dot(camera[:3, 2], to_mouth / np.linalg.norm(to_mouth)) > np.cos(np.radians(5)), (
        "the scene camera must look at the face"
    )
    assert "spoon_calibration_quaternion = " in poses.as_toml()


@pytest.mark.sim
async def test_kinematic_model_agrees_with_the_world_arm_to_a_tenth_of_a_millimetre() -> None:
    driver = await create_driver(
        DriverOptions(settings={"scene_camera": {"rate_hz": 0}, "spoon_camera": {"rate_hz": 0}})
    )
    try:
        engine = sim_handle(driver).engine
        await driver.arm.enable()
        model = driver.arm.kinematics
        rng = np.random.default_rng(3)
        start = driver.arm.joint_state().positions.copy()
        for _ in range(3):
            goal = np.clip(start + rng.uniform(-0.4, 0.4, 7), model.limits.lower, model.limits.upper)
            await move_joints(driver, goal, duration=0.8)
            measured = driver.arm.joint_state().positions
            in_world = await engine.run(operations.tool_pose)
            predicted = model.tool_pose(measured)
            assert np.linalg.norm(in_world[:3, 3] - predicted[:3, 3]) < 1e-4
            assert np.linalg.norm(rotation_error(in_world[:3, :3], predicted[:3, :3])) < 1e-4
            # and the arm got where it was sent
            assert np.max(np.abs(measured - goal)) < 0.01
    finally:
        await driver.close()
