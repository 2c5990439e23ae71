"""The simulated person: head motion moves the true mouth, the face is found, the bite eats the food."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from cv2 import data as cv2_data

from feedd.drivers.protocol import Driver, DriverOptions
from feedd.motion.rotations import pose_matrix
from sim import operations, world
from sim.driver import create_driver, sim_handle
from sim.ik import solve_pose
from sim.person import BiteWatcher, head_motion
from sim.scoop_demo import move_joints
from sim.spoon_dataset import lift_onto_spoon

CAMERAS_OFF = {"scene_camera": {"rate_hz": 0}, "spoon_camera": {"rate_hz": 0}}


def test_bite_needs_the_spoon_near_the_mouth_and_still_for_the_dwell() -> None:
    mouth = np.array([0.7, 0.1, 0.4])
    watcher = BiteWatcher(reach=0.035, dwell=0.6, still_speed=0.02)
    bites = [watcher.update(k * 0.05, mouth + np.array([0.02, 0.0, 0.0]), mouth) for k in range(20)]
    bitten_at = bites.index(True) * 0.05  # the first update only starts the watch, at t = 0
    assert 0.6 - 1e-9 <= bitten_at <= 0.65 + 1e-9
    assert sum(bites) == 1, "one visit, one bite"
    # leaving and coming back is a new visit
    watcher.update(1.05, mouth + np.array([0.2, 0.0, 0.0]), mouth)
    again = [watcher.update(1.1 + k * 0.05, mouth, mouth) for k in range(20)]
    assert sum(again) == 1


def test_no_bite_while_the_spoon_moves_or_stays_out_of_reach() -> None:
    mouth = np.zeros(3)
    moving = BiteWatcher(reach=0.035, dwell=0.6, still_speed=0.02)
    # jiggling 3 mm per 0.05 s (6 cm/s) inside the reach: never nearly still
    jiggle = [np.array([0.003 * (k % 2), 0.0, 0.0]) for k in range(40)]
    assert not any(moving.update(k * 0.05, jiggle[k], mouth) for k in range(40))
    far = BiteWatcher(reach=0.035, dwell=0.6, still_speed=0.02)
    assert not any(far.update(k * 0.05, np.array([0.05, 0, 0]), mouth) for k in range(40))


@pytest.mark.parametrize("kind", ["drift", "look_around", "lean_in"])
def test_head_motions_move_and_repeat_with_the_seed(kind: str) -> None:
    spoon = world.MOUTH_NOMINAL - [0.1, 0, 0]

    def trajectory(seed: int) -> np.ndarray:
        motion = head_motion(kind, np.random.default_rng(seed))  # type: ignore[arg-type]
        samples = []
        for k in range(200):
            offset = motion.offset(k * 0.05, spoon)
            samples.append([*offset.translation, offset.yaw, offset.pitch])
        return np.array(samples)

    first = trajectory(1)
    assert np.ptp(first, axis=0).max() > 0.02
    assert np.array_equal(first, trajectory(1))
    assert not np.array_equal(first, trajectory(2))


async def _mouth_track(kind: str, seconds: float) -> np.ndarray:
    driver = await create_driver(DriverOptions(seed=4, settings={**CAMERAS_OFF, "head_motion": kind}))
    try:
        assert driver.truth is not None
        track = []
        for _ in range(round(seconds / 0.25)):
            await driver.clock.advance(0.25)
            track.append(driver.truth.mouth_position())
        return np.array(track)
    finally:
        await driver.close()


@pytest.mark.sim
async def test_the_true_mouth_moves_with_the_head() -> None:
    still = await _mouth_track("still", 2.0)
    assert np.allclose(still, world.MOUTH_NOMINAL, atol=1e-9)
    for kind in ("drift", "look_around"):
        track = await _mouth_track(kind, 3.0)
        assert np.linalg.norm(np.ptp(track, axis=0)) > 0.01, f"{kind}: the mouth barely moved"
    leaning = await _mouth_track("lean_in", 6.5)  # the first lean starts within 5 s, full after 0.8 s
    closest = np.min(leaning[:, 0])
    assert closest < world.MOUTH_NOMINAL[0] - 0.02, "leaning in brings the mouth toward the robot"


@pytest.mark.sim
async def test_haar_finds_the_face_in_a_rendered_scene_frame_at_the_nominal_head_pose() -> None:
    driver = await create_driver(DriverOptions(settings={"spoon_camera": {"rate_hz": 0}}))
    try:
        await driver.clock.advance(0.05)
        frame = driver.cameras["scene"].latest()
        assert frame is not None and frame.depth is not None
        cascade = cv2.CascadeClassifier(cv2_data.haarcascades + "haarcascade_frontalface_default.xml")
        gray = cv2.cvtColor(frame.rgb, cv2.COLOR_RGB2GRAY)
        faces = cascade.detectMultiScale(gray, scaleFactor=1.1, minNeighbors=5, minSize=(40, 40))
        assert len(faces) == 1
        x, y, w, h = faces[0]
        # The golden-ratio mouth (7/9 down the face box, in the middle) lies near the true mouth.
        u, v = int(x + w / 2), int(y + 7 * h / 9)
        k = frame.intrinsics
        z = float(frame.depth[v, u])
        point = frame.camera_pose @ np.array([(u - k.cx) / k.fx * z, (v - k.cy) / k.fy * z, z, 1.0])
        assert np.linalg.norm(point[:3] - world.MOUTH_NOMINAL) < 0.03
    finally:
        await driver.close()


async def _move_tool(driver: Driver, position: np.ndarray, duration: float) -> None:
    pose = pose_matrix(position, world.LEVEL_QUATERNION)
    q = solve_pose(driver.arm.kinematics, pose, driver.arm.joint_state().positions)
    await move_joints(driver, q, duration)


@pytest.mark.sim
async def test_the_bite_removes_the_grains_on_the_spoon_and_counts_them_as_eaten() -> None:
    driver = await create_driver(DriverOptions(settings=CAMERAS_OFF))
    try:
        engine = sim_handle(driver).engine
        truth = driver.truth
        assert truth is not None
        await driver.arm.enable()
        in_front = world.MOUTH_NOMINAL - np.array([0.12, 0.0, 0.0])
        await _move_tool(driver, in_front, 1.5)
        moved = await engine.run(lift_onto_spoon, 12, 0)
        assert len(moved.grains) == 12
        for _ in range(20):
            await driver.clock.advance(0.02)
        loaded = truth.grams_on_spoon()
        assert loaded > 0.5
        grains_before = await engine.run(operations.grain_count)
        # Waiting in front of the face is no bite: out of reach.
        for _ in range(50):
            await driver.clock.advance(0.02)
        assert truth.grams_eaten() == 0.0
        await _move_tool(driver, world.MOUTH_NOMINAL, 1.5)
        for _ in range(50):  # 1 s at the mouth, longer than the 0.6 s dwell
            await driver.clock.advance(0.02)
        assert truth.grams_eaten() == pytest.approx(loaded)
        assert truth.grams_on_spoon() == 0.0
        assert truth.bites() == 1  # type: ignore[attr-defined]
        grains_after = await engine.run(operations.grain_count)
        grain_grams = await engine.run(operations.grain_grams)
        assert grains_before - grains_after == round(loaded / grain_grams)
    finally:
        await driver.close()


def test_a_drinking_person_holds_the_head_still_while_the_lips_are_on_the_rim() -> None:
    """The head sways (drift) until the cup's rim comes to the lips, holds still while it is there, and
    sways on from the same pose once the cup leaves: no jump."""
    import pybullet as pb

    from sim.cup import Cup
    from sim.person import Person
    from sim.tools import CUP_HEIGHT, CUP_OUTER_RADIUS

    client = pb.connect(pb.DIRECT)
    try:
        person = Person(client, head_motion("drift", np.random.default_rng(11)))
        free = Person(client, head_motion("drift", np.random.default_rng(11)))
        cup = Cup(client, ml=0)
        rest = pb.getBasePositionAndOrientation(cup.body, physicsClientId=client)
        spoon = world.HOME_TOOL_POSITION
        dt, held, t = 1.0 / 60.0, False, 0.0
        for _ in range(60):  # 1 s of sway, the cup on its stand
            t += dt
            held = cup.lips_on_rim(person.mouth_position(), held)
            person.update(t, spoon, held)
        assert not held
        # the rim's near edge 1 cm under the mouth (the flow puts it 1.4 cm away)
        bottom = person.mouth_position() - np.array([-CUP_OUTER_RADIUS, 0.0, CUP_HEIGHT + 0.01])
        pb.resetBasePositionAndOrientation(cup.body, bottom.tolist(), [0, 0, 0, 1], physicsClientId=client)
        poses = []
        for _ in range(180):  # 3 s with the lips on the rim
            t += dt
            held = cup.lips_on_rim(person.mouth_position(), held)
            person.update(t, spoon, held)
            free.update(t, spoon)
            poses.append(person.head_pose())
        assert held
        assert max(float(np.abs(p - poses[0]).max()) for p in poses) < 1e-12, "still on the rim"
        swayed = np.linalg.norm(free.head_pose()[:3, 3] - poses[0][:3, 3])
        assert swayed > 0.003, "without the cup the head would have moved"
        pb.resetBasePositionAndOrientation(cup.body, *rest, physicsClientId=client)
        t += dt
        held = cup.lips_on_rim(person.mouth_position(), held)
        person.update(t, spoon, held)
        assert not held
        assert np.linalg.norm(person.head_pose()[:3, 3] - poses[-1][:3, 3]) < 0.001, "no jump"
        for _ in range(180):
            t += dt
            person.update(t, spoon, cup.lips_on_rim(person.mouth_position(), False))
        assert np.linalg.norm(person.head_pose()[:3, 3] - poses[-1][:3, 3]) > 0.003, "sways on"
    finally:
        pb.disconnect(client)
