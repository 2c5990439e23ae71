"""Calibration on a connected robot (feedd.drivers.calibration_rig): the Franka plugin's arm against
franky-sim moves through taught poses while a camera renders the calibration scene's ball at the
joint angles the arm reports; the fit is compared with the scene's true camera pose."""

from __future__ import annotations

import json
from collections.abc import AsyncIterator
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from feedd.cli import main
from feedd.drivers.calibration_rig import calibrate
from feedd.drivers.protocol import Arm, Clock, Driver, DriverOptions, Frame, Health, HealthReport, Intrinsics
from feedd.vision.calibration import CalibrationError, Mount, pose_error
from tests.test_drivers_composite import _arm_is_free, _settings, cameras, franky_sim_host  # noqa: F401

pytestmark = pytest.mark.sim


class SceneCamera:
    """The calibration scene's table camera, rendered on demand at the real arm's joint angles."""

    def __init__(self, scene: object, arm: Arm, clock: Clock) -> None:
        from sim.calibration_scene import SCENE_SPEC, CalibrationScene

        assert isinstance(scene, CalibrationScene)
        self._scene, self._arm, self._clock = scene, arm, clock
        self._intrinsics = SCENE_SPEC.intrinsics
        self._sequence = 0

    @property
    def name(self) -> str:
        return "scene"

    @property
    def intrinsics(self) -> Intrinsics:
        return self._intrinsics

    def latest(self) -> Frame:
        self._sequence += 1
        self._scene.set_joints(self._arm.joint_state().positions)  # type: ignore[attr-defined]
        frame = self._scene.scene_frame(self._sequence)  # type: ignore[attr-defined]
        return replace(frame, stamp=self._clock.now())

    def set_rate(self, hz: float) -> None:
        pass

    def health(self) -> HealthReport:
        return HealthReport(Health.OK)


@pytest.fixture
async def rig(franky_sim_host: str) -> AsyncIterator[tuple[Driver, object]]:  # noqa: F811
    pytest.importorskip("feedd_franka")
    from feedd_franka.driver import create_driver

    from sim.calibration_scene import CalibrationScene

    franka = await create_driver(DriverOptions(settings={"host": franky_sim_host}))
    scene = CalibrationScene(seed=300)
    camera = SceneCamera(scene, franka.arm, franka.clock)
    driver = Driver(name="franka+scene", arm=franka.arm, cameras={"scene": camera}, clock=franka.clock)
    try:
        yield driver, scene
    finally:
        franka.arm.halt()
        await franka.close()
        scene.close()


async def test_the_ball_calibration_moves_the_arm_and_finds_the_camera(rig: tuple[Driver, object]) -> None:
    from sim.calibration_scene import BALL_IN_TOOL, BALL_RADIUS_M, CalibrationScene

    driver, scene = rig
    assert isinstance(scene, CalibrationScene)
    # Poses in the branch of the arm's start (franky-sim's home): short moves.
    poses = scene.ball_poses(4, near=driver.arm.joint_state().positions)
    run = await calibrate(driver, "ball", "scene", poses, BALL_IN_TOOL, BALL_RADIUS_M)
    assert run.extrinsics.mount is Mount.TABLE and run.extrinsics.poses >= 3 and run.truth_error is None
    error = pose_error(run.extrinsics.pose, scene.scene_camera_pose)
    # franky-sim stops within a few hundredths of a degree of each pose; the arm's measured angles
    # are what both the fit and the rendering use.
    assert error.translation_m < 0.004 and error.rotation_deg < 0.5, error
    assert driver.arm.halted  # the rig leaves the arm halted
    reached = driver.arm.joint_state().positions
    assert np.max(np.abs(reached - poses[-1])) < 0.01


async def test_a_pose_outside_the_limits_moves_nothing_and_halts(rig: tuple[Driver, object]) -> None:
    driver, _ = rig
    start = driver.arm.joint_state().positions.copy()
    bad = start.copy()
    bad[3] = 0.5  # the elbow bent backwards: beyond the Panda's joint 4 limit
    with pytest.raises(CalibrationError, match=r"joint 4 of the pose is at 0\.500 rad, outside"):
        await calibrate(driver, "ball", "scene", [bad, start, start])
    assert driver.arm.halted
    assert np.max(np.abs(driver.arm.joint_state().positions - start)) < 1e-3
    with pytest.raises(CalibrationError, match=r"no camera 'spoon' \(it has: scene\)"):
        await calibrate(driver, "hand-eye", "spoon", [start, start, start])


async def test_feedd_calibrate_on_a_composite_moves_through_the_taught_poses_and_says_what_failed(
    franky_sim_host: str,  # noqa: F811
    cameras: dict[str, object],  # noqa: F811
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    """The software cameras show a flat scene, no ball: the arm goes through the poses, the error says
    so, the arm is halted and closed (libfranka takes a new client), nothing is written."""
    import asyncio

    home = [0.0, 0.0, 0.0, -1.57, 0.0, 1.57, 0.785]
    poses = tmp_path / "poses.toml"
    turned = [[*home[:6], home[6] + d] for d in (0.0, 0.15, -0.15)]
    poses.write_text("poses = " + json.dumps(turned) + "\n")
    settings = _settings(franky_sim_host, None)  # no extrinsics yet: the composite starts anyway here
    config = tmp_path / "robot.toml"
    config.write_text(_toml({"driver": {"name": "composite", "settings": settings}}))
    out = tmp_path / "setup.json"
    code = await asyncio.to_thread(
        main, ["calibrate", "ball", "--config", str(config), "--joint-poses", str(poses), "--out", str(out)]
    )
    assert code == 1
    assert (
        "calibration failed (the arm is halted): the ball was found in 0 of 3 poses"
        in capsys.readouterr().err
    )
    assert not out.exists()
    await _arm_is_free(franky_sim_host)


def _toml(data: dict[str, object], prefix: str = "") -> str:
    """Just enough TOML for nested tables of strings, numbers and lists."""
    lines, tables = [], []
    for key, value in data.items():
        if isinstance(value, dict):
            tables.append((key, value))
        else:
            lines.append(f"{key} = {json.dumps(value)}")
    text = (f"[{prefix}]\n" if prefix and lines else "") + "".join(line + "\n" for line in lines)
    for key, value in tables:
        text += _toml(value, f"{prefix}.{key}" if prefix else key)
    return text
