"""Perception on frames rendered by the real sim: the spoon check on the spoon camera, the mouth finder on
the scene camera, each against the sim's ground truth."""

from __future__ import annotations

import numpy as np
import pytest

from feedd.config import load_config
from feedd.drivers.protocol import Driver, DriverOptions, Frame
from feedd.motion.delivery import DeliveryGeometry, pose_in_front
from feedd.motion.rotations import pose_matrix
from feedd.vision.mouth import MouthFinder
from feedd.vision.spoon import (
    OPENCV_HUE_RANGE,
    SpoonCalibrationParams,
    calibrate_spoon,
    check_spoon,
    spoon_correlation,
)
from sim.driver import create_driver
from sim.spoon_dataset import CollectionPlan, SpoonCollector, SpoonPoses, collector_settings

pytestmark = pytest.mark.sim

SCENE_PERIOD = 0.2  # s: the scene camera's default 5 Hz, so every advance ends on a fresh frame
MOUTH_TOLERANCE = 0.03  # m, the feeding paper's tracking figure


def _poses() -> SpoonPoses:
    config = load_config(environ={})
    p = config.poses
    distance = config.meal.distance_to_mouth_m
    position, quaternion = pose_in_front(
        p.delivery_fallback, distance, DeliveryGeometry(distance_to_mouth=distance)
    )
    return SpoonPoses(
        calibration=pose_matrix(np.array(p.spoon_calibration), np.array(p.spoon_calibration_quaternion)),
        above_bowl=pose_matrix(np.array(p.above_bowl), np.array(p.above_bowl_quaternion)),
        mouth=pose_matrix(position, quaternion),
        scoop_centre=np.array(p.bowl_scoop_center),
        scoop_rectangle=p.scoop_rectangle_m,
        scoop_yaw=p.scoop_rectangle_yaw_rad,
    )


async def test_the_spoon_check_calibrates_on_the_sim_spoon_and_sees_grains_lower_the_correlation() -> None:
    driver = await create_driver(DriverOptions(realtime=False, seed=2, settings=collector_settings("rice")))
    try:
        # No jitter: the check poses exactly as taught, so only the grains differ between images.
        plan = CollectionPlan(jitter_m=0.0, jitter_rad=0.0)
        collector = SpoonCollector(driver, _poses(), plan, seed=2)
        await driver.arm.enable()
        empty_at_calibration = await collector.calibration_image()

        calibrate_spoon(empty_at_calibration)  # the controller's default parameters find the spoon too
        cal = calibrate_spoon(empty_at_calibration, SpoonCalibrationParams(hist_bins=30))
        assert 0.03 < cal.area_fraction < 0.3, "the mask should be the spoon, not a speck or the table"
        spoon_hue = (np.argmax(cal.histogram) + 0.5) * OPENCV_HUE_RANGE / cal.bins
        assert 100 < spoon_hue < 125, f"the masked pixels should be the blue spoon, hue {spoon_hue:.0f}"

        empty = await collector.empty("above_bowl")
        some = await collector.placed(12)
        heaped = await collector.placed(36)
        assert empty.grams == 0.0 and 0.0 < some.grams < heaped.grams

        correlations = [spoon_correlation(cal, s.rgb) for s in (empty, some, heaped)]
        assert correlations[0] > 0.995, "the empty spoon above the bowl looks like the calibration"
        assert correlations[0] > correlations[1] > correlations[2]
        assert correlations[2] < correlations[0] - 0.03, f"a heaped spoon barely shows: {correlations}"
        check = check_spoon(cal, heaped.rgb)
        assert (
            check.fill_ratio > check_spoon(cal, some.rgb).fill_ratio > check_spoon(cal, empty.rgb).fill_ratio
        )
        print(
            f"\nrice on the spoon: {empty.grams:.2f} g corr {correlations[0]:.4f}, {some.grams:.2f} g "
            f"corr {correlations[1]:.4f}, {heaped.grams:.2f} g corr {correlations[2]:.4f}"
        )
    finally:
        await driver.close()


async def _scene_frame(driver: Driver) -> Frame:
    await driver.clock.advance(SCENE_PERIOD)
    frame = driver.cameras["scene"].latest()
    assert frame is not None and driver.truth is not None
    # The frame was rendered at the end of the advance, when the truth was read: one instant.
    assert frame.stamp == pytest.approx(driver.clock.now())
    return frame


def _scene_driver_options(head_motion: str) -> DriverOptions:
    return DriverOptions(
        realtime=False, seed=5, settings={"head_motion": head_motion, "spoon_camera": {"rate_hz": 0.0}}
    )


async def test_the_mouth_finder_finds_the_rendered_mouth_at_the_nominal_head_pose() -> None:
    driver = await create_driver(_scene_driver_options("still"))
    try:
        assert driver.truth is not None
        finder = MouthFinder()
        errors = []
        for _ in range(3):
            frame = await _scene_frame(driver)
            estimate = finder.update(frame)
            assert estimate is not None, "no face found in the scene camera's frame"
            errors.append(float(np.linalg.norm(estimate.measured_position - driver.truth.mouth_position())))
        print(f"\nnominal head: mouth error {', '.join(f'{100 * e:.1f}' for e in errors)} cm")
        assert max(errors) < MOUTH_TOLERANCE
    finally:
        await driver.close()


@pytest.mark.parametrize("head_motion", ["drift", "look_around"])
async def test_the_mouth_finder_follows_the_rendered_mouth_as_the_head_moves(head_motion: str) -> None:
    driver = await create_driver(_scene_driver_options(head_motion))
    try:
        assert driver.truth is not None
        finder = MouthFinder()
        start = driver.truth.mouth_position()
        measured, smoothed, found = [], [], 0
        for _ in range(round(3.0 / SCENE_PERIOD)):
            frame = await _scene_frame(driver)
            estimate = finder.update(frame)
            if estimate is None:
                continue
            found += 1
            truth = driver.truth.mouth_position()
            measured.append(float(np.linalg.norm(estimate.measured_position - truth)))
            smoothed.append(float(np.linalg.norm(estimate.position - truth)))
        moved = float(np.linalg.norm(driver.truth.mouth_position() - start))
        print(
            f"\n{head_motion}: mouth moved {100 * moved:.1f} cm in 3 s; face in {found}/15 frames; error "
            f"measured max {100 * max(measured):.1f} cm, smoothed max {100 * max(smoothed):.1f} cm, "
            f"last {100 * measured[-1]:.1f} / {100 * smoothed[-1]:.1f} cm"
        )
        assert moved > 0.005, "the head should have moved the mouth"
        assert found >= 12, f"the face was found in only {found} of 15 frames"
        assert max(measured) < MOUTH_TOLERANCE
        assert smoothed[-1] < MOUTH_TOLERANCE
    finally:
        await driver.close()
