"""Lip landmarks and the mouth-open input (feedd/vision/lips.py) on the sim's rendered face, the sim's
open mouth (sim/assets.py, sim/person.py), and the detector's logic.

The tests that run dlib skip without the lips extra (``pip install 'feedd[lips]'``); the rest do not
need it."""

from __future__ import annotations

import sys
from collections.abc import AsyncIterator, Sequence
from pathlib import Path

import numpy as np
import pytest
import pytest_asyncio

from feedd.drivers.protocol import Driver, DriverOptions, Frame
from feedd.errors import ConfigError
from feedd.vision import lips as lips_module
from feedd.vision.face import detect_faces, plausible_faces
from feedd.vision.geometry import base_to_camera, project
from feedd.vision.lips import (
    INSTALL_HINT,
    LipLandmarks,
    MouthOpenDetector,
    MouthOpenParams,
    lip_landmarks,
    mouth_opening,
)
from sim import operations
from sim.driver import create_driver, sim_handle
from sim.person import MouthScript
from sim.settings import MouthSettings

SCENE_PERIOD = 0.2  # s: the scene camera's default 5 Hz
# The sim's mouth point is a pixel picked by hand on the photograph at the upper lip; dlib's lip
# centroid is 3.5 photograph pixels (5.5 mm) below it on the closed mouth and about 8 (1.2 cm) on the
# open one, 3-6 px of the default 320x240 scene camera.
CENTROID_TOLERANCE_PX = 7.0
# Nothing on the table but the person: the frames are what is tested, not the grains' physics.
BARE_TABLE = {"grain_count": 1, "cup": False, "objects": "none", "spoon_camera": {"rate_hz": 0.0}}


def _lips(top: float, bottom: float, width: float = 40.0) -> np.ndarray:
    """20 lip points, outer then inner, of a mouth whose inner lips are ``top`` and ``bottom`` (px)."""
    outer = np.array([[i * width / 11, top - 3 if i < 6 else bottom + 3] for i in range(12)])
    inner = np.array(
        [
            [0.0, (top + bottom) / 2],  # 60, the inner corner
            [0.3 * width, top],
            [0.5 * width, top],
            [0.7 * width, top],
            [width, (top + bottom) / 2],  # 64
            [0.7 * width, bottom],
            [0.5 * width, bottom],
            [0.3 * width, bottom],
        ]
    )
    return np.vstack([outer, inner])


# --- pure logic ---------------------------------------------------------------------------------


def test_the_opening_is_the_inner_lip_gap_over_the_inner_mouth_width() -> None:
    assert mouth_opening(_lips(100.0, 100.0)) == pytest.approx(0.0)
    assert mouth_opening(_lips(100.0, 110.0, width=40.0)) == pytest.approx(0.25)
    # The same mouth twice as near, twice as big in pixels: the same ratio.
    assert mouth_opening(_lips(200.0, 220.0, width=80.0)) == pytest.approx(0.25)
    landmarks = LipLandmarks(_lips(100.0, 110.0, width=40.0))
    assert landmarks.opening == pytest.approx(0.25)
    assert landmarks.centroid[1] == pytest.approx(105.0)
    with pytest.raises(Exception, match="20 lip points"):
        mouth_opening(np.zeros((68, 2)))


def _feed(detector: MouthOpenDetector, readings: Sequence[tuple[float, float | None]]) -> list[float]:
    """The stamps at which the detector said "open held"."""
    return [stamp for stamp, opening in readings if detector.update(stamp, opening)]


def _frames(
    start: float, end: float, opening: float | None, period: float = 0.2
) -> list[tuple[float, float | None]]:
    count = round((end - start) / period)
    return [(round(start + i * period, 6), opening) for i in range(count)]


def test_an_open_mouth_held_for_the_hold_time_is_one_go() -> None:
    params = MouthOpenParams(open_ratio=0.3, close_ratio=0.2, hold_s=1.0, refractory_s=2.0)
    detector = MouthOpenDetector(params)
    fired = _feed(detector, _frames(0.0, 1.0, 0.1) + _frames(1.0, 5.0, 0.4))
    assert fired == [pytest.approx(2.0)], "once, hold_s after it opened, and not again while it stays open"
    assert detector.is_open and detector.held_s(5.0) == pytest.approx(4.0)


