"""Dashboard drawings: new arrays, inputs untouched, marks where the perception saw things."""

from __future__ import annotations

import numpy as np

from feedd.vision.mouth_finder import MouthFinder
from feedd.vision.overlay import AMBER, GREEN, draw_mouth_overlay, draw_spoon_overlay
from feedd.vision.spoon import calibrate_spoon, check_spoon
from feedd.vision.synthetic import Head, Occluder, face_scene, spoon_image


def colour_near(image: np.ndarray, colour: tuple[int, int, int], region: tuple[slice, slice]) -> int:
    """How many pixels in ``region`` have (nearly) ``colour``."""
    patch = image[region].astype(int)
    return int(np.sum(np.all(np.abs(patch - np.array(colour)) <= 10, axis=-1)))


def test_mouth_overlay_marks_the_face_and_mouth_in_a_new_array():
    frame = face_scene([Head((0.0, 0.0, 0.6))]).frame
    estimate = MouthFinder().update(frame)
    assert estimate is not None
    before = frame.rgb.copy()
    drawn = draw_mouth_overlay(frame.rgb, estimate, age=0.1)
    assert np.array_equal(frame.rgb, before)
    assert drawn is not frame.rgb and drawn.shape == frame.rgb.shape and drawn.dtype == np.uint8
    face = estimate.face
    # The box's left edge and the mouth marker are drawn in the "measured" colour.
    left_edge = (slice(face.y + 5, face.y + face.height - 5), slice(face.x - 1, face.x + 2))
    assert colour_near(drawn, GREEN, left_edge) > face.height // 2
    u, v = (round(c) for c in estimate.pixel)
    assert colour_near(drawn, GREEN, (slice(v - 3, v + 4), slice(u - 3, u + 4))) > 0
    # Away from the face the frame is unchanged.
    assert np.array_equal(drawn[-30:, :30], frame.rgb[-30:, :30])


def test_mouth_overlay_shows_an_occluded_mouth_as_inferred():
    finder = MouthFinder(mouth_offset=0.0)
    frame = face_scene([Head((0.0, 0.0, 0.6), occluder=Occluder())]).frame
    estimate = finder.update(frame)
    assert estimate is not None and estimate.method.value == "plane"
    drawn = draw_mouth_overlay(frame.rgb, estimate)
    face = estimate.face
    box = (slice(face.y - 1, face.y + face.height + 2), slice(face.x - 1, face.x + face.width + 2))
    assert colour_near(drawn, AMBER, box) > face.height
    assert colour_near(drawn, GREEN, box) == 0


def test_mouth_overlay_without_an_estimate_says_so():
    rgb = np.full((240, 320, 3), 100, np.uint8)
    drawn = draw_mouth_overlay(rgb, None)
    assert not np.array_equal(drawn, rgb)
    assert np.array_equal(rgb, np.full((240, 320, 3), 100, np.uint8))


def test_spoon_overlay_paints_food_and_the_gauge():
    cal = calibrate_spoon(spoon_image(seed=1).rgb)
    image = spoon_image(seed=1, rice=300, peanuts=60)
    before = image.rgb.copy()
    check = check_spoon(cal, image.rgb)
    drawn = draw_spoon_overlay(image.rgb, cal, check)
    assert np.array_equal(image.rgb, before)
    changed = np.any(drawn != image.rgb, axis=-1)
    # Food pixels are tinted; bare spoon pixels well inside the mask are not.
    assert changed[image.food_mask & cal.mask].mean() > 0.9
    inner = cal.mask & ~image.food_mask
    inner[:40] = False  # the label sits at the top
    inner[:, -40:] = False  # the gauge sits at the right
    assert changed[inner].mean() < 0.2
    # Without a check only the mask outline and food are drawn: no gauge at the right edge.
    plain = draw_spoon_overlay(image.rgb, cal)
    assert np.array_equal(plain[60:-60, -12:], image.rgb[60:-60, -12:])
    assert not np.array_equal(drawn[60:-60, -12:], image.rgb[60:-60, -12:])
