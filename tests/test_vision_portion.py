"""Portion control (the portion-control paper) on synthetic frames: the 2D food area on spoon images
with food drawn grain by grain, the 3D food volume on depth frames ray-cast from shapes of known
volume, the monotone calibrations, the mode choice, the fallback and the stop."""

from __future__ import annotations

import math
from itertools import pairwise

import numpy as np
import pytest

from feedd.errors import BadInput
from feedd.vision.portion import (
    Cylinder,
    HsvBounds,
    ModeChoice,
    PortionEstimator,
    PortionMode,
    SpoonRange,
    VolumeMethod,
    VolumeParams,
    calibration_from_knots,
    check_target,
    choose_mode,
    crop_cylinder,
    cylinder_in_camera,
    empty_spoon_cloud,
    fit_monotone,
    food_area,
    food_is_heaped,
    food_volume,
    portion_reached,
    scoop_speed,
    spoon_head_mask,
    visible_tool_area,
)
from feedd.vision.portion.synthetic import (
    BOWL_DEPTH,
    SpoonView,
    bowl_capacity_cm3,
    bowl_spoon,
    camera_intrinsics,
    cap_volume_cm3,
    flat_spoon,
    level_fill_volume_cm3,
    overhead_view,
    render_depth,
    with_box,
    with_cap,
    with_level_fill,
)
from feedd.vision.synthetic import spoon_image
from sim.spoon import SPOON_CAMERA_EYE, spoon_camera_rotation

RICE_GRAIN_GRAMS = 0.13  # sim/food.py's rice grain
RICE_STEPS = (0, 5, 10, 20, 40, 80, 160)
SPOON_CAMERA = SpoonView(SPOON_CAMERA_EYE, spoon_camera_rotation())
SIM_CAMERA = camera_intrinsics(160, 120)  # the sim's spoon camera resolution and field of view


def spoon_cylinder(view: SpoonView) -> Cylinder:
    # Around the bowl's centre, from 1 cm below its floor to 2 cm above: the table is far outside.
    return cylinder_in_camera((0.0, 0.0, 0.005), (0.0, 0.0, 1.0), 0.024, 0.03, view.camera_in_tool)


# --- 2D ------------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def head():
    return spoon_head_mask(spoon_image(seed=3).rgb)


def test_head_mask_holds_the_empty_spoon_and_a_margin(head):
    empty = spoon_image(seed=3)
    assert head.tool_area_px == int(empty.spoon_mask.sum())
    # The static mask covers the spoon and a little more (a small slip stays inside).
    assert np.all(head.mask_u8[empty.spoon_mask] == 255)
    assert (head.mask_u8 > 0).sum() > empty.spoon_mask.sum()


def test_food_area_is_the_covered_tool_and_grows_with_the_food(head):
    areas = []
    for rice in RICE_STEPS:
        image = spoon_image(rice=rice, seed=3)
        truth = int((image.food_mask & image.spoon_mask).sum())
        area = food_area(image.rgb, head)
        assert area == pytest.approx(truth, rel=0.02, abs=2)
        areas.append(area)
    assert areas[0] == 0
    assert all(a < b for a, b in pairwise(areas))


def test_food_in_the_middle_of_the_head_counts(head):
    # Peanuts lie inside the bowl, making holes in the tool region: an outer contour alone misses them.
    image = spoon_image(peanuts=6, seed=5)
    truth = int((image.food_mask & image.spoon_mask).sum())
    assert food_area(image.rgb, head) == pytest.approx(truth, rel=0.02)


def test_a_small_slip_of_the_spoon_stays_inside_the_static_mask(head):
    shifted = np.roll(spoon_image(seed=3).rgb, (2, -2), axis=(0, 1))
    assert food_area(shifted, head) < 0.01 * head.tool_area_px


def test_hsv_bounds_wrap_through_zero_for_a_red_tool():
    red = spoon_image(seed=1, spoon_rgb=(200, 30, 45))  # hue about 176 of 179
    head = spoon_head_mask(red.rgb, HsvBounds(h_low=170, h_high=10))
    assert head.tool_area_px == int(red.spoon_mask.sum())
    assert visible_tool_area(red.rgb, head) == head.tool_area_px


def test_head_mask_refuses_a_frame_without_the_tool():
    with pytest.raises(BadInput) as info:
        spoon_head_mask(np.full((120, 160, 3), 245, np.uint8))
    assert info.value.code == "no_spoon_head"


def test_a_frame_of_another_size_or_type_is_refused(head):
    with pytest.raises(BadInput) as info:
        food_area(np.zeros((120, 160, 3), np.uint8), head)
    assert info.value.code == "bad_image"
    with pytest.raises(BadInput):
        food_area(np.zeros((240, 320), np.uint8), head)


