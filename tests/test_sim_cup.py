"""The sim's cup: a drink at rest is read once, and read again as soon as the cup moves (sim/cup.py)."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pybullet as pb
import pytest

from sim import world
from sim.cup import Cup
from sim.furniture import configure_physics, create_table


@pytest.fixture
def client() -> Iterator[int]:
    c = pb.connect(pb.DIRECT)
    configure_physics(c)
    create_table(c)
    yield c
    pb.disconnect(c)


def _shift(client: int, body: int, offset: np.ndarray) -> None:
    position, orientation = pb.getBasePositionAndOrientation(body, physicsClientId=client)
    pb.resetBasePositionAndOrientation(
        body, (np.asarray(position) + offset).tolist(), orientation, physicsClientId=client
    )


def test_a_resting_drink_is_read_again_once_the_cup_moves(client: int) -> None:
    cup = Cup(client, ml=60)
    for _ in range(world.PHYSICS_HZ // 2):
        pb.stepSimulation(physicsClientId=client)
    assert cup.truth().ml_in_cup == 60
    # Cup and drink moved together: the drink read while it rested would now lie outside the cup.
    up = np.array([0.0, 0.0, 0.3])
    for body in (cup.body, *cup.particles):
        _shift(client, body, up)
    truth = cup.truth()
    assert truth.ml_in_cup == 60 and truth.ml_spilled == 0
    # The cup alone moved back: its drink is out of it.
    _shift(client, cup.body, -up)
    assert cup.truth().ml_in_cup == 0