def test_a_closed_frame_or_a_lost_face_starts_the_hold_over() -> None:
    params = MouthOpenParams(open_ratio=0.3, close_ratio=0.2, hold_s=1.0, refractory_s=0.0)
    for interruption in (0.1, None):
        detector = MouthOpenDetector(params)
        readings = [*_frames(0.0, 0.8, 0.4), (0.8, interruption), *_frames(1.0, 3.0, 0.4)]
        assert _feed(detector, readings) == [pytest.approx(2.0)], f"interrupted by {interruption}"


def test_hysteresis_keeps_a_wobbling_reading_open() -> None:
    params = MouthOpenParams(open_ratio=0.3, close_ratio=0.2, hold_s=1.0, refractory_s=0.0)
    # Opens at 0.32, then wobbles between 0.22 and 0.32: under open_ratio, never under close_ratio.
    wobble = [(round(0.2 * i, 6), 0.32 if i % 2 == 0 else 0.22) for i in range(8)]
    assert _feed(MouthOpenDetector(params), wobble) == [pytest.approx(1.0)]
    # Without the band (the same wobble around a single threshold of 0.3) it would never be held.
    single = MouthOpenParams(open_ratio=0.3, close_ratio=0.29, hold_s=1.0, refractory_s=0.0)
    assert _feed(MouthOpenDetector(single), wobble) == []
    # A reading between the two does not open a closed mouth.
    between = MouthOpenDetector(params)
    assert _feed(between, _frames(0.0, 3.0, 0.25)) == [] and not between.is_open


def test_after_a_go_the_mouth_must_close_and_the_refractory_time_pass() -> None:
    params = MouthOpenParams(open_ratio=0.3, close_ratio=0.2, hold_s=1.0, refractory_s=3.0)
    detector = MouthOpenDetector(params)
    readings = (
        _frames(0.0, 1.2, 0.4)  # go at 1.0
        + _frames(1.2, 1.4, 0.1)  # closes
        + _frames(1.4, 6.0, 0.4)  # opens again at 1.4: held from 2.4, but no go before 4.0
        + _frames(6.0, 6.2, 0.1)
        + _frames(6.2, 8.0, 0.4)  # a third opening, after the refractory time: go at 7.2
    )
    assert _feed(detector, readings) == [pytest.approx(1.0), pytest.approx(4.0), pytest.approx(7.2)]


def test_reset_forgets_the_hold_and_the_refractory_time_and_a_clock_jump_starts_over() -> None:
    params = MouthOpenParams(open_ratio=0.3, close_ratio=0.2, hold_s=1.0, refractory_s=10.0, max_gap_s=10.0)
    detector = MouthOpenDetector(params)
    assert _feed(detector, _frames(0.0, 1.2, 0.4)) == [pytest.approx(1.0)]
    detector.reset()
    assert not detector.is_open
    assert _feed(detector, _frames(2.0, 3.2, 0.4)) == [pytest.approx(3.0)], "no refractory after reset"
    # The same frame twice is one frame; an earlier stamp (a new clock) starts over.
    fresh = MouthOpenDetector(params)
    assert not fresh.update(0.0, 0.4) and not fresh.update(0.0, 0.4)
    assert not fresh.update(0.6, 0.4)
    assert not fresh.update(0.4, 0.4), "the clock went back: the hold starts again at 0.4"
    assert not fresh.update(1.2, 0.4) and fresh.update(1.4, 0.4)


def test_frames_further_apart_than_the_gap_start_the_hold_over() -> None:
    params = MouthOpenParams(open_ratio=0.3, close_ratio=0.2, hold_s=1.0, refractory_s=0.0, max_gap_s=0.5)
    # Open at 0 and again at 5 s: two frames are no hold of 5 s.
    assert _feed(MouthOpenDetector(params), [(0.0, 0.4), (5.0, 0.4), (5.4, 0.4)]) == []
    # A gap of 0.6 s in the middle of a hold starts it over at the frame after the gap.
    readings = [*_frames(0.0, 0.6, 0.4), *_frames(1.2, 2.4, 0.4)]
    assert _feed(MouthOpenDetector(params), readings) == [pytest.approx(2.2)]