# --- 3D ------------------------------------------------------------------------------------------------


def test_crop_cylinder_is_eq_6():
    cylinder = Cylinder((0.0, 0.0, 0.1), (0.0, 0.0, 1.0), radius=0.02, height=0.01)
    cloud = np.array(
        [
            [0.0, 0.0, 0.1],  # the centre
            [0.019, 0.0, 0.104],  # inside, near the side and the top
            [0.015, 0.015, 0.1],  # 2.1 cm from the axis
            [0.0, 0.0, 0.106],  # above the top
            [0.0, -0.01, 0.0951],  # just inside the bottom
        ]
    )
    kept = crop_cylinder(cloud, cylinder)
    assert kept.shape[0] == 3
    # In the cylinder's frame: the centre is the origin, h along the axis.
    assert np.allclose(kept[0], 0.0) and kept[1, 2] == pytest.approx(0.004)


@pytest.fixture(scope="module")
def flat_empty():
    views = {"overhead": overhead_view(), "spoon_camera": SPOON_CAMERA}
    return {
        name: empty_spoon_cloud(render_depth(flat_spoon, view, SIM_CAMERA), SIM_CAMERA, spoon_cylinder(view))
        for name, view in views.items()
    }


@pytest.mark.parametrize("view_name", ["overhead", "spoon_camera"])
def test_a_spherical_cap_is_measured_within_two_percent(flat_empty, view_name):
    view = overhead_view() if view_name == "overhead" else SPOON_CAMERA
    empty = flat_empty[view_name]
    assert food_volume(render_depth(flat_spoon, view, SIM_CAMERA), empty) < 0.005
    depth = render_depth(with_cap(flat_spoon, radius=0.010, height=0.006), view, SIM_CAMERA)
    assert food_volume(depth, empty) == pytest.approx(cap_volume_cm3(0.010, 0.006), rel=0.02)


def test_a_box_is_its_volume_plus_the_wedge_over_its_shadow():
    # Seen from above at 9 cm, the box's top edge hides a thin strip of spoon beyond each wall; the
    # mesh bridges it linearly, adding half the strip's area times the height.
    length, width, height, distance = 0.016, 0.012, 0.005, 0.09
    view = overhead_view(distance)
    empty = empty_spoon_cloud(render_depth(flat_spoon, view, SIM_CAMERA), SIM_CAMERA, spoon_cylinder(view))
    depth = render_depth(with_box(flat_spoon, length, width, height), view, SIM_CAMERA)
    grow = distance / (distance - height)  # the top's outline cast onto the spoon from the eye
    shadow_m2 = length * width * (grow**2 - 1.0)
    expected_cm3 = (length * width * height + 0.5 * height * shadow_m2) * 1e6
    assert food_volume(depth, empty) == pytest.approx(expected_cm3, rel=0.05)


def test_food_below_the_bowl_rim_is_measured_where_a_convex_hull_sees_nothing():
    cylinder = spoon_cylinder(SPOON_CAMERA)
    empty_depth = render_depth(bowl_spoon, SPOON_CAMERA, SIM_CAMERA)
    height_field = empty_spoon_cloud(empty_depth, SIM_CAMERA, cylinder)
    hull = empty_spoon_cloud(empty_depth, SIM_CAMERA, cylinder, VolumeParams(method=VolumeMethod.CONVEX_HULL))
    volumes = []
    for fraction in (0.25, 0.5, 0.75):
        depth = render_depth(with_level_fill(bowl_spoon, fraction * BOWL_DEPTH), SPOON_CAMERA, SIM_CAMERA)
        volume = food_volume(depth, height_field)
        assert volume == pytest.approx(level_fill_volume_cm3(fraction * BOWL_DEPTH), rel=0.02)
        volumes.append(volume)
        # The bowl's convex hull already holds the cavity up to the rim: food below it adds nothing.
        assert food_volume(depth, hull) < 0.05 * volume
    assert volumes[0] < volumes[1] < volumes[2] < bowl_capacity_cm3()


def test_empty_spoon_cloud_refuses_a_depth_frame_without_the_spoon():
    with pytest.raises(BadInput) as info:
        empty_spoon_cloud(np.zeros((120, 160), np.float32), SIM_CAMERA, spoon_cylinder(SPOON_CAMERA))
    assert info.value.code == "no_spoon_depth"


# --- calibration ---------------------------------------------------------------------------------------


