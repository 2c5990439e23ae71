"""The head model (depth points of the face, DBSCAN) and its registration: ICP and DO (feedd/vision)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from feedd.drivers.protocol import DriverOptions, FloatArray
from feedd.errors import BadInput
from feedd.motion.rotations import rotation_vector_to_matrix
from feedd.vision.face import detect_faces
from feedd.vision.geometry import base_to_camera, kabsch
from feedd.vision.head_model import (
    HeadModel,
    build_head_model,
    coarser_model,
    estimate_normals,
    face_landmarks,
    scene_cloud,
    voxel_downsample,
)
from feedd.vision.head_registration import (
    DEFAULT_DO_MAPS,
    DoMaps,
    DoMapsError,
    DoTrainingParams,
    do_register,
    icp,
    landmark_translation,
    load_do_maps,
    save_do_maps,
    train_do,
)
from feedd.vision.mouth_depth import measure_mouth
from feedd.vision.synthetic import Head, face_scene


def _bumpy_patch(rng: np.random.Generator, count: int = 1500) -> FloatArray:
    """A 16 x 22 cm surface with a nose-like bump and two cheeks: no symmetry for ICP to slide along."""
    x = rng.uniform(-0.08, 0.08, count)
    y = rng.uniform(-0.11, 0.11, count)
    z = (
        -0.025 * np.exp(-((x / 0.015) ** 2 + ((y + 0.01) / 0.03) ** 2))  # the nose, toward the camera (-z)
        - 0.01 * np.exp(-(((x - 0.04) / 0.03) ** 2 + ((y - 0.03) / 0.03) ** 2))
        + 0.02 * (x / 0.08) ** 2
        + 0.01 * y / 0.11
    )
    return np.stack([x, y, z], axis=1)


def _model(points: FloatArray) -> HeadModel:
    centroid = np.array([0.0, 0.0, 0.6])
    normals = estimate_normals(points, 10, viewpoint=-centroid)
    landmarks = np.array([[0.0, 0.05, 0.0], [0.0, -0.07, 0.0], [-0.04, 0.0, 0.0], [0.04, 0.0, 0.0]])
    return HeadModel(points, normals, np.array([0.0, 0.05, -0.01]), landmarks, centroid)


def _rotation_error_deg(a: FloatArray, b: FloatArray) -> float:
    return math.degrees(math.acos(float(np.clip((np.trace(a.T @ b) - 1.0) / 2.0, -1.0, 1.0))))


def test_kabsch_recovers_an_exact_rigid_transform() -> None:
    rng = np.random.default_rng(1)
    source = rng.normal(size=(50, 3))
    rotation = rotation_vector_to_matrix(np.array([0.3, -0.5, 0.9]))
    target = source @ rotation.T + np.array([0.1, -0.2, 0.3])
    r, t = kabsch(source, target)
    assert np.allclose(r, rotation, atol=1e-9) and np.allclose(t, [0.1, -0.2, 0.3], atol=1e-9)
    assert np.linalg.det(r) == pytest.approx(1.0)


def test_icp_recovers_a_known_rigid_transform_of_a_synthetic_cloud() -> None:
    rng = np.random.default_rng(2)
    model = voxel_downsample(_bumpy_patch(rng, 4000), 0.006)
    truth_rotation = rotation_vector_to_matrix(np.radians([4.0, -6.0, 8.0]))
    truth_translation = np.array([0.012, -0.008, 0.60])
    # The scene is another sampling of the moved surface, with depth noise: no point is a model point.
    scene = _bumpy_patch(rng, 4000) @ truth_rotation.T + truth_translation
    scene += rng.normal(scale=0.001, size=scene.shape)
    result = icp(model, scene, np.eye(3), np.array([0.0, 0.0, 0.60]))
    assert result.converged, result
    assert _rotation_error_deg(result.rotation, truth_rotation) < 1.0
    assert np.linalg.norm(result.translation - truth_translation) < 0.0025
    assert result.rmse < 0.003 and result.inlier_fraction > 0.9


def test_icp_reports_not_converged_for_a_hopeless_start_instead_of_a_pose() -> None:
    rng = np.random.default_rng(3)
    model = _bumpy_patch(rng, 800)
    scene = model + np.array([0.0, 0.0, 0.6])
    far = icp(model, scene, np.eye(3), np.array([0.5, 0.0, 0.6]))  # 50 cm off: nothing pairs
    assert not far.converged and far.inlier_fraction == 0.0
    flipped = icp(
        model, scene, rotation_vector_to_matrix(np.array([0.0, math.pi, 0.0])), np.array([0.0, 0.0, 0.6])
    )
    assert not flipped.converged or _rotation_error_deg(flipped.rotation, np.eye(3)) < 2.0


def test_icp_refuses_bad_clouds_and_poses() -> None:
    cloud = np.zeros((10, 3))
    with pytest.raises(BadInput, match="model"):
        icp(np.zeros((10, 2)), cloud, np.eye(3), np.zeros(3))
    with pytest.raises(BadInput, match="NaN"):
        icp(cloud, np.full((10, 3), np.nan), np.eye(3), np.zeros(3))
    with pytest.raises(BadInput, match="rotation"):
        icp(cloud, cloud, 2.0 * np.eye(3), np.zeros(3))


def test_the_head_model_keeps_the_face_and_drops_a_far_background_cluster() -> None:
    # The head region is twice the face box: it takes in the wall 30 cm behind the head too.
    scene = face_scene([Head((0.0, 0.0, 0.6))], background_depth=0.9)
    truth = scene.heads[0]
    model = build_head_model(scene.depth, scene.frame.intrinsics, truth.face_box)
    in_camera = model.points + model.centroid
    region_depths = scene.depth[scene.depth > 0]
    assert np.any(np.isclose(region_depths, 0.9)), (
        "the wall must be in the frame for the test to mean anything"
    )
    assert len(model.points) >= 100
    assert in_camera[:, 2].max() < 0.66, "a wall point (0.9 m) was kept in the head model"
    assert in_camera[:, 2].min() > 0.59
    # The mouth on the model is the face box's measured mouth (feedd.vision.mouth_depth), which the
    # golden ratio puts about a centimetre from this photograph's mouth.
    measured = measure_mouth(scene.depth, scene.frame.intrinsics, truth.face_box, None)
    assert measured is not None
    assert np.allclose(model.mouth + model.centroid, measured.position_in_camera)
    assert np.linalg.norm(model.mouth + model.centroid - truth.mouth_in_camera) < 0.02
    assert np.allclose(np.linalg.norm(model.normals, axis=1), 1.0)
    assert np.all(np.einsum("ni,ni->n", model.normals, -in_camera) > 0.0), "normals face the camera"


def test_the_head_model_refuses_a_face_without_depth() -> None:
    scene = face_scene([Head((0.0, 0.0, 0.6))])
    empty = np.zeros_like(scene.depth)
    with pytest.raises(BadInput, match="depth points"):
        build_head_model(empty, scene.frame.intrinsics, scene.heads[0].face_box)
    with pytest.raises(BadInput, match="does not match"):
        build_head_model(scene.depth[:100], scene.frame.intrinsics, scene.heads[0].face_box)


def test_the_scene_cloud_is_the_points_near_the_head_only() -> None:
    scene = face_scene([Head((0.0, 0.0, 0.6))], background_depth=0.9)
    centre = np.array([0.0, 0.0, 0.62])
    points = scene_cloud(scene.depth, scene.frame.intrinsics, centre, 0.15)
    assert len(points) > 100
    assert np.all(np.linalg.norm(points - centre, axis=1) <= 0.15 + 1e-9)
    assert points[:, 2].max() < 0.7, "the wall is 28 cm behind the centre: outside the sphere"


def test_landmark_translation_is_the_papers_equation_2_on_matching_landmarks() -> None:
    scene = face_scene([Head((0.0, 0.0, 0.6))])
    truth = scene.heads[0]
    model = build_head_model(scene.depth, scene.frame.intrinsics, truth.face_box)
    moved = face_scene([Head((0.03, -0.02, 0.65))])
    found = face_landmarks(moved.depth, moved.frame.intrinsics, moved.heads[0].face_box)
    assert found is not None
    t = landmark_translation(model, found)
    # R = I and a pure translation of the head: the start is the head's new centre within a few mm.
    assert np.linalg.norm(t - (model.centroid + np.array([0.03, -0.02, 0.05]))) < 0.01
    with pytest.raises(BadInput, match="landmarks"):
        landmark_translation(model, found[:2])


def test_do_maps_learned_on_a_synthetic_head_bring_perturbed_starts_in() -> None:
    rng = np.random.default_rng(4)
    model = coarser_model(_model(_bumpy_patch(rng, 3000)), 0.016)
    params = DoTrainingParams(samples=600, stages=6, max_translation=0.04, max_rotation=math.radians(15.0))
    maps = train_do(model, np.random.default_rng(5), params)
    assert maps.maps.shape == (6, 6, 2 * len(model.points))
    truth_translation = model.centroid + np.array([0.0, 0.0, 0.0])
    scene = model.points + truth_translation  # the head where it was captured
    errors_before, errors_after = [], []
    for _ in range(10):
        offset = rng.normal(size=3)
        offset *= 0.025 / np.linalg.norm(offset)
        got = do_register(maps, scene, np.eye(3), truth_translation + offset)
        errors_before.append(0.025)
        errors_after.append(float(np.linalg.norm(got.translation - truth_translation)))
    assert np.median(errors_after) < 0.008, errors_after
    assert np.median(errors_after) < 0.5 * np.median(errors_before)


def test_do_maps_round_trip_through_a_file(tmp_path: Path) -> None:
    rng = np.random.default_rng(6)
    model = coarser_model(_model(_bumpy_patch(rng, 1500)), 0.02)
    maps = DoMaps(model, rng.normal(size=(3, 6, 2 * len(model.points))), 0.025, {"fit_seeds": [7]})
    path = tmp_path / "maps.npz"
    save_do_maps(maps, path)
    loaded = load_do_maps(path)
    assert np.allclose(loaded.maps, maps.maps, atol=1e-5) and loaded.sigma == 0.025
    assert np.allclose(loaded.model.mouth, model.mouth) and loaded.provenance == {"fit_seeds": [7]}


def _rewrite(path: Path, arrays: dict[str, Any], **changes: Any) -> None:
    merged: dict[str, Any] = {**arrays, **changes}
    np.savez(path, **merged)


def test_a_malformed_do_maps_file_is_refused_with_the_reason(tmp_path: Path) -> None:
    rng = np.random.default_rng(7)
    model = coarser_model(_model(_bumpy_patch(rng, 1500)), 0.02)
    good = DoMaps(model, rng.normal(size=(2, 6, 2 * len(model.points))), 0.025)
    path = tmp_path / "maps.npz"

    path.write_bytes(b"not a zip file at all")
    with pytest.raises(DoMapsError, match="cannot read"):
        load_do_maps(path)
    with pytest.raises(DoMapsError, match="cannot read"):
        load_do_maps(tmp_path / "missing.npz")

    np.savez(path, points=model.points)
    with pytest.raises(DoMapsError, match="missing"):
        load_do_maps(path)

    save_do_maps(good, path)
    with np.load(path) as data:
        arrays: dict[str, Any] = {name: data[name] for name in data.files}
    _rewrite(path, arrays, meta=np.array('{"format": "something/9", "sigma": 0.025}'))
    with pytest.raises(DoMapsError, match="format"):
        load_do_maps(path)
    _rewrite(path, arrays, maps=arrays["maps"][:, :, :-2])
    with pytest.raises(DoMapsError, match="shape"):
        load_do_maps(path)
    broken = arrays["normals"].copy()
    broken[0, 0] = np.nan
    _rewrite(path, arrays, normals=broken)
    with pytest.raises(DoMapsError, match="NaN"):
        load_do_maps(path)


def test_the_shipped_do_maps_load() -> None:
    maps = load_do_maps(DEFAULT_DO_MAPS)
    assert maps.maps.shape[0] >= 6 and maps.provenance.get("fit_seeds")
    assert 100 <= len(maps.model.points) <= 600


@pytest.mark.sim
async def test_a_head_model_from_a_rendered_frame_registers_a_later_frame_within_3_cm() -> None:
    from sim.driver import create_driver

    settings = {
        "head_motion": "look_around",
        "grain_count": 1,
        "spoon_camera": {"rate_hz": 0.0},
        "scene_camera": {"rate_hz": 5.0},
    }
    # Seed 31: not the DO maps' fitting seed (7).
    driver = await create_driver(DriverOptions(realtime=False, seed=31, settings=settings))
    try:
        assert driver.truth is not None
        shots = []
        for _ in range(12):  # 2.4 s: the head turns by several degrees
            await driver.clock.advance(0.2)
            frame = driver.cameras["scene"].latest()
            assert frame is not None and frame.depth is not None
            assert abs(frame.stamp - driver.clock.now()) < 1e-6, "the truth must be of the frame's moment"
            shots.append((frame, base_to_camera(driver.truth.mouth_position(), frame.camera_pose)))
    finally:
        await driver.close()
    (first, first_mouth) = shots[0]
    # The frame where the mouth is farthest from where it was: the hardest to register.
    later, later_mouth = max(shots[1:], key=lambda shot: float(np.linalg.norm(shot[1] - first_mouth)))
    moved = float(np.linalg.norm(later_mouth - first_mouth))
    assert first.depth is not None and later.depth is not None
    faces = detect_faces(first.rgb)
    assert faces, "the sim's face must be found in the first frame"
    model = build_head_model(first.depth, first.intrinsics, faces[0])
    assert np.linalg.norm(model.mouth + model.centroid - first_mouth) < 0.02
    assert moved > 0.015, f"the head must move for the test to mean anything: {moved:.3f} m"
    bias = model.mouth + model.centroid - first_mouth  # where the face box put the mouth on the model

    scene = scene_cloud(later.depth, later.intrinsics, model.centroid, model.radius + 0.05)
    by_icp = icp(model.points, scene, np.eye(3), model.centroid)
    assert by_icp.converged
    by_icp_mouth = model.mouth_at(by_icp.rotation, by_icp.translation)
    assert np.linalg.norm(by_icp_mouth - later_mouth) < 0.03
    # Not the start pose passed through: the registration followed the head's motion.
    assert np.linalg.norm(by_icp_mouth - bias - later_mouth) < 0.3 * moved
    icp_error = float(np.linalg.norm(by_icp_mouth - later_mouth))
    print(f"\nmouth moved {100 * moved:.1f} cm; ICP mouth error {100 * icp_error:.2f} cm")

    # DO with the shipped maps, from the later frame's face landmarks (Eq. 2), as the paper starts.
    maps = load_do_maps()
    later_faces = detect_faces(later.rgb)
    assert later_faces
    found = face_landmarks(later.depth, later.intrinsics, later_faces[0])
    assert found is not None
    start = landmark_translation(maps.model, found)
    scene = scene_cloud(later.depth, later.intrinsics, start, maps.model.radius + 0.05)
    by_do = do_register(maps, scene, np.eye(3), start)
    assert by_do.converged
    by_do_mouth = maps.model.mouth_at(by_do.rotation, by_do.translation)
    assert np.linalg.norm(by_do_mouth - later_mouth) < min(0.03, 0.5 * moved)
    print(f"DO mouth error {100 * np.linalg.norm(by_do_mouth - later_mouth):.2f} cm")
