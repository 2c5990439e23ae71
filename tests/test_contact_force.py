"""Contact force on the person: the limits by phase and the trip (feedd/runtime/contact.py), the sim
head that senses without colliding (sim/person.py), and the spasm that lunges at the spoon."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pybullet as pb
import pytest

from feedd.config import load_config
from feedd.runtime.contact import ContactMonitor, contact_limit
from sim import world
from sim.person import FACE_STIFFNESS_N_PER_M, HEAD_SEMI_AXES, LungingHead, Person, StillHead

SAFETY = load_config(environ={}).safety
MOUTH = np.array([0.6, -0.3, 0.4])


def test_the_mouth_limit_applies_near_the_mouth_and_when_it_is_unknown() -> None:
    near = MOUTH + np.array([SAFETY.contact_mouth_zone_m * 0.9, 0.0, 0.0])
    far = MOUTH + np.array([SAFETY.contact_mouth_zone_m * 1.1, 0.0, 0.0])
    assert contact_limit(SAFETY, near, MOUTH) == (SAFETY.contact_limit_mouth_n, True)
    assert contact_limit(SAFETY, far, MOUTH) == (SAFETY.contact_limit_free_n, False)
    assert contact_limit(SAFETY, far, None) == (SAFETY.contact_limit_mouth_n, True)
    assert SAFETY.contact_limit_mouth_n == 1.0 and SAFETY.contact_limit_free_n == 4.0  # ADA's


def test_a_push_trips_once_per_excursion_and_the_peak_counts_from_its_reset() -> None:
    monitor = ContactMonitor(SAFETY)
    assert monitor.peak_n is None  # nothing measured yet
    readings = [0.0, 0.4, 0.9, 1.3, 2.0, 1.5, 0.6, 0.0, 1.2]
    trips = [monitor.observe(f, MOUTH, MOUTH) for f in readings]
    assert [t is not None for t in trips] == [False] * 3 + [True, False, False, False, False, True]
    first = trips[3]
    assert first is not None and first.force_n == 1.3 and first.limit_n == 1.0 and first.near_mouth
    assert "1.30 N" in first.message and "backs off" in first.message
    assert monitor.peak_n == 2.0 and monitor.trips == 2
    monitor.reset_peak()
    monitor.observe(0.2, MOUTH, MOUTH)
    assert monitor.peak_n == 0.2 and monitor.max_n == 2.0
    # Away from the mouth 3 N is allowed; 4.5 N is not.
    far = MOUTH + np.array([0.3, 0.0, 0.0])
    assert monitor.observe(3.0, far, MOUTH) is None
    trip = monitor.observe(4.5, far, MOUTH)
    assert trip is not None and trip.limit_n == 4.0 and not trip.near_mouth


def test_while_stopped_the_peak_is_kept_and_a_push_still_on_trips_once_acting_again() -> None:
    monitor = ContactMonitor(SAFETY)
    assert monitor.observe(2.5, MOUTH, MOUTH, act=False) is None  # e-stopped: recorded, not acted on
    assert monitor.peak_n == 2.5 and monitor.trips == 0
    trip = monitor.observe(2.0, MOUTH, MOUTH)  # reset, the push is still on: it trips now
    assert trip is not None and trip.force_n == 2.0


@pytest.fixture
def client() -> Iterator[int]:
    c = pb.connect(pb.DIRECT)
    pb.setGravity(0, 0, -9.81, physicsClientId=c)
    yield c
    pb.disconnect(c)


def _ball(client: int, position: np.ndarray, radius: float = 0.01, mass: float = 0.0) -> int:
    shape = pb.createCollisionShape(pb.GEOM_SPHERE, radius=radius, physicsClientId=client)
    return pb.createMultiBody(mass, shape, basePosition=position.tolist(), physicsClientId=client)


def test_the_head_senses_how_deep_a_tool_is_in_it_and_stops_nothing(client: int) -> None:
    person = Person(client, StillHead())
    pose = person.head_pose()
    centre = pose[:3, 3] + pose[:3, :3] @ np.array([0.0, 0.0, 0.03])
    forward = pose[:3, :3][:, 0]  # the face's normal
    front = centre + forward * HEAD_SEMI_AXES[0]  # the skull's surface in front
    clear = _ball(client, front + forward * 0.02)  # 1 cm clear of the face
    assert person.contact_force((clear,)) == 0.0
    touching = _ball(client, front + forward * 0.005)  # its far side 5 mm deep
    depth = person.contact_depth((touching,))
    assert 0.003 < depth < 0.007, depth  # the skull is a 12-sided mesh, not a true ellipsoid
    assert person.contact_force((clear, touching)) == pytest.approx(FACE_STIFFNESS_N_PER_M * depth)
    # The sensor is not a wall: a ball dropped on the head falls through it.
    above = centre + np.array([0.0, 0.0, HEAD_SEMI_AXES[2] + 0.05])
    falling = _ball(client, above, mass=0.05)
    for _ in range(240):
        pb.stepSimulation(physicsClientId=client)
    z = pb.getBasePositionAndOrientation(falling, physicsClientId=client)[0][2]
    assert z < centre[2] - 0.1, "the head stopped a falling body"


def test_a_spasm_lunges_at_the_spoon_as_it_arrives_and_then_rests() -> None:
    head = LungingHead(np.random.default_rng(5))
    far = np.asarray(world.MOUTH_NOMINAL) + np.array([0.3, 0.0, 0.0])
    near = np.asarray(world.MOUTH_NOMINAL) + np.array([0.04, 0.0, 0.0])
    assert not np.any(head.offset(1.0, far).translation)  # the spoon is far: nothing
    offsets = [head.offset(2.0 + k / 60, near).translation for k in range(120)]
    reach = max(float(np.linalg.norm(o)) for o in offsets)
    assert 0.06 * 0.99 <= reach <= 0.08
    toward = offsets[30] / np.linalg.norm(offsets[30])
    assert float(toward @ np.array([1.0, 0.0, 0.0])) > 0.99  # at the spoon
    assert np.linalg.norm(offsets[-1]) < 1e-9  # back after 1.4 s
    # Not again within the refractory time, though the spoon is still there.
    assert not np.any(head.offset(5.0, near).translation)