def trials(means: list[float], per_threshold: int = 10, spread: float = 0.05, seed: int = 0):
    """The paper's design: N_e trials at each threshold, each weighed (relative spread ``spread``)."""
    rng = np.random.default_rng(seed)
    thresholds = np.repeat(np.arange(1, len(means) + 1) * 2000.0, per_threshold)
    grams = np.repeat(means, per_threshold) * (1.0 + spread * rng.standard_normal(thresholds.size))
    return thresholds, grams


def test_fit_monotone_follows_the_trials_and_inverts():
    x, grams = trials([1.0, 2.1, 2.9, 4.2, 5.0])
    calibration = fit_monotone(x, grams, unit="px")
    assert calibration.grams(0.0) == 0.0
    assert calibration.grams(6000.0) == pytest.approx(2.9, rel=0.05)
    assert np.all(np.diff(calibration.knots_grams) > 0)
    for target in (0.5, 2.5, 4.9):
        assert calibration.grams(calibration.threshold_for(target)) == pytest.approx(target)
    stored = calibration.as_config()
    restored = calibration_from_knots(stored["x"], stored["grams"], str(stored["unit"]))
    assert restored.grams(6000.0) == calibration.grams(6000.0)


def test_a_drop_within_noise_is_pooled_not_refused():
    x, grams = trials([1.0, 2.0, 1.97, 3.0], spread=0.08, seed=2)
    calibration = fit_monotone(x, grams)
    assert np.all(np.diff(calibration.knots_grams) > 0)
    assert calibration.knots_x.size <= 5


def test_a_calibration_that_is_not_monotone_is_refused_with_the_reason():
    x, grams = trials([1.0, 3.0, 1.8, 4.0])
    with pytest.raises(BadInput) as info:
        fit_monotone(x, grams, unit="px")
    assert info.value.code == "calibration_not_monotone"
    assert "4000 px" in info.value.message and "6000 px" in info.value.message


def test_a_flat_calibration_is_refused_and_so_is_too_little_data():
    x, grams = trials([2.0, 2.0, 2.0], spread=0.0)
    with pytest.raises(BadInput) as info:
        fit_monotone(x, grams)
    assert info.value.code == "calibration_not_monotone"
    with pytest.raises(BadInput) as info:
        fit_monotone([1000.0, 1000.0], [1.0, 1.1])
    assert info.value.code == "calibration_too_few_points"
    with pytest.raises(BadInput) as info:
        calibration_from_knots([0.0, 10.0, 5.0], [0.0, 1.0, 2.0], "cm3")
    assert info.value.code == "calibration_not_monotone"


def test_a_target_outside_what_the_spoon_holds_is_refused_with_its_range():
    with pytest.raises(BadInput) as info:
        check_target(12.0, SpoonRange(0.0, 5.2), "rice")
    assert info.value.code == "target_out_of_range"
    assert "5.20 g" in info.value.message and "rice" in info.value.message
    for bad in (0.0, -1.0, math.nan):
        with pytest.raises(BadInput):
            check_target(bad, SpoonRange(0.0, 5.2))
    assert check_target(4.0, SpoonRange(0.0, 5.2)) == 4.0


# --- mode, fallback, stop --------------------------------------------------------------------------------


def test_choose_mode_follows_the_crossover_and_the_heap():
    assert choose_mode(0.010, heaped=False).mode is PortionMode.VOLUME_3D
    assert choose_mode(0.015, heaped=False).mode is PortionMode.AREA_2D
    assert choose_mode(0.030, heaped=False).mode is PortionMode.AREA_2D
    heaped = choose_mode(0.030, heaped=True)
    assert heaped.mode is PortionMode.VOLUME_3D and "heaped" in heaped.reason
    with pytest.raises(BadInput):
        choose_mode(-0.01, heaped=False)


def test_food_is_heaped_from_its_relief():
    rng = np.random.default_rng(0)
    level = 0.03 + 0.002 * rng.standard_normal(400)
    assert not food_is_heaped(level)
    r = np.linspace(0.0, 1.0, 400)
    mound = 0.03 + 0.04 * (1.0 - r**2)  # the paper's 7 cm peak, scaled to a bowl
    assert food_is_heaped(mound)
    assert not food_is_heaped(np.full(10, np.nan))


@pytest.fixture(scope="module")
def area_calibration(head):
    areas = [food_area(spoon_image(rice=n, seed=3).rgb, head) for n in RICE_STEPS]
    return fit_monotone(areas, [n * RICE_GRAIN_GRAMS for n in RICE_STEPS], unit="px")


