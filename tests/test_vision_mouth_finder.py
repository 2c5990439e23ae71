"""The mouth tracker on synthetic RGB-D frames of the astronaut, and its smoothing filter."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from feedd.errors import BadInput, SafetyFault
from feedd.vision.mouth import MouthMethod, face_plane_pixels
from feedd.vision.mouth_finder import MouthFinder, MouthFinderParams
from feedd.vision.synthetic import Head, Occluder, face_scene
from feedd.vision.track_filter import AlphaBetaFilter, AlphaBetaParams


def camera_pose() -> np.ndarray:
    """A scene camera 1.2 m in front of the base, 0.5 m up, looking back at the person over the arm."""
    # Columns are the optical axes in the base frame: x (right) = base +y, y (down) = base -z,
    # z (forward) = base -x.
    rotation = np.array([[0.0, 0.0, -1.0], [1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    pose = np.eye(4)
    pose[:3, :3] = rotation
    pose[:3, 3] = (1.2, 0.0, 0.5)
    return pose


def scene(*heads: Head, stamp: float = 0.0, **kwargs):
    return face_scene(list(heads), camera_pose=camera_pose(), stamp=stamp, **kwargs)


def test_update_finds_the_mouth_in_the_base_frame():
    finder = MouthFinder()
    s = scene(Head((0.02, 0.03, 0.65)), stamp=3.0)
    estimate = finder.update(s.frame)
    assert estimate is not None
    truth = s.heads[0]
    assert estimate.method is MouthMethod.DEPTH
    assert estimate.stamp == 3.0
    # The golden ratio sits within a centimetre or so of her mouth; depth is read at that pixel.
    assert np.linalg.norm(estimate.position - truth.mouth_in_base) < 0.02
    # The camera looks along base -x: depth maps to x, 1.2 m minus the distance.
    assert estimate.position[0] == pytest.approx(1.2 - estimate.depth, abs=1e-6)
    assert 0.5 < estimate.confidence <= 1.0
    data = estimate.as_event_data()
    assert data["method"] == "depth" and len(data["position"]) == 3


def test_latest_reports_age_and_refuses_stale_estimates():
    finder = MouthFinder(MouthFinderParams(max_age=0.5))
    assert finder.latest(0.0) is None
    with pytest.raises(SafetyFault, match="no mouth seen yet") as refused:
        finder.fresh(0.0)
    assert refused.value.code == "stale_mouth_estimate"

    assert finder.update(scene(Head((0.0, 0.0, 0.6)), stamp=10.0).frame) is not None
    found = finder.latest(10.3)
    assert found is not None
    estimate, age = found
    assert age == pytest.approx(0.3)
    assert finder.fresh(10.4) is estimate
    assert finder.latest(10.6) is None
    assert finder.latest(10.6, max_age=1.0) is not None
    with pytest.raises(SafetyFault, match=r"0\.70 s ago"):
        finder.fresh(10.7)

    # A frame without a face gives nothing and leaves the old estimate ageing.
    blank = dataclasses.replace(
        scene(Head((0.0, 0.0, 0.6))).frame, rgb=np.full((480, 640, 3), 90, np.uint8), stamp=10.5
    )
    assert finder.update(blank) is None
    found = finder.latest(10.55, max_age=1.0)
    assert found is not None and found[1] == pytest.approx(0.55)


def test_picks_the_face_nearest_the_tracked_one():
    left_far, right_near = Head((-0.17, 0.0, 0.85)), Head((0.14, 0.0, 0.6))
    alone = scene(left_far, stamp=0.0)
    both = scene(left_far, right_near, stamp=0.1)

    # With no track, the largest (nearest) face wins.
    fresh_finder = MouthFinder()
    first = fresh_finder.update(both.frame)
    assert first is not None
    assert np.linalg.norm(first.position - both.heads[1].mouth_in_base) < 0.03

    # Tracking the far person, a nearer face appearing does not steal the track.
    finder = MouthFinder()
    assert finder.update(alone.frame) is not None
    estimate = finder.update(both.frame)
    assert estimate is not None
    assert np.linalg.norm(estimate.position - both.heads[0].mouth_in_base) < 0.03


def test_occluded_mouth_tracked_through_the_plane_after_auto_calibration():
    finder = MouthFinder(MouthFinderParams(auto_calibrate_frames=3))
    assert finder.mouth_offset is None
    for i in range(3):
        estimate = finder.update(
            scene(Head((0.0, 0.0, 0.6)), stamp=0.1 * i, seed=i, depth_noise_std=0.002).frame
        )
        assert estimate is not None and estimate.method is MouthMethod.DEPTH
    assert finder.mouth_offset is not None and abs(finder.mouth_offset) < 0.02

    # The spoon arrives in front of the mouth; the person has leant 5 cm toward the camera.
    occluded = scene(Head((0.0, 0.01, 0.55), occluder=Occluder(in_front=0.07)), stamp=0.3)
    estimate = finder.update(occluded.frame)
    assert estimate is not None
    assert estimate.method is MouthMethod.PLANE
    truth = occluded.heads[0]
    assert abs(estimate.depth - truth.mouth_in_camera[2]) < 0.01
    assert np.linalg.norm(estimate.measured_position - truth.mouth_in_base) < 0.02
    assert estimate.confidence < 0.9


def test_an_unverifiable_reading_on_the_spoon_is_not_taken_for_the_mouth():
    finder = MouthFinder(mouth_offset=0.0)
    head = Head((0.0, 0.0, 0.6))
    first = finder.update(scene(head, stamp=0.0).frame)
    assert first is not None

    def with_cheek_hidden(s, spoon_depth_change: float):
        """The spoon's handle hides a cheek (no plane); its bowl sits in front of the mouth."""
        depth = s.depth.copy()
        truth = s.heads[0]
        _, left_cheek, _ = face_plane_pixels(truth.face_box)
        cu, cv = (round(c) for c in left_cheek)
        depth[cv - 15 : cv + 15, cu - 15 : cu + 15] = 0.3
        mu, mv = (round(c) for c in truth.mouth_pixel)
        depth[mv - 12 : mv + 12, mu - 12 : mu + 12] = truth.mouth_in_camera[2] + spoon_depth_change
        return dataclasses.replace(s.frame, depth=depth)

    # The bowl 5 cm in front of the mouth: dropped, the previous estimate stands (and ages).
    assert finder.update(with_cheek_hidden(scene(head, stamp=0.1), -0.05)) is None
    found = finder.latest(0.2)
    assert found is not None and found[0] is finder.fresh(0.2) and found[0].stamp == 0.0
    # Where the reading agrees with the track it is used, with less confidence than a checked one.
    estimate = finder.update(with_cheek_hidden(scene(head, stamp=0.2), 0.0))
    assert estimate is not None and estimate.method is MouthMethod.DEPTH
    assert estimate.confidence < first.confidence


