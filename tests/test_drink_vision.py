"""The drink's perception: the mouth under the cup from the forehead/cheek plane with the offset u of
one unoccluded frame (feedd/vision/occluded_mouth.py), and the cup by colour and depth
(feedd/vision/cup.py), on synthetic frames."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from feedd.drivers.protocol import Frame
from feedd.errors import BadInput
from feedd.vision.cup import cup_mask, find_cup, fit_circle, rim_axis
from feedd.vision.face import detect_faces
from feedd.vision.occluded_mouth import OccludedMouth
from feedd.vision.synthetic import Head, Occluder, face_scene, scene_intrinsics
from sim import world


def test_mouth_under_the_cup_comes_from_the_shifted_plane_within_2_cm() -> None:
    mouth = OccludedMouth()
    with pytest.raises(BadInput):
        mouth.estimate(face_scene([Head((0.0, 0.0, 0.6))]).frame)  # u first
    u = mouth.calibrate(face_scene([Head((0.0, 0.0, 0.6))], depth_noise_std=0.001).frame)
    assert 0.0 < u < 0.05, "the mouth stands a little out of the forehead-cheek plane"
    # The cup at the lips (4 cm in front of the mouth, 3.5 cm across) hides it in colour and depth.
    cup = Occluder(radius=0.035, in_front=0.04, colour=(200, 40, 160))
    for moved_to in ((0.0, 0.0, 0.6), (0.03, -0.02, 0.55)):
        scene = face_scene([Head(moved_to, occluder=cup)], depth_noise_std=0.002, stamp=1.0)
        truth = scene.heads[0]
        estimate = mouth.estimate(scene.frame)
        assert estimate is not None
        error = float(np.linalg.norm(estimate.position - truth.mouth_in_base))
        assert error < 0.02, f"mouth {100 * error:.1f} cm off under the cup"
        # the depth at the mouth pixel saw the cup, 4 cm short: the plane, not the depth, gave it
        assert abs(estimate.position[2] - truth.mouth_in_base[2]) < 0.01 or error < 0.02
        assert float(np.dot(estimate.face_normal, [0.0, 0.0, -1.0])) > math.cos(math.radians(30)), (
            "the face normal points back at the camera (the camera's -z here)"
        )
    assert mouth.latest(1.0, max_age=0.5) is not None and mouth.latest(2.0, max_age=0.5) is None


def test_a_lost_face_is_found_again_for_a_while_only() -> None:
    mouth = OccludedMouth()
    mouth.calibrate(face_scene([Head((0.0, 0.0, 0.6))]).frame)
    scene = face_scene([Head((0.0, 0.0, 0.6))], stamp=1.0)
    box = scene.heads[0].face_box
    # The same face, half hidden by the arm: the detector loses it, its patches find it again.
    hidden = _arm_over(scene.frame, (box.x, box.y, box.width, box.height), nearer_m=0.12)
    found = mouth.estimate(_restamped(hidden, 2.0))
    assert found is not None and not found.detected
    assert mouth.estimate(_restamped(hidden, 200.0)) is None, "a face seen long ago finds nothing"


def _restamped(frame: Frame, stamp: float) -> Frame:
    return Frame(frame.rgb, frame.depth, stamp, frame.intrinsics, frame.camera_pose, frame.sequence + 1)


def _table_frame(cup_xy: tuple[float, float] | None) -> Frame:
    """A synthetic top view: a grey table 0.7 m below the camera and, maybe, a magenta cup 10 cm tall
    (its top a 7.6 cm disc 0.6 m away) with pale-blue water in it."""
    intr = scene_intrinsics(320, 240)
    depth = np.full((240, 320), 0.7, np.float32)
    rgb = np.full((240, 320, 3), 235, np.uint8)
    pose = world.look_at_pose(np.array([0.0, 0.0, 0.7]), np.array([0.0, 0.001, 0.0]))
    if cup_xy is not None:
        u = np.arange(320)[None, :]
        v = np.arange(240)[:, None]
        # points of the cup's rim plane (0.6 m from the camera) inside radius 3.8 cm of the axis
        x = (u - intr.cx) * 0.6 / intr.fx
        y = (v - intr.cy) * 0.6 / intr.fy
        ax, ay = cup_xy[0], -cup_xy[1]  # optical x right = base x; optical y down = base -y here
        r = np.hypot(x - ax, y - ay)
        rim = r < 0.038
        rgb[rim] = (215, 40, 165)
        rgb[r < 0.02] = (140, 205, 240)  # the water
        depth[rim] = 0.6
    return Frame(rgb, depth, 1.0, intr, pose, 1)


def test_the_cup_is_found_by_colour_and_its_rim_centre_from_depth() -> None:
    frame = _table_frame((0.05, 0.02))
    mask = cup_mask(frame.rgb)
    assert mask.dtype == np.uint8 and int(np.count_nonzero(mask)) > 500, "closed over the water"
    sighting = find_cup(frame)
    assert sighting is not None
    expected = frame.camera_pose[:3, :3] @ np.array([0.05, -0.02, 0.6]) + frame.camera_pose[:3, 3]
    assert np.linalg.norm(sighting.axis_top[:2] - expected[:2]) < 0.005
    assert sighting.axis_top[2] == pytest.approx(0.1, abs=0.005)
    assert find_cup(_table_frame(None)) is None, "no cup in view: nothing found"
    with pytest.raises(BadInput):
        find_cup(Frame(frame.rgb, None, 1.0, frame.intrinsics, frame.camera_pose, 2))


def test_the_rim_axis_is_the_fitted_circle_not_the_mean_of_a_band_seen_from_one_side() -> None:
    """A camera looking down at a slant sees the near wall's outside densely and the far wall's inside
    sparsely: the band's mean sits toward the camera, the circle's centre on the axis."""
    rng = np.random.default_rng(5)
    centre, outer, inner = np.array([0.24, -0.44]), 0.038, 0.035
    near = rng.uniform(-0.5 * np.pi, 0.5 * np.pi, 400)  # the camera on the +x side
    far = rng.uniform(0.6 * np.pi, 1.4 * np.pi, 60)
    band = np.vstack(
        [
            centre + outer * np.column_stack([np.cos(near), np.sin(near)]),
            centre + inner * np.column_stack([np.cos(far), np.sin(far)]),
        ]
    ) + rng.normal(scale=0.0007, size=(460, 2))
    assert np.linalg.norm(band.mean(axis=0) - centre) > 0.015, "the bias this is about"
    fitted = fit_circle(band)
    assert fitted is not None and fitted[1] == pytest.approx(0.037, abs=0.002)
    assert np.linalg.norm(rim_axis(band, (0.015, 0.08)) - centre) < 0.002
    line = np.column_stack([np.linspace(0.0, 0.1, 20), np.zeros(20)])
    assert fit_circle(line) is None and fit_circle(band[:2]) is None, "no circle through a line or 2 points"
    assert np.linalg.norm(rim_axis(line, (0.015, 0.08)) - line.mean(axis=0)) < 1e-12, "falls back to the mean"


def _arm_over(scene_frame: Frame, box: tuple[int, int, int, int], nearer_m: float) -> Frame:
    """The robot's forearm across the image-left and top of the face (as the scene camera sees it on the
    way to the lips, sim seed 3): grey in colour, ``nearer_m`` in front of the face in depth."""
    assert scene_frame.depth is not None
    x, y, w, h = box
    rgb, depth = scene_frame.rgb.copy(), scene_frame.depth.copy()
    arm = np.zeros(depth.shape, np.uint8)
    corners = np.array([[x - w, y - h], [x + int(0.55 * w), y - h], [x + int(0.45 * w), y + int(0.7 * h)]])
    cv2.fillPoly(arm, [np.vstack([corners, [[x - w, y + int(0.7 * h)]]]).astype(np.int32)], 255)
    rgb[arm > 0] = (200, 200, 205)
    depth[arm > 0] = depth[arm > 0] - nearer_m
    return Frame(rgb, depth, scene_frame.stamp, scene_frame.intrinsics, scene_frame.camera_pose, 5)


def test_a_face_the_arm_half_hides_is_found_again_where_it_moved_not_where_it_was() -> None:
    """The face_lost of sim seeds 3 and 4: the forearm hides an eye, the detector loses the face, and
    the head has drifted since. The face is found again from its still-visible patches, so the mouth
    follows the head; the old box would put it where the face had been."""
    mouth = OccludedMouth()
    calibration = face_scene([Head((0.0, 0.0, 0.6))], depth_noise_std=0.001)
    mouth.calibrate(calibration.frame)
    old = calibration.heads[0].face_box
    cup = Occluder(radius=0.03, in_front=0.04, colour=(200, 40, 160))
    moved = face_scene([Head((0.025, 0.01, 0.6), occluder=cup)], depth_noise_std=0.001, stamp=3.0)
    truth = moved.heads[0]
    box = truth.face_box
    frame = _arm_over(moved.frame, (box.x, box.y, box.width, box.height), nearer_m=0.12)
    assert not detect_faces(frame.rgb), "the arm hides enough of the face that the detector loses it"
    estimate = mouth.estimate(frame)
    assert estimate is not None and not estimate.detected
    assert abs(estimate.face.x - box.x) <= 3 and abs(estimate.face.y - box.y) <= 3, "the box followed"
    error = float(np.linalg.norm(estimate.position - truth.mouth_in_base))
    stale = float(np.linalg.norm(calibration.heads[0].mouth_in_base - truth.mouth_in_base))
    # (the synthetic head is curved: a one-sided triple's u moves a little as the head moves across)
    assert error < 0.015 and error < stale / 2, f"mouth {100 * error:.1f} cm off (old box: {100 * stale:.1f})"
    assert abs(estimate.face.x - old.x) > 10


def test_a_face_hidden_whole_is_not_found_again_from_an_old_box() -> None:
    mouth = OccludedMouth()
    calibration = face_scene([Head((0.0, 0.0, 0.6))])
    mouth.calibrate(calibration.frame)
    box = calibration.heads[0].face_box
    hidden = calibration.frame.rgb.copy()
    hidden[box.y - 20 : box.y + box.height + 20, box.x - 20 : box.x + box.width + 20] = (200, 200, 205)
    frame = Frame(hidden, calibration.frame.depth, 1.0, calibration.frame.intrinsics, np.eye(4), 2)
    assert mouth.estimate(frame) is None, "no visible patch: no face, no estimate (the approach holds)"