def test_missing_depth_falls_back_to_2d_and_says_so(head, area_calibration, flat_empty):
    volume_calibration = fit_monotone([0.0, 1.0, 2.0], [0.0, 0.9, 1.8], unit="cm3")
    estimator = PortionEstimator(head, area_calibration, flat_empty["spoon_camera"], volume_calibration)
    choice = choose_mode(0.010, heaped=False)
    rgb = spoon_image(rice=40, seed=3).rgb
    estimate = estimator.estimate(rgb, None, choice)
    assert estimate.requested is PortionMode.VOLUME_3D and estimate.mode is PortionMode.AREA_2D
    assert "no depth" in estimate.reason and "2D" in estimate.reason
    assert estimate.grams == pytest.approx(40 * RICE_GRAIN_GRAMS, rel=0.05)
    # Depth that does not show the spoon: also 2D, with the reason.
    blind = estimator.estimate(rgb, np.zeros((120, 160), np.float32), choice)
    assert blind.mode is PortionMode.AREA_2D and "points in the spoon cylinder" in blind.reason
    # A spoon without an empty-spoon cloud.
    no_cloud = PortionEstimator(head, area_calibration).estimate(
        rgb, np.zeros((120, 160), np.float32), choice
    )
    assert no_cloud.mode is PortionMode.AREA_2D and "empty-spoon cloud" in no_cloud.reason
    # With depth, 3D measures.
    depth = render_depth(with_cap(flat_spoon, 0.010, 0.006), SPOON_CAMERA, SIM_CAMERA)
    measured = estimator.estimate(rgb, depth, choice)
    assert measured.mode is PortionMode.VOLUME_3D
    assert measured.measure == pytest.approx(cap_volume_cm3(0.010, 0.006), rel=0.02)


def test_the_stop_threshold_refuses_a_bite_the_spoon_cannot_hold(head, area_calibration):
    estimator = PortionEstimator(head, area_calibration)
    with pytest.raises(BadInput) as info:
        estimator.stop_threshold(30.0, PortionMode.AREA_2D, capacity_grams=5.2, food="rice")
    assert info.value.code == "target_out_of_range" and "5.20 g" in info.value.message
    threshold = estimator.stop_threshold(3.0, PortionMode.AREA_2D, capacity_grams=5.2)
    assert area_calibration.grams(threshold) == pytest.approx(3.0)


def test_a_2d_scoop_stops_on_the_tick_the_estimate_reaches_the_target(head, area_calibration):
    estimator = PortionEstimator(head, area_calibration)
    target_grams, cruise = 2.6, 0.015
    threshold = estimator.stop_threshold(target_grams, PortionMode.AREA_2D)
    choice = choose_mode(cruise, heaped=False)
    speeds, true_areas = [], []
    for tick in range(40):  # one camera frame per control tick, food coming onto the spoon
        image = spoon_image(rice=3 * tick, seed=3)
        true_areas.append(int((image.food_mask & image.spoon_mask).sum()))
        estimate = estimator.estimate(image.rgb, None, choice)
        speeds.append(scoop_speed(estimate.measure, threshold, cruise))
        assert (speeds[-1] == 0.0) == portion_reached(estimate, target_grams)
        if speeds[-1] == 0.0:
            break
    stop_tick = len(speeds) - 1
    first_true_tick = next(i for i, a in enumerate(true_areas) if a >= threshold)
    assert speeds[:-1] == [cruise] * stop_tick and speeds[-1] == 0.0
    assert abs(stop_tick - first_true_tick) <= 1


def test_a_3d_scoop_stops_within_one_tick_of_the_target_volume(flat_empty):
    empty = empty_spoon_cloud(
        render_depth(bowl_spoon, SPOON_CAMERA, SIM_CAMERA), SIM_CAMERA, spoon_cylinder(SPOON_CAMERA)
    )
    target_cm3 = 1.2
    levels = np.linspace(0.0, BOWL_DEPTH, 9)[1:]
    stop_tick = None
    for tick, level in enumerate(levels):
        depth = render_depth(with_level_fill(bowl_spoon, level), SPOON_CAMERA, SIM_CAMERA)
        if scoop_speed(food_volume(depth, empty), target_cm3, 0.01) == 0.0:
            stop_tick = tick
            break
    first_true_tick = next(i for i, lv in enumerate(levels) if level_fill_volume_cm3(lv) >= target_cm3)
    assert stop_tick is not None and abs(stop_tick - first_true_tick) <= 1


def test_mode_choice_carries_through_an_estimate(head, area_calibration):
    estimator = PortionEstimator(head, area_calibration)
    estimate = estimator.estimate(
        spoon_image(rice=20, seed=3).rgb, None, ModeChoice(PortionMode.AREA_2D, "fast")
    )
    assert estimate.mode is PortionMode.AREA_2D and estimate.reason == "fast"
