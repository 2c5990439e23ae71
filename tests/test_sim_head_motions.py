"""The two head motions added for the tracker: a nod, and a turn away and back (sim/person.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim import world
from sim.person import NoddingHead, TurningAwayHead, head_motion

SPOON = np.array(world.HOME_TOOL_POSITION, dtype=float)
TIMES = np.arange(0.0, 30.0, 1.0 / 60.0)


def _angles(motion: NoddingHead | TurningAwayHead) -> tuple[np.ndarray, np.ndarray]:
    offsets = [motion.offset(float(t), SPOON) for t in TIMES]
    return np.array([o.yaw for o in offsets]), np.array([o.pitch for o in offsets])


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_nod_tips_the_face_down_and_back_again_and_again(seed: int) -> None:
    yaw, pitch = _angles(NoddingHead(np.random.default_rng(seed)))
    assert np.all(yaw == 0.0)
    assert math.radians(12.0) * 0.95 <= pitch.max() <= math.radians(18.0)
    assert pitch.min() >= 0.0  # down only, from the nominal pose
    # Bursts of nods with still spells between them, all through the run.
    nodding = pitch > math.radians(2.0)
    starts = np.flatnonzero(nodding[1:] & ~nodding[:-1])
    assert len(starts) >= 6
    assert np.mean(~nodding) > 0.3
    # Smooth: no jump between two ticks (a real head's speed, about 1 rad/s at most).
    assert np.max(np.abs(np.diff(pitch))) * 60.0 < 1.5


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_turn_away_leaves_the_view_and_comes_back(seed: int) -> None:
    yaw, pitch = _angles(TurningAwayHead(np.random.default_rng(seed)))
    assert np.all(pitch == 0.0)
    away = np.abs(yaw) > math.radians(45.0)
    assert away.any() and np.abs(yaw).max() <= math.radians(70.0)
    assert np.mean(np.abs(yaw) < 1e-9) > 0.4  # facing the robot most of the time
    returns = np.flatnonzero(~away[1:] & away[:-1])
    assert len(returns) >= 2  # it turned back each time
    assert np.max(np.abs(np.diff(yaw))) * 60.0 < 3.0  # rad/s: a brisk head turn, no jump


@pytest.mark.parametrize("kind", ["nod", "turn_away"])
def test_the_new_motions_repeat_with_the_seed(kind: str) -> None:
    def track(seed: int) -> list[tuple[float, float]]:
        motion = head_motion(kind, np.random.default_rng(seed))  # type: ignore[arg-type]
        return [(o.yaw, o.pitch) for o in (motion.offset(float(t), SPOON) for t in TIMES[::6])]

    assert track(3) == track(3)
    assert track(3) != track(4)
