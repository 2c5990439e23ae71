"""The mouth track: a constant-velocity Kalman filter predicted forward by its age, on synthetic tracks
(a lean toward the spoon, a steady sway), its outlier gate, its capped extrapolation and its confidence;
and the MouthFinder's predicted estimate on synthetic RGB-D frames of a moving head."""

from __future__ import annotations

import math

import numpy as np
import pytest

from feedd.errors import BadInput, ConfigError
from feedd.vision.mouth_finder import MouthFinder
from feedd.vision.mouth_tracker import MouthTracker, MouthTrackerParams
from feedd.vision.synthetic import Head, face_scene
from feedd.vision.track_filter import AlphaBetaFilter

CAMERA_PERIOD = 0.2  # s: the sim's scene camera at 5 Hz
TICK = 1.0 / 60.0  # s: the control loop asks for the mouth every tick
START = np.array([0.72, 0.10, 0.40])


def lean(t: float, start: float = 1.0, distance: float = 0.05, ramp: float = 0.8) -> np.ndarray:
    """The sim's lean toward the spoon: a half-cosine ramp of ``distance`` over ``ramp`` s, held."""
    s = float(np.clip((t - start) / ramp, 0.0, 1.0))
    return START + np.array([-1.0, 0.0, 0.0]) * distance * (0.5 - 0.5 * math.cos(math.pi * s))


def sway(t: float) -> np.ndarray:
    return START + np.array(
        [0.0, 0.03 * math.sin(2 * math.pi * t / 3.0), 0.01 * math.sin(2 * math.pi * t / 4.0)]
    )


def run_track(
    truth, noise: float, seed: int, duration: float = 4.0, latency: float = 0.05
) -> tuple[list[float], list[float]]:
    """Errors at every control tick of (the track predicted to the tick, the old estimate: an alpha-beta
    filter held at its frame's value), measurements taken every CAMERA_PERIOD and usable ``latency`` s
    after their frame (the detection's time)."""
    rng = np.random.default_rng(seed)
    tracker, old = MouthTracker(), AlphaBetaFilter()
    frames = [
        (k * CAMERA_PERIOD, truth(k * CAMERA_PERIOD) + rng.normal(0.0, noise, 3))
        for k in range(int(duration / CAMERA_PERIOD) + 1)
    ]
    pending = list(frames)
    old_position: np.ndarray | None = None
    new_errors, old_errors = [], []
    for i in range(int(duration / TICK)):
        now = i * TICK
        while pending and pending[0][0] + latency <= now:
            stamp, z = pending.pop(0)
            tracker.update(z, stamp)
            old_position = old.update(z, stamp)[0]
        prediction = tracker.predict(now)
        if prediction is None or old_position is None or now < 0.6:
            continue  # the first frames start the track
        new_errors.append(float(np.linalg.norm(prediction.position - truth(now))))
        old_errors.append(float(np.linalg.norm(old_position - truth(now))))
    return new_errors, old_errors


def test_a_lean_is_followed_at_every_tick_not_a_frame_behind() -> None:
    # The model's own error (no measurement noise): a 5 cm lean in 0.8 s seen at 5 Hz.
    new, old = run_track(lean, noise=0.0, seed=0)
    assert max(new) < 0.6 * max(old), (max(new), max(old))
    assert max(new) < 0.018, max(new)


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_measurement_noise_is_not_blown_up_by_the_prediction(seed: int) -> None:
    # A still head measured with 2 mm of jitter per axis: the velocity the noise suggests, multiplied by
    # the age, must not make the predicted mouth much worse than one measurement.
    new, _ = run_track(lambda _t: START, noise=0.002, seed=seed, duration=6.0)
    one_measurement = 0.002 * math.sqrt(3.0)
    assert float(np.median(new)) < 1.5 * one_measurement, float(np.median(new))
    # The tail is wider: at 5 Hz the velocity from two noisy frames times 0.2 s of age (1.4-1.8 cm on
    # these seeds); a noisier camera wants a smaller acceleration_std_mps2.
    assert max(new) < 6.0 * one_measurement, max(new)


def test_a_steady_sway_has_no_lag_between_frames() -> None:
    new, old = run_track(sway, noise=0.0, seed=0, duration=6.0)
    assert max(new) < 0.008, max(new)  # the sway's acceleration only
    assert max(old) > 2.5 * max(new)