def test_a_mouth_kept_open_away_from_the_spoon_and_back_is_still_one_go() -> None:
    params = MouthOpenParams(open_ratio=0.3, close_ratio=0.2, hold_s=1.0, refractory_s=2.0)
    detector = MouthOpenDetector(params)
    assert _feed(detector, _frames(0.0, 1.2, 0.4)) == [pytest.approx(1.0)]  # the go (the spoon tilts)
    for stamp, opening in _frames(1.2, 4.4, 0.4):  # not at the mouth for 3.2 s, the mouth open
        detector.elsewhere(stamp, opening)
    assert _feed(detector, _frames(4.4, 8.0, 0.4)) == [], "kept open: no second go when it comes back"
    detector.elsewhere(8.0, 0.1)  # it closed while the spoon was elsewhere: a new opening counts
    assert _feed(detector, _frames(8.2, 9.6, 0.4)) == [pytest.approx(9.2)]


def test_mouth_open_params_refuse_an_inverted_band() -> None:
    with pytest.raises(ConfigError, match="close_ratio"):
        MouthOpenParams(open_ratio=0.2, close_ratio=0.3)
    with pytest.raises(ConfigError, match="hold_s"):
        MouthOpenParams(hold_s=0.0)


def test_the_sim_mouth_script_opens_for_a_waiting_spoon_and_closes_on_it() -> None:
    script = MouthScript(
        MouthSettings(pattern="at_spoon", near_m=0.25, open_after_s=1.0, close_within_m=0.03)
    )
    assert not script.update(0.0, 0.5)
    assert not script.update(1.0, 0.2), "the spoon has just arrived"
    assert script.update(2.0, 0.2), "it has waited open_after_s near the mouth"
    assert not script.update(2.5, 0.02), "the lips close on the spoon"
    assert not script.update(5.0, 0.2), "and stay closed while it backs off, until it has left"
    assert not script.update(6.0, 0.4) and not script.update(6.5, 0.2) and script.update(7.5, 0.2)
    assert MouthScript(MouthSettings(pattern="open")).update(0.0, 1.0)
    assert not MouthScript(MouthSettings()).update(0.0, 0.0)


# --- without the extra --------------------------------------------------------------------------


