"""The recorded scoop demonstration: its file format, and that replaying it in the sim scoops rice."""

from __future__ import annotations

import json

import numpy as np
import pytest

from feedd.drivers.protocol import DriverOptions
from feedd.motion.rotations import pose_matrix
from feedd.motion.scoop import DEFAULT_DEMO_PATH, DEMO_FRAME, load_scoop_demo, parse_scoop_demo
from sim import operations
from sim.driver import create_driver, sim_handle
from sim.record_scoop_demo import CAMERAS_OFF, bowl_scoop_point
from sim.scoop_demo import KEYFRAMES, keyframe_pose, replay_demo


def test_demo_file_has_the_agreed_format() -> None:
    data = json.loads(DEFAULT_DEMO_PATH.read_text())
    assert set(data) == {"rate_hz", "frame", "samples"}
    assert data["rate_hz"] == 50
    assert data["frame"] == DEMO_FRAME
    times = np.array([s["t"] for s in data["samples"]])
    assert times[0] == 0.0
    assert np.allclose(np.diff(times), 1 / 50, atol=1e-6)
    for sample in data["samples"]:
        assert len(sample["position"]) == 3
        assert abs(np.linalg.norm(sample["quaternion"]) - 1.0) < 1e-4


def test_demo_starts_above_dips_below_the_surface_and_ends_level_above_it() -> None:
    demo = load_scoop_demo()
    heights = demo.positions[:, 2]
    assert heights[0] > 0.03 and heights[-1] > 0.05
    assert heights.min() < 0.0, "the spoon must go into the food"
    end = pose_matrix(demo.positions[-1], demo.quaternions[-1])
    assert end[2, 2] > np.cos(np.radians(2)), "the spoon must come out level"
    tipped = [pose_matrix(p, q)[2, 0] for p, q in zip(demo.positions, demo.quaternions, strict=True)]
    assert min(tipped) < -np.sin(np.radians(20)), "the spoon's tip must go down into the food"


def test_demo_round_trips_through_its_text() -> None:
    demo = load_scoop_demo()
    again = parse_scoop_demo(json.loads(demo.to_text()))
    assert np.allclose(again.positions, demo.positions) and np.allclose(again.times, demo.times)
    mid = demo.duration / 2
    for a, b in zip(again.pose_at(mid), demo.pose_at(mid), strict=True):
        assert np.allclose(a, b, atol=1e-6)


def test_keyframes_interpolate_smoothly_between_their_poses() -> None:
    first, second = KEYFRAMES[0], KEYFRAMES[1]
    assert np.allclose(keyframe_pose(KEYFRAMES, first.t)[2, 3], first.up)
    halfway = keyframe_pose(KEYFRAMES, (first.t + second.t) / 2)[2, 3]
    assert min(first.up, second.up) < halfway < max(first.up, second.up)


@pytest.mark.sim
async def test_replaying_the_demo_at_a_fifth_of_its_speed_scoops_a_few_grams_of_rice() -> None:
    driver = await create_driver(DriverOptions(seed=0, settings={**CAMERAS_OFF, "food": "rice"}))
    try:
        engine = sim_handle(driver).engine
        assert driver.truth is not None
        await driver.arm.enable()
        bowl_before = await engine.run(operations.grams_in_bowl)
        assert driver.truth.grams_on_spoon() == 0.0
        scoop_point = await bowl_scoop_point(engine)
        await replay_demo(driver, load_scoop_demo(), scoop_point, slowdown=5.0)
        grams = driver.truth.grams_on_spoon()
        assert grams >= 2.0, f"scooped only {grams:.2f} g"
        bowl_after = await engine.run(operations.grams_in_bowl)
        assert bowl_after <= bowl_before - grams + 1e-9, "what is on the spoon came out of the bowl"
        tool = await engine.run(operations.tool_pose)
        assert tool[2, 2] > np.cos(np.radians(3)), "the spoon comes out level"
        assert driver.truth.grams_eaten() == 0.0
    finally:
        await driver.close()
