"""Objects on the table found in one real workspace-camera frame of the sim (two red jars layout),
the object table built from it, and "the red jar on the left" resolved to the right jar."""

from __future__ import annotations

import asyncio
from dataclasses import dataclass

import numpy as np
import pytest

from feedd.drivers.protocol import DriverOptions, Frame
from feedd.scene import Refusal, SceneObject, SceneTable, resolve
from feedd.vision.calibration import pose_error, three_point_calibration
from feedd.vision.geometry import camera_to_base
from feedd.vision.objects import Segmentation, classify, colour_names, segment_objects
from sim.driver import create_driver
from sim.objects import ObjectTruth

pytestmark = pytest.mark.sim

EXPECTED = {  # sim name: (class guess, a colour it must show)
    "medicine jar": ("jar", "blue"),
    "red jar": ("jar", "red"),
    "bottle": ("bottle", "green"),
    "thermometer": ("thermometer", "grey"),
    "apple": ("apple", "red"),
    "bread": ("bread", "brown"),
    "bowl of peas": ("bowl", "yellow"),
}


@dataclass(frozen=True)
class Shot:
    frame: Frame
    truth: tuple[ObjectTruth, ...]
    segmentation: Segmentation


async def _shoot() -> tuple[Frame, tuple[ObjectTruth, ...]]:
    settings = {
        "objects": "two_red_jars",
        "cup": False,  # the drinking cup (sim/cup.py) has its own tests; its pour is mid-air at 0.3 s
        "grain_count": 40,  # the feeding bowl is out of this camera's view; fewer grains start faster
        "scene_camera": {"rate_hz": 0},
        "spoon_camera": {"rate_hz": 0},
        "workspace_camera": {"rate_hz": 5},
    }
    driver = await create_driver(DriverOptions(settings=settings, seed=3))
    try:
        await driver.clock.advance(0.3)  # let the objects settle on the cloth; renders one frame at t=0.2
        frame = driver.cameras["workspace"].latest()
        assert frame is not None and frame.depth is not None
        truth = driver.truth.objects()  # type: ignore[attr-defined]
        return frame, truth
    finally:
        await driver.close()


@pytest.fixture(scope="module")
def shot() -> Shot:
    frame, truth = asyncio.run(_shoot())
    assert frame.depth is not None
    return Shot(frame, truth, segment_objects(frame.rgb, frame.depth, frame.intrinsics))


def _nearest(position: np.ndarray, truth: tuple[ObjectTruth, ...]) -> tuple[ObjectTruth, float]:
    best = min(truth, key=lambda o: float(np.linalg.norm(o.centre - position)))
    return best, float(np.linalg.norm(best.centre - position))


def test_the_table_plane_is_found_where_the_table_is(shot: Shot) -> None:
    plane = shot.segmentation.plane
    # The table top is z = 0 in the base frame: the plane's normal is the base's z seen from the camera.
    up_in_camera = shot.frame.camera_pose[:3, :3].T @ np.array([0.0, 0.0, 1.0])
    assert float(plane.normal @ up_in_camera) > 0.999
    assert plane.offset == pytest.approx(-(shot.frame.camera_pose[2, 3]), abs=0.003)


def test_every_object_is_found_once_with_its_class_colour_and_centre(shot: Shot) -> None:
    found: dict[int, list[str]] = {}
    for candidate in shot.segmentation.candidates:
        position = camera_to_base(candidate.centre_in_camera, shot.frame.camera_pose)
        truth, error = _nearest(position, shot.truth)
        kind, colour = EXPECTED[truth.name]
        assert error < 0.02, f"{truth.name}: centroid {error * 100:.1f} cm from the truth"
        assert candidate.kind == kind, f"{truth.name} classed as {candidate.kind}"
        assert colour in candidate.colours, f"{truth.name} shows {candidate.colours}"
        found.setdefault(truth.body, []).append(candidate.kind)
    assert sorted(found) == sorted(o.body for o in shot.truth), "an object was missed"
    assert all(len(kinds) == 1 for kinds in found.values()), "an object was split in two"