def test_constant_velocity_is_predicted_exactly_and_the_velocity_learned() -> None:
    tracker = MouthTracker()
    velocity = np.array([0.05, -0.03, 0.01])
    for k in range(15):
        tracker.update(START + velocity * 0.2 * k, 0.2 * k)
    prediction = tracker.predict(2.9)
    assert prediction is not None
    assert np.linalg.norm(prediction.position - (START + velocity * 2.9)) < 5e-4
    assert np.allclose(prediction.velocity, velocity, atol=2e-3)
    assert prediction.age == pytest.approx(0.1)


def test_one_detection_far_off_does_not_move_the_track_two_that_agree_do() -> None:
    tracker = MouthTracker()
    for k in range(10):
        tracker.update(START, 0.2 * k)
    before = tracker.predict(2.0)
    yanked = tracker.update(START + np.array([0.0, 0.06, 0.0]), 2.0)
    assert not yanked.accepted and yanked.innovation_m == pytest.approx(0.06)
    after = tracker.predict(2.0)
    assert before is not None and after is not None
    assert np.linalg.norm(after.position - START) < 1e-3
    assert after.age == pytest.approx(0.2)  # the outlier did not refresh the track
    assert tracker.update(START, 2.2).accepted
    # The head really went there: two outliers that agree restart the track at the newest one (the
    # gate is wider after a frame without a measurement: the head may have moved meanwhile).
    moved = START + np.array([0.0, 0.15, 0.0])
    assert not tracker.update(moved, 2.4).accepted
    restarted = tracker.update(moved + 0.002, 2.6)
    assert restarted.accepted and restarted.restarted
    assert np.allclose(restarted.position, moved + 0.002)
    assert tracker.rejected == 3


def test_outliers_that_scatter_do_not_restart_the_track() -> None:
    tracker = MouthTracker()
    for k in range(10):
        tracker.update(START, 0.2 * k)
    for k, side in enumerate((1.0, -1.0, 1.0, -1.0)):
        update = tracker.update(START + np.array([0.0, side * 0.2, 0.0]), 2.0 + 0.2 * k)
        assert not update.accepted and not update.restarted
    prediction = tracker.predict(2.6)
    assert prediction is not None and np.linalg.norm(prediction.position - START) < 1e-3


def test_a_small_step_within_the_gate_is_followed() -> None:
    tracker = MouthTracker()
    for k in range(10):
        tracker.update(START, 0.2 * k)
    step = START + np.array([0.0, 0.0, 0.015])
    for k in range(10, 16):
        assert tracker.update(step, 0.2 * k).accepted
    prediction = tracker.predict(3.0)
    assert prediction is not None and np.linalg.norm(prediction.position - step) < 0.003


def test_with_the_face_lost_extrapolation_stops_and_confidence_falls() -> None:
    params = MouthTrackerParams(max_extrapolation_s=0.3)
    tracker = MouthTracker(params)
    velocity = np.array([0.0, 0.1, 0.0])
    for k in range(10):
        tracker.update(START + velocity * 0.2 * k, 0.2 * k)
    last = 1.8
    capped = [tracker.predict(last + age) for age in (0.3, 0.6, 2.0)]
    assert all(p is not None for p in capped)
    positions = [p.position for p in capped if p is not None]
    assert np.allclose(positions[0], positions[1]) and np.allclose(positions[1], positions[2])
    assert np.linalg.norm(positions[0] - (START + velocity * (last + 0.3))) < 2e-3
    confidences = [p.confidence for p in (tracker.predict(last + a) for a in (0.0, 0.25, 0.5, 0.8, 1.0)) if p]
    assert confidences[0] == confidences[1] == 1.0
    assert confidences[1] > confidences[2] > confidences[3] > confidences[4]
    assert confidences[4] == pytest.approx(0.0, abs=1e-9)
    # The position's uncertainty grows with the age too.
    young, old = tracker.predict(last + 0.05), tracker.predict(last + 0.3)
    assert young is not None and old is not None and old.position_std_m > young.position_std_m


def test_a_long_gap_starts_a_new_track_and_a_lead_aims_ahead() -> None:
    tracker = MouthTracker()
    velocity = np.array([0.1, 0.0, 0.0])
    for k in range(10):
        tracker.update(START + velocity * 0.2 * k, 0.2 * k)
    ahead = tracker.predict(1.8, lead=0.2)
    assert ahead is not None and ahead.position[0] == pytest.approx(START[0] + 0.1 * 2.0, abs=2e-3)
    fresh = tracker.update(START, 4.0)  # 2.2 s later, far from where the old velocity led
    assert fresh.restarted and np.allclose(fresh.velocity, 0.0)