def test_without_dlib_the_module_imports_and_landmarks_say_how_to_install_it(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setitem(sys.modules, "dlib", None)  # `import dlib` now raises ImportError
    monkeypatch.setattr(lips_module, "_dlib", lips_module._Dlib())
    image = np.zeros((240, 320, 3), np.uint8)
    with pytest.raises(ConfigError, match="dlib") as caught:
        lip_landmarks(image, lips_module.FaceBox(100, 60, 80, 80))
    assert INSTALL_HINT in caught.value.message and caught.value.code == "lips_unavailable"
    with pytest.raises(ConfigError, match=r"feedd\[lips\]"):
        lips_module.detect_faces_hog(image)
    # The detector is plain logic: it works without dlib.
    assert not MouthOpenDetector().update(0.0, 0.5)


def test_without_the_model_package_the_error_names_the_extra(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(lips_module.importlib.util, "find_spec", lambda name: None)
    with pytest.raises(ConfigError, match="face_recognition_models") as caught:
        lips_module.landmark_model_path()
    assert INSTALL_HINT in caught.value.message


# --- on the sim's rendered face -----------------------------------------------------------------


def _true_mouth_pixel(driver: Driver, frame: Frame) -> np.ndarray:
    assert driver.truth is not None
    return project(base_to_camera(driver.truth.mouth_position(), frame.camera_pose), frame.intrinsics)


async def _frame(driver: Driver) -> Frame:
    await driver.clock.advance(SCENE_PERIOD)
    frame = driver.cameras["scene"].latest()
    assert frame is not None and frame.stamp == pytest.approx(driver.clock.now())
    return frame


def _read_lips(frame: Frame) -> LipLandmarks | None:
    # As the mouth finder does: a Haar box no face's metric width has is not the face (now and then it
    # finds one 2.5 times the face, around her hair and shoulders).
    assert frame.depth is not None
    faces = plausible_faces(detect_faces(frame.rgb), frame.depth, frame.intrinsics)
    return lip_landmarks(frame.rgb, faces[0]) if faces else None


@pytest_asyncio.fixture(scope="module", loop_scope="module")
async def still_person() -> AsyncIterator[Driver]:
    pytest.importorskip("dlib")
    driver = await create_driver(DriverOptions(realtime=False, seed=1, settings=BARE_TABLE))
    try:
        yield driver
    finally:
        await driver.close()


@pytest.mark.sim
@pytest.mark.asyncio(loop_scope="module")
async def test_the_lip_centroid_is_the_rendered_mouth_and_the_opening_tells_open_from_closed(
    still_person: Driver,
) -> None:
    engine = sim_handle(still_person).engine
    readings: dict[bool, list[float]] = {False: [], True: []}
    for mouth_open in (False, True, False, True):
        await engine.run(operations.set_mouth_open, mouth_open)
        assert await engine.run(operations.mouth_open) is mouth_open
        frame = await _frame(still_person)
        lips = _read_lips(frame)
        assert lips is not None, f"no lips found with the mouth {'open' if mouth_open else 'closed'}"
        error = float(np.linalg.norm(np.array(lips.centroid) - _true_mouth_pixel(still_person, frame)))
        assert error < CENTROID_TOLERANCE_PX, f"lip centroid {error:.1f} px from the true mouth"
        readings[mouth_open].append(lips.opening)
    params = MouthOpenParams()
    print(f"\nopening closed {readings[False]}, open {readings[True]}")
    assert max(readings[False]) < params.close_ratio
    assert min(readings[True]) > params.open_ratio


@pytest.mark.sim
@pytest.mark.asyncio(loop_scope="module")
async def test_a_rendered_mouth_held_open_is_one_go(still_person: Driver) -> None:
    engine = sim_handle(still_person).engine
    detector = MouthOpenDetector(MouthOpenParams(hold_s=1.0))
    await engine.run(operations.set_mouth_open, False)
    fired: list[float] = []
    opened_at = None
    for index in range(16):
        if index == 3:
            await engine.run(operations.set_mouth_open, True)
        frame = await _frame(still_person)
        if index == 3:
            opened_at = frame.stamp
        lips = _read_lips(frame)
        if detector.update(frame.stamp, None if lips is None else lips.opening):
            fired.append(frame.stamp)
    await engine.run(operations.set_mouth_open, False)
    assert opened_at is not None
    assert fired == [pytest.approx(opened_at + 1.0)], "one go, hold_s after the mouth opened"


@pytest.mark.sim
@pytest.mark.parametrize("head_motion", ["look_around", "lean_in", "nod", "turn_away"])
async def test_open_and_closed_stay_apart_as_the_head_moves(head_motion: str) -> None:
    pytest.importorskip("dlib")
    settings = {**BARE_TABLE, "head_motion": head_motion}
    driver = await create_driver(DriverOptions(realtime=False, seed=4, settings=settings))
    engine = sim_handle(driver).engine
    params = MouthOpenParams()
    readings: dict[bool, list[float]] = {False: [], True: []}
    try:
        for index in range(30):  # 6 s: every motion has begun by 5 s
            mouth_open = index % 2 == 1
            await engine.run(operations.set_mouth_open, mouth_open)
            frame = await _frame(driver)
            lips = _read_lips(frame)
            if lips is not None:
                readings[mouth_open].append(lips.opening)
    finally:
        await driver.close()
    print(f"\n{head_motion}: closed {np.round(readings[False], 3)}\n  open {np.round(readings[True], 3)}")
    assert len(readings[False]) >= 8 and len(readings[True]) >= 8, "the face was lost too often"
    # A closed mouth seldom reads open in one frame (a turned head now and then reads 0.29-0.35), and
    # one frame is never a go: the hold needs six in a row (test_a_closed_mouth_under_head_motion...).
    assert np.mean(np.array(readings[False]) >= params.open_ratio) <= 0.1
    # An open one mostly does. Not always: turned 40 degrees or more from the camera, or nodding
    # down, dlib now and then puts the inner lips together (readings under 0.1), which starts the
    # hold over (bench/bench_lips.py --separation has the figures).
    read_open = np.mean(np.array(readings[True]) >= params.open_ratio)
    assert read_open >= 0.5 and np.median(readings[True]) > params.open_ratio, f"{read_open:.0%} read open"


@pytest.mark.sim
@pytest.mark.parametrize(("head_motion", "seed"), [("turn_away", 5), ("look_around", 6)])
async def test_a_closed_mouth_under_head_motion_is_never_a_go(head_motion: str, seed: int) -> None:
    """Through the mouth finder, as perception reads it: 40 frames (8 s) of a closed mouth."""
    pytest.importorskip("dlib")
    from feedd.vision.mouth_finder import MouthFinder, MouthFinderParams

    settings = {**BARE_TABLE, "head_motion": head_motion}
    driver = await create_driver(DriverOptions(realtime=False, seed=seed, settings=settings))
    finder = MouthFinder(MouthFinderParams(lips=True))
    detector = MouthOpenDetector(MouthOpenParams())
    openings: list[float | None] = []
    try:
        for _ in range(40):
            frame = await _frame(driver)
            estimate = finder.update(frame)
            lips = None if estimate is None or estimate.outlier else estimate.lips
            openings.append(None if lips is None else lips.opening)
            assert not detector.update(frame.stamp, openings[-1]), f"a go from a closed mouth: {openings}"
    finally:
        await driver.close()
    assert sum(o is not None for o in openings) >= 20, "the lips were found too seldom to say anything"


@pytest.mark.sim
async def test_the_open_pattern_shows_the_open_mouth_from_the_start() -> None:
    pytest.importorskip("dlib")
    settings = {**BARE_TABLE, "mouth": {"pattern": "open"}}
    driver = await create_driver(DriverOptions(realtime=False, seed=1, settings=settings))
    try:
        assert await sim_handle(driver).engine.run(operations.mouth_open)
        lips = _read_lips(await _frame(driver))
        assert lips is not None and lips.opening > MouthOpenParams().open_ratio
    finally:
        await driver.close()


@pytest.mark.sim
@pytest.mark.asyncio(loop_scope="module")
async def test_the_mouth_finder_takes_the_lip_centroid_as_the_mouth_when_asked(still_person: Driver) -> None:
    from feedd.vision.face import mouth_pixel
    from feedd.vision.mouth_finder import MouthFinder, MouthFinderParams

    await sim_handle(still_person).engine.run(operations.set_mouth_open, False)
    frame = await _frame(still_person)
    assert still_person.truth is not None
    truth = still_person.truth.mouth_position()
    by_lips = MouthFinder(MouthFinderParams(mouth_from_lips=True)).update(frame)
    by_box = MouthFinder(MouthFinderParams(lips=True)).update(frame)
    assert by_lips is not None and by_box is not None
    assert by_lips.lips is not None and by_box.lips is not None  # both measured the lips
    assert by_lips.pixel == pytest.approx(by_lips.lips.centroid)
    assert by_box.pixel == pytest.approx(mouth_pixel(by_box.face))  # the golden ratio stays the default
    assert by_lips.pixel != pytest.approx(by_box.pixel)
    for estimate in (by_lips, by_box):
        assert float(np.linalg.norm(estimate.measured_position - truth)) < 0.015
    plain = MouthFinder().update(frame)
    assert plain is not None and plain.lips is None  # nothing asked for the lips: dlib is not run


def test_a_model_file_dlib_cannot_read_is_the_extras_error_not_a_crash(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    pytest.importorskip("dlib")
    junk = tmp_path / "models" / lips_module.MODEL_FILE
    junk.parent.mkdir()
    junk.write_bytes(b"version https://git-lfs.github.com/spec/v1\n")  # what an LFS checkout leaves
    monkeypatch.setattr(lips_module, "landmark_model_path", lambda: junk)
    with pytest.raises(ConfigError, match=r"readable shape_predictor_68_face_landmarks\.dat") as err:
        lips_module._Dlib().load()
    assert err.value.code == lips_module.LIPS_UNAVAILABLE
