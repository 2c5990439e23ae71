"""The feeding paper's head tracker (feedd/vision/head_tracker.py) on rendered sim frames: it follows a
moving head frame to frame, starts again from the face landmarks when its pose is lost, and gives no
mouth (keeping its pose) for a frame with no head in it."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from feedd.drivers.protocol import DriverOptions, FloatArray, Frame
from feedd.vision.head_registration import load_do_maps
from feedd.vision.head_tracker import HeadTracker, do_registrar

pytestmark = pytest.mark.sim


async def _frames(seed: int, motion: str, count: int) -> list[tuple[Frame, FloatArray]]:
    """``count`` scene frames at 5 Hz, each with the sim's true mouth (base frame) at its moment."""
    from sim.driver import create_driver

    settings = {
        "head_motion": motion,
        "grain_count": 1,
        "spoon_camera": {"rate_hz": 0.0},
        "scene_camera": {"rate_hz": 5.0},
    }
    driver = await create_driver(DriverOptions(realtime=False, seed=seed, settings=settings))
    shots: list[tuple[Frame, FloatArray]] = []
    try:
        assert driver.truth is not None
        while len(shots) < count:
            await driver.clock.advance(0.2)
            frame = driver.cameras["scene"].latest()
            assert frame is not None and frame.depth is not None
            assert abs(frame.stamp - driver.clock.now()) < 1e-6, "the truth must be of the frame's moment"
            shots.append((frame, driver.truth.mouth_position()))
    finally:
        await driver.close()
    return shots


async def test_the_tracker_follows_a_moving_head_restarts_when_lost_and_skips_an_empty_frame() -> None:
    shots = await _frames(seed=33, motion="lean_in", count=30)  # 6 s: a lean starts at 2-5 s, takes 3 s
    first, first_mouth = shots[0]
    tracker = HeadTracker.from_frame(first)
    moved = max(float(np.linalg.norm(mouth - first_mouth)) for _, mouth in shots)
    assert moved > 0.02, f"the head must move for the test to mean anything: {100 * moved:.1f} cm"
    errors = []
    for frame, mouth in shots[1:]:
        fix = tracker.update(frame)
        assert fix is not None and fix.registration.converged and not fix.restarted
        errors.append(float(np.linalg.norm(fix.mouth - mouth)))
    assert max(errors) < 0.03, [round(100 * e, 2) for e in errors]  # the feeding paper's figure
    assert tracker.restarts == 0

    # A pose 15 cm off (beyond ICP's 3 cm pairing): the frame's landmarks start it again.
    frame, mouth = shots[-1]
    rotation, translation = tracker.pose or (np.eye(3), np.zeros(3))
    tracker.pose = (rotation, translation + np.array([0.15, 0.0, 0.0]))
    fix = tracker.update(frame)
    assert fix is not None and fix.restarted and tracker.restarts == 1
    assert float(np.linalg.norm(fix.mouth - mouth)) < 0.03

    # No depth anywhere: no mouth, and the pose is kept for the next frame.
    kept = tracker.pose
    empty = dataclasses.replace(frame, depth=np.zeros_like(frame.depth))
    assert tracker.update(empty) is None
    assert tracker.pose is kept


async def test_do_tracks_with_its_own_model_only() -> None:
    shots = await _frames(seed=34, motion="nod", count=6)
    maps = load_do_maps()
    tracker = HeadTracker(maps.model, do_registrar(maps))  # no pose: the first frame's landmarks
    fixes = [tracker.update(frame) for frame, _ in shots]
    assert all(fix is not None for fix in fixes)
    assert fixes[0] is not None and fixes[0].restarted and tracker.restarts == 0
    errors = [
        float(np.linalg.norm(fix.mouth - mouth)) for fix, (_, mouth) in zip(fixes, shots, strict=True) if fix
    ]
    assert max(errors) < 0.03, [round(100 * e, 2) for e in errors]

    own = HeadTracker.from_frame(shots[0][0])
    with pytest.raises(ValueError, match="only the model they were learned on"):
        do_registrar(maps)(own.model, own.model.points, np.eye(3), np.zeros(3))