def test_bad_measurements_and_parameters_are_refused_and_change_nothing() -> None:
    tracker = MouthTracker()
    tracker.update(START, 0.0)
    for bad in ([np.nan, 0.0, 0.0], [0.1, 0.2]):
        with pytest.raises(BadInput, match="3 finite metres"):
            tracker.update(np.array(bad), 0.2)
    with pytest.raises(BadInput):
        tracker.update(START, math.inf)
    prediction = tracker.predict(0.0)
    assert prediction is not None and np.allclose(prediction.position, START) and tracker.stamp == 0.0
    with pytest.raises(ConfigError, match="acceleration_std_mps2"):
        MouthTrackerParams(acceleration_std_mps2=0.0)
    with pytest.raises(ConfigError, match="full_confidence_age_s"):
        MouthTrackerParams(full_confidence_age_s=2.0, zero_confidence_age_s=1.0)
    with pytest.raises(ConfigError, match="gate_max_m"):
        MouthTrackerParams(gate_min_m=0.05, gate_max_m=0.02)
    with pytest.raises(ConfigError, match="reacquire_after"):
        MouthTrackerParams(reacquire_after=0)
    assert MouthTracker().predict(1.0) is None


def _camera_pose() -> np.ndarray:
    rotation = np.array([[0.0, 0.0, -1.0], [1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    pose = np.eye(4)
    pose[:3, :3] = rotation
    pose[:3, 3] = (1.2, 0.0, 0.5)
    return pose


def test_the_mouth_finder_predicts_a_moving_head_between_its_frames() -> None:
    # Rendered frames at 5 Hz of a head moving sideways at 10 cm/s; asked 0.15 s after each frame.
    finder = MouthFinder()
    speed = 0.10
    predicted_errors, frame_errors = [], []
    for k in range(8):
        stamp = 0.2 * k
        s = face_scene(
            [Head((-0.08 + speed * stamp, 0.0, 0.6))],
            camera_pose=_camera_pose(),
            width=320,
            height=240,
            stamp=stamp,
        )
        assert finder.update(s.frame) is not None
        now = stamp + 0.15
        found = finder.predicted(now)
        latest = finder.latest(now)
        assert found is not None and latest is not None
        estimate, age = found
        assert age == pytest.approx(0.15) and estimate.predicted_for == pytest.approx(now)
        if k >= 3:
            # Against where the frame's own measurement says the mouth is, moved 0.15 s on.
            moved_truth = latest[0].measured_position + np.array([0.0, speed * 0.15, 0.0])
            predicted_errors.append(float(np.linalg.norm(estimate.position - moved_truth)))
            frame_errors.append(float(np.linalg.norm(latest[0].position - moved_truth)))
    assert max(predicted_errors) < 0.5 * min(frame_errors), (predicted_errors, frame_errors)
    # Stale: the prediction is refused past max_age like the estimate itself.
    assert finder.predicted(0.2 * 7 + finder.params.max_age + 0.01) is None


def test_a_mouth_far_from_the_track_is_reported_but_not_followed_until_a_second_frame_agrees() -> None:
    finder = MouthFinder()
    for k in range(4):
        s = face_scene(
            [Head((0.0, 0.0, 0.6))], camera_pose=_camera_pose(), width=320, height=240, stamp=0.2 * k
        )
        assert finder.update(s.frame) is not None
    held = finder.latest(0.6)
    assert held is not None
    # 10 cm to the side in one frame: an outlier (for a real head, most likely a wrong detection).
    jumped = [
        face_scene([Head((0.10, 0.0, 0.6))], camera_pose=_camera_pose(), width=320, height=240, stamp=stamp)
        for stamp in (0.8, 1.0)
    ]
    first = finder.update(jumped[0].frame)
    assert first is not None and first.outlier and first.confidence == 0.0
    latest = finder.latest(0.8)
    assert latest is not None and latest[0] is held[0]  # the spoon still follows the track
    predicted = finder.predicted(0.8)
    assert predicted is not None and np.linalg.norm(predicted[0].position - held[0].position) < 0.005
    # A second frame there: the head did move; the track restarts on it.
    second = finder.update(jumped[1].frame)
    assert second is not None and not second.outlier
    now = finder.predicted(1.0)
    assert now is not None and np.linalg.norm(now[0].position - jumped[1].heads[0].mouth_in_base) < 0.02
