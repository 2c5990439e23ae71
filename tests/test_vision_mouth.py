"""The mouth's depth from the depth image, and from the forehead-cheek plane while something hides it."""

from __future__ import annotations

import numpy as np
import pytest

from feedd.vision.face import FaceBox
from feedd.vision.mouth import (
    MouthMethod,
    face_plane_pixels,
    fit_face_plane,
    measure_mouth,
    mouth_offset,
    mouth_on_plane,
)
from feedd.vision.synthetic import Head, Occluder, face_scene, scene_intrinsics

INTR = scene_intrinsics(640, 480)


def test_plane_through_a_tilted_flat_face_is_recovered():
    # A flat "face" tilted 20 degrees about the vertical axis: z grows with x.
    tilt = np.radians(20.0)
    u = np.broadcast_to(np.arange(640.0), (480, 640))
    ray_x = (u - INTR.cx) / INTR.fx
    # Plane through (0, 0, 0.6) with normal (sin, 0, -cos): points with z = 0.6 + tan(tilt) * x.
    depth = (0.6 / (1.0 - np.tan(tilt) * ray_x)).astype(np.float32)
    plane = fit_face_plane(depth, INTR, FaceBox(250, 170, 140, 140))
    assert plane is not None
    expected = np.array([np.sin(tilt), 0.0, -np.cos(tilt)])
    assert np.dot(plane.normal, expected) > 0.9999
    assert plane.normal[2] < 0  # toward the camera
    # A point 2 cm in front of the plane, toward the camera, has signed distance +2 cm.
    assert plane.signed_distance(plane.forehead + 0.02 * plane.normal) == pytest.approx(0.02)


def test_unoccluded_mouth_is_read_from_depth():
    scene = face_scene([Head((0.03, -0.02, 0.65))])
    truth = scene.heads[0]
    frame = scene.frame
    measurement = measure_mouth(scene.depth, frame.intrinsics, truth.face_box, None)
    assert measurement is not None
    assert measurement.method is MouthMethod.DEPTH
    assert measurement.position_in_camera[2] == pytest.approx(truth.mouth_in_camera[2], abs=0.005)


def calibrated_offset(head: Head) -> float:
    scene = face_scene([head])
    frame, truth = scene.frame, scene.heads[0]
    plane = fit_face_plane(scene.depth, frame.intrinsics, truth.face_box)
    measurement = measure_mouth(scene.depth, frame.intrinsics, truth.face_box, None)
    assert plane is not None and measurement is not None and measurement.method is MouthMethod.DEPTH
    return mouth_offset(plane, measurement.position_in_camera)


@pytest.mark.parametrize(
    ("moved_to", "spoon_in_front"),
    [
        ((0.0, 0.0, 0.6), 0.08),
        ((-0.06, 0.04, 0.5), 0.08),
        ((0.08, -0.03, 0.75), 0.08),
        ((0.02, 0.01, 0.6), 0.02),  # the spoon at its stop, 2 cm before the lips
    ],
    ids=["same place", "nearer, down left", "farther, up right", "spoon at the lips"],
)
def test_occluded_mouth_depth_from_the_plane_within_1_cm(moved_to, spoon_in_front):
    offset = calibrated_offset(Head((0.0, 0.0, 0.6)))
    # The spoon in front of the mouth hides it in colour and in depth.
    occluder = Occluder(radius=0.025, in_front=spoon_in_front)
    scene = face_scene([Head(moved_to, occluder=occluder)], depth_noise_std=0.002)
    frame, truth = scene.frame, scene.heads[0]
    measurement = measure_mouth(scene.depth, frame.intrinsics, truth.face_box, offset)
    assert measurement is not None
    assert measurement.method is MouthMethod.PLANE
    # The depth image at the mouth saw the spoon, short of the mouth.
    assert measurement.measured_depth is not None
    assert measurement.measured_depth < truth.mouth_in_camera[2] - 0.8 * spoon_in_front
    assert abs(measurement.position_in_camera[2] - truth.mouth_in_camera[2]) < 0.01
    assert np.linalg.norm(measurement.position_in_camera - truth.mouth_in_camera) < 0.02


def test_a_hole_in_the_depth_at_the_mouth_falls_back_to_the_plane():
    scene = face_scene([Head((0.0, 0.0, 0.6))])
    frame, truth = scene.frame, scene.heads[0]
    offset = calibrated_offset(Head((0.0, 0.0, 0.6)))
    depth = scene.depth.copy()
    u, v = (round(c) for c in truth.mouth_pixel)
    depth[v - 20 : v + 20, u - 25 : u + 25] = 0.0  # an IR shadow: no reading at all
    measurement = measure_mouth(depth, frame.intrinsics, truth.face_box, offset)
    assert measurement is not None and measurement.method is MouthMethod.PLANE
    assert measurement.measured_depth is None
    assert abs(measurement.position_in_camera[2] - truth.mouth_in_camera[2]) < 0.01


def test_without_a_calibrated_offset_the_raw_plane_stands_in():
    scene = face_scene([Head((0.0, 0.0, 0.6), occluder=Occluder())])
    frame, truth = scene.frame, scene.heads[0]
    measurement = measure_mouth(scene.depth, frame.intrinsics, truth.face_box, None)
    assert measurement is not None and measurement.method is MouthMethod.PLANE
    assert not measurement.calibrated
    # This head's mouth sits a few mm off its forehead-cheek plane, so the raw plane is close already.
    assert abs(measurement.position_in_camera[2] - truth.mouth_in_camera[2]) < 0.02


def test_a_cheek_behind_the_spoon_discards_the_plane_and_uses_depth():
    scene = face_scene([Head((0.0, 0.0, 0.6))])
    frame, truth = scene.frame, scene.heads[0]
    depth = scene.depth.copy()
    _, left_cheek, _ = face_plane_pixels(truth.face_box)
    u, v = (round(c) for c in left_cheek)
    depth[v - 15 : v + 15, u - 15 : u + 15] = 0.35  # a spoon 25 cm in front of the cheek
    assert fit_face_plane(depth, frame.intrinsics, truth.face_box) is None
    measurement = measure_mouth(depth, frame.intrinsics, truth.face_box, 0.0)
    assert measurement is not None and measurement.method is MouthMethod.DEPTH
    assert measurement.plane is None
    assert not measurement.verified  # nothing to check the reading against


def test_nothing_to_read_gives_none():
    scene = face_scene([Head((0.0, 0.0, 0.6))])
    frame, truth = scene.frame, scene.heads[0]
    assert measure_mouth(np.zeros_like(scene.depth), frame.intrinsics, truth.face_box, 0.0) is None


def test_mouth_on_plane_moves_with_the_offset():
    scene = face_scene([Head((0.0, 0.0, 0.6))])
    frame, truth = scene.frame, scene.heads[0]
    plane = fit_face_plane(scene.depth, frame.intrinsics, truth.face_box)
    assert plane is not None
    on_plane = mouth_on_plane(plane, truth.mouth_pixel, frame.intrinsics, 0.0)
    nearer = mouth_on_plane(plane, truth.mouth_pixel, frame.intrinsics, 0.02)
    assert on_plane is not None and nearer is not None
    assert plane.signed_distance(on_plane) == pytest.approx(0.0, abs=1e-9)
    assert plane.signed_distance(nearer) == pytest.approx(0.02)
    assert nearer[2] < on_plane[2]
