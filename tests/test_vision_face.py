"""Haar face detection and the golden-ratio mouth pixel, on the astronaut photograph."""

from __future__ import annotations

import threading
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest
from skimage import data

from feedd.errors import BadInput, ConfigError
from feedd.vision import face as face_module
from feedd.vision.face import FaceBox, FaceDetectionParams, detect_faces
from feedd.vision.mouth import mouth_pixel
from feedd.vision.synthetic import Head, face_scene

# Read off the photograph: her mouth's centre and extent (x 200-245, y 138-155) in the 512x512 image.
ASTRONAUT_MOUTH = np.array([222.0, 146.0])
MOUTH_HALF_WIDTH, MOUTH_HALF_HEIGHT = 22.0, 9.0


@pytest.fixture(scope="module")
def pasted():
    """The photograph pasted into a larger, plain frame at an offset."""
    frame = np.full((640, 800, 3), 128, np.uint8)
    offset = np.array([150, 90])
    frame[offset[1] : offset[1] + 512, offset[0] : offset[0] + 512] = data.astronaut()
    return frame, offset


@pytest.mark.parametrize(
    ("scale_factor", "detection_width"),
    [(1.1, 320), (1.2, 320), (1.1, None)],
    ids=["1.1 shrunk", "1.2 shrunk", "1.1 full size"],
)
def test_the_astronaut_is_found_and_her_mouth_is_on_her_mouth(pasted, scale_factor, detection_width):
    frame, offset = pasted
    params = FaceDetectionParams(scale_factor=scale_factor, detection_width=detection_width)
    faces = detect_faces(frame, params)
    assert len(faces) == 1
    face = faces[0]
    assert face.neighbours >= 5
    u, v = mouth_pixel(face)
    du, dv = np.array([u, v]) - (ASTRONAUT_MOUTH + offset)
    assert abs(du) <= MOUTH_HALF_WIDTH and abs(dv) <= MOUTH_HALF_HEIGHT, (du, dv)


def test_mouth_pixel_is_the_golden_ratio_of_the_box():
    assert mouth_pixel(FaceBox(100, 50, 90, 90)) == pytest.approx((145.0, 120.0))
    assert mouth_pixel(FaceBox(0, 0, 60, 120)) == pytest.approx((30.0, 120 * 7 / 9))


def test_faces_come_largest_first():
    scene = face_scene([Head((-0.16, 0.0, 0.9)), Head((0.14, 0.0, 0.6))])
    faces = detect_faces(scene.frame.rgb)
    assert len(faces) == 2
    assert faces[0].area > faces[1].area
    near, far = scene.heads[1].face_box, scene.heads[0].face_box
    assert abs(faces[0].center[0] - near.center[0]) < 10
    assert abs(faces[1].center[0] - far.center[0]) < 10


def test_no_face_in_an_empty_scene():
    assert detect_faces(np.full((240, 320, 3), 128, np.uint8)) == []
    noise = np.random.default_rng(0).integers(0, 255, (240, 320, 3), dtype=np.uint8)
    assert detect_faces(noise) == []


def test_min_size_excludes_small_faces(pasted):
    frame, _ = pasted
    assert detect_faces(frame, FaceDetectionParams(min_size_px=150)) == []


def test_each_thread_has_its_own_cascade(pasted):
    frame, _ = pasted
    barrier = threading.Barrier(3)

    def detect_in_a_thread(_: int) -> tuple[int, list[FaceBox]]:
        barrier.wait()  # all threads detect at the same time
        faces = detect_faces(frame)
        return id(face_module._cascade(FaceDetectionParams().cascade)), faces

    with ThreadPoolExecutor(max_workers=3) as pool:
        results = list(pool.map(detect_in_a_thread, range(3)))
    cascade_ids = {cascade for cascade, _ in results}
    assert len(cascade_ids) == 3
    assert all(faces == results[0][1] for _, faces in results)
    assert len(results[0][1]) == 1


def test_bad_input_and_bad_params():
    with pytest.raises(BadInput):
        detect_faces(np.zeros((10, 10), np.uint8))
    with pytest.raises(ConfigError):
        FaceDetectionParams(scale_factor=1.0)
    with pytest.raises(ConfigError, match="cascade"):
        detect_faces(np.zeros((10, 10, 3), np.uint8), FaceDetectionParams(cascade="no_such_cascade.xml"))


def test_a_box_no_face_is_as_wide_is_dropped_by_its_metric_width() -> None:
    """At 0.7 m with fx 300 a 15 cm face spans about 64 px; a 204 px box there spans 48 cm: not a face
    (sim seed 1 calibrated the drink's mouth 7 cm low on one). A box without depth is kept."""
    from feedd.drivers.protocol import Intrinsics
    from feedd.vision.face import FaceBox, face_width_m, plausible_faces

    intrinsics = Intrinsics(640, 480, 300.0, 300.0, 320.0, 240.0)
    depth = np.full((480, 640), 0.7, np.float32)
    face, huge, tiny = FaceBox(100, 100, 64, 64), FaceBox(300, 100, 204, 204), FaceBox(50, 300, 20, 20)
    assert face_width_m(face, depth, intrinsics) == pytest.approx(0.149, abs=0.001)
    assert plausible_faces([huge, face, tiny], depth, intrinsics) == [face]
    depth[:, :] = np.nan
    assert plausible_faces([huge, face], depth, intrinsics) == [huge, face], "no depth: cannot say"