def test_explicit_calibration_and_its_refusals():
    finder = MouthFinder()
    offset = finder.calibrate(scene(Head((0.0, 0.0, 0.6))).frame)
    assert finder.mouth_offset == offset
    assert abs(offset) < 0.02
    with pytest.raises(BadInput, match=r"not in clear view .*\+10 cm off the face"):
        finder.calibrate(scene(Head((0.0, 0.0, 0.6), occluder=Occluder(in_front=0.1))).frame)
    with pytest.raises(BadInput, match="no face"):
        finder.calibrate(
            dataclasses.replace(scene(Head((0.0, 0.0, 0.6))).frame, rgb=np.zeros((480, 640, 3), np.uint8))
        )
    with pytest.raises(BadInput, match="depth"):
        finder.update(dataclasses.replace(scene(Head((0.0, 0.0, 0.6))).frame, depth=None))
    # A given offset is kept, never re-learned.
    fixed = MouthFinder(mouth_offset=0.004)
    fixed.update(scene(Head((0.0, 0.0, 0.6))).frame)
    assert fixed.mouth_offset == 0.004
    fixed.reset(forget_offset=True)
    assert fixed.mouth_offset is None and fixed.latest(0.0) is None


def test_tracking_a_moving_head_lags_by_less_than_a_frame():
    # 10 frames a second, the head moving sideways at 10 cm/s: 1 cm a frame (at 320x240 to stay fast).
    finder = MouthFinder()
    per_frame = 0.01
    lags = []
    for i in range(10):
        s = face_scene([Head((-0.05 + per_frame * i, 0.0, 0.6))], width=320, height=240, stamp=0.1 * i)
        estimate = finder.update(s.frame)
        assert estimate is not None
        lags.append(float(np.linalg.norm(estimate.position - estimate.measured_position)))
    assert max(lags[3:]) < per_frame, lags


class TestAlphaBetaFilter:
    def test_no_steady_lag_at_constant_velocity(self):
        f = AlphaBetaFilter()
        velocity = np.array([0.1, -0.05, 0.02])
        for i in range(30):
            position, estimated_velocity = f.update(velocity * 0.1 * i, 0.1 * i)
        assert np.linalg.norm(position - velocity * 2.9) < 1e-4
        assert np.allclose(estimated_velocity, velocity, atol=1e-3)

    def test_smooths_a_still_noisy_point(self):
        rng = np.random.default_rng(0)
        f = AlphaBetaFilter()
        measurements = rng.normal(0.0, 0.005, (200, 3))
        outputs = np.array([f.update(m, 0.1 * i)[0] for i, m in enumerate(measurements)])
        assert outputs[20:].std() < 0.85 * measurements[20:].std()

    def test_restarts_after_a_jump_or_a_gap(self):
        f = AlphaBetaFilter(AlphaBetaParams(reset_distance=0.1, reset_after=1.0))
        for i in range(5):
            f.update(np.array([0.01 * i, 0.0, 0.0]), 0.1 * i)
        jumped, velocity = f.update(np.array([0.5, 0.0, 0.0]), 0.5)
        assert np.allclose(jumped, (0.5, 0.0, 0.0)) and np.allclose(velocity, 0.0)
        later, _ = f.update(np.array([0.52, 0.0, 0.0]), 2.0)
        assert np.allclose(later, (0.52, 0.0, 0.0))
        same, _ = f.update(np.array([9.0, 9.0, 9.0]), 2.0)  # the same frame's stamp again
        assert np.allclose(same, later)