def test_the_medicine_jar_is_a_jar_with_a_blue_top(shot: Shot) -> None:
    tops = {c.kind: c.top_colour for c in shot.segmentation.candidates if "blue" in c.colours}
    assert tops == {"jar": "blue"}


def test_the_scene_table_resolves_the_jars_by_the_persons_left_and_right(shot: Shot) -> None:
    table = SceneTable()
    table.update(shot.segmentation.candidates, shot.frame.camera_pose, stamp=10.0)
    red_jars = sorted((o for o in shot.truth if o.name == "red jar"), key=lambda o: o.centre[1])
    # The person faces -x, so their left is -y: the jar with the smaller y.
    for said, expected in (
        ("the red jar on the left", red_jars[0]),
        ("the red jar on the right", red_jars[1]),
    ):
        chosen = resolve(said, table, now=10.5)
        assert isinstance(chosen, SceneObject), chosen
        assert np.linalg.norm(chosen.position - expected.centre) < 0.02
    ambiguous = resolve("the red jar", table, now=10.5)
    assert isinstance(ambiguous, Refusal) and ambiguous.code == "ambiguous"
    assert ambiguous.reason == "two red jars: left or right?"
    medicine = resolve("the medicine jar with blue cover", table, now=10.5)
    assert isinstance(medicine, SceneObject)
    truth = next(o for o in shot.truth if o.name == "medicine jar")
    assert np.linalg.norm(medicine.position - truth.centre) < 0.02


def test_three_object_placements_calibrate_the_camera(shot: Shot) -> None:
    # The paper's three points: here three objects whose placements are known in the base frame.
    chosen = {"bottle", "thermometer", "bowl of peas"}
    camera_points, base_points = [], []
    for candidate in shot.segmentation.candidates:
        truth, _ = _nearest(camera_to_base(candidate.centre_in_camera, shot.frame.camera_pose), shot.truth)
        if truth.name in chosen:
            camera_points.append(candidate.centre_in_camera)
            base_points.append(truth.centre)
    fit = three_point_calibration(np.array(camera_points), np.array(base_points))
    error = pose_error(fit.base_from_camera, shot.frame.camera_pose)
    assert error.rotation_deg < 2.0 and error.translation_m < 0.02, error
    assert fit.max_residual < 0.02


def test_colour_names_and_class_rules_on_known_values() -> None:
    swatches = np.array(
        [[[204, 25, 25], [40, 77, 217], [26, 140, 51], [235, 204, 38], [242, 242, 242]]], np.uint8
    )
    names = [
        ("red", "brown", "yellow", "green", "blue", "white", "grey")[i] for i in colour_names(swatches)[0]
    ]
    assert names == ["red", "blue", "green", "yellow", "white"]
    assert classify(0.012, 0.13, 0.014, 1.0, ("grey",)) == "thermometer"
    assert classify(0.15, 0.055, 0.05, 0.2, ("green",)) == "bottle"
    assert classify(0.07, 0.065, 0.062, 0.3, ("red",)) == "apple"
    assert classify(0.07, 0.058, 0.057, 0.9, ("red",)) == "jar"
    assert classify(0.30, 0.5, 0.4, 0.5, ()) == "object"


def test_a_frame_without_a_table_is_refused_not_crashed() -> None:
    from feedd.drivers.protocol import Intrinsics

    intrinsics = Intrinsics(32, 24, fx=30.0, fy=30.0, cx=15.5, cy=11.5)
    with pytest.raises(ValueError, match="too few depth readings"):
        segment_objects(np.zeros((24, 32, 3), np.uint8), np.zeros((24, 32), np.float32), intrinsics)
    with pytest.raises(ValueError, match="differ in size"):
        segment_objects(np.zeros((24, 32, 3), np.uint8), np.zeros((20, 32), np.float32), intrinsics)
