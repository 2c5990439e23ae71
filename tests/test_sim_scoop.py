"""The recorded scoop demonstration: its file format, and that replaying it in the sim scoops rice."""

from __future__ import annotations

import asyncio
import json

import numpy as np
import pytest

from feedd.drivers.protocol import DriverOptions
from feedd.motion.rotations import pose_matrix
from feedd.motion.scoop import DEFAULT_DEMO_PATH, DEMO_FRAME, load_scoop_demo, parse_scoop_demo
from sim import operations
from sim.driver import create_driver, sim_handle
from sim.food import SPOON_REACH_LOWER, SPOON_REACH_UPPER, THAW_DISTANCE, distance_to_box
from sim.record_scoop_demo import CAMERAS_OFF, bowl_scoop_point
from sim.scoop_demo import KEYFRAMES, keyframe_pose, move_to_pose, replay_demo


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


def test_distance_to_a_box_in_its_frame_is_zero_inside_and_euclidean_outside() -> None:
    pose = pose_matrix(np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.0, np.sin(np.pi / 4), np.cos(np.pi / 4)]))
    lower, upper = np.array([-0.1, -0.1, -0.1]), np.array([0.1, 0.2, 0.1])
    # The box's +y (0.2 long) lies along the world's -x after the 90 degree turn about z.
    points = np.array([[1.0, 0.0, 0.0], [0.75, 0.0, 0.0], [0.8, 0.0, 0.0], [1.0, 0.0, 0.4]])
    assert np.allclose(distance_to_box(points, pose, lower, upper), [0.0, 0.05, 0.0, 0.3])


@pytest.mark.sim
async def test_grains_freeze_at_rest_and_far_from_the_spoon_and_thaw_when_it_leaves() -> None:
    settings = {**CAMERAS_OFF, "food": "rice", "freeze_far_grains": True}
    driver = await create_driver(DriverOptions(seed=3, settings=settings))
    try:
        engine = sim_handle(driver).engine
        await driver.arm.enable()
        await driver.clock.advance(1.0)
        _, masses, frozen = await engine.run(operations.grain_freeze)
        assert frozen.all() and np.all(masses == 0.0), "a still pile with the spoon away is frozen"
        # Scoop at double the default speed while watching the grains round the spoon.
        scoop = asyncio.create_task(
            replay_demo(driver, load_scoop_demo(), await bowl_scoop_point(engine), slowdown=2.5)
        )
        closest_frozen, thawed_near, most_frozen = np.inf, 0, 0
        while not scoop.done():
            positions, masses, frozen = await engine.run(operations.grain_freeze)
            spoon = await engine.run(operations.spoon_pose)
            distance = distance_to_box(positions, spoon, SPOON_REACH_LOWER, SPOON_REACH_UPPER)
            assert np.all(masses[frozen] == 0.0) and np.all(masses[~frozen] > 0.0)
            if frozen.any():
                closest_frozen = min(closest_frozen, float(distance[frozen].min()))
            thawed_near = max(thawed_near, int(np.count_nonzero(~frozen & (distance < THAW_DISTANCE))))
            if thawed_near:
                most_frozen = max(most_frozen, int(frozen.sum()))
            await asyncio.sleep(0.05)
        await scoop
        assert thawed_near >= 10, "the spoon went into thawed food"
        assert most_frozen > len(frozen) / 2, "with the spoon in the food, most of the pile stood frozen"
        # A frozen grain is at least a grain's width from the spoon, less the spoon's travel in a check.
        assert closest_frozen > 0.004, f"a frozen grain {closest_frozen * 1000:.1f} mm from the spoon"
        assert driver.truth is not None and driver.truth.grams_on_spoon() > 1.0
        # Up and away from the bowl: every grain thaws (to settle), then freezes again once still.
        away = (await engine.run(operations.tool_pose)).copy()
        away[2, 3] += 0.2
        leaving = asyncio.create_task(move_to_pose(driver, away, duration=1.0))
        counts: list[int] = []
        while not leaving.done():
            counts.append(int((await engine.run(operations.grain_freeze))[2].sum()))
        await leaving
        assert 0 in counts, f"the pile did not thaw when the spoon left: {counts}"
        end = driver.clock.now() + 3.0
        while driver.clock.now() < end:
            await driver.clock.advance(0.1)
        _, masses, frozen = await engine.run(operations.grain_freeze)
        assert frozen.sum() > 0.9 * len(frozen) and np.all(masses[frozen] == 0.0), "the pile froze again"
    finally:
        await driver.close()


@pytest.mark.sim
async def test_a_scoop_with_every_grain_simulated_freezes_nothing() -> None:
    """``freeze_far_grains = false``, the default: the reference the freeze is measured against."""
    driver = await create_driver(DriverOptions(seed=0, settings={**CAMERAS_OFF, "food": "peanuts"}))
    try:
        engine = sim_handle(driver).engine
        await driver.arm.enable()
        await replay_demo(driver, load_scoop_demo(), await bowl_scoop_point(engine), slowdown=2.0)
        _, _, frozen = await engine.run(operations.grain_freeze)
        assert not frozen.any()
        assert driver.truth is not None and driver.truth.grams_on_spoon() > 0.0
    finally:
        await driver.close()
