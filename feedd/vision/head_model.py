"""A 3-D model of the person's head from one depth frame (the feeding paper's head model P_M).

The paper tracks the head as a rigid body and the mouth as a point on it: the model is the head's depth
points, seen from the front, with the mouth's position in the model's frame, so that a registered pose
gives the mouth even while the spoon covers it. Here the face box is widened to take in the whole head
(hair, ears, the outline that pins the pose along the face), its depth points are deprojected, and
DBSCAN keeps the one cluster the face belongs to: the torso, a chair back and the wall behind are other
clusters. The model's frame is the camera's optical frame at capture, moved to the cloud's centroid so
that rotations of a registration turn about the head rather than about the camera.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree
from sklearn.cluster import DBSCAN

from feedd.drivers.protocol import FloatArray, Intrinsics
from feedd.errors import BadInput
from feedd.vision.face import FaceBox
from feedd.vision.geometry import MAX_VALID_DEPTH, MIN_VALID_DEPTH, deproject, project, robust_depth
from feedd.vision.mouth_depth import face_plane_pixels, measure_mouth


@dataclass(frozen=True)
class HeadModelParams:
    # The Haar box spans brows to chin; the head is about twice as wide and tall, and its top (hair)
    # sits higher above the box than the chin below it.
    region_width_scale: float = 2.0
    region_height_scale: float = 2.2
    region_up_shift: float = 0.15  # of the box height
    # Every n-th pixel: at arm's length a pixel is about 1 mm, far finer than the voxels below.
    pixel_stride: int = 2
    voxel: float = 0.008  # m: 8 mm keeps a head at a few hundred points (registration cost)
    # Neighbours closer than this are one surface: 1.5 voxels joins a sampled surface, while the gap
    # from a face to the torso below it or the wall behind is several cm.
    dbscan_eps: float = 0.012  # m
    dbscan_min_samples: int = 4
    min_points: int = 60  # a head at feeding distance has several hundred; fewer is not a head
    normal_neighbours: int = 10

    def __post_init__(self) -> None:
        if self.region_width_scale < 1.0 or self.region_height_scale < 1.0:
            raise BadInput("head model region scales must be >= 1 (the face box itself)")
        if self.pixel_stride < 1 or self.voxel < 0.0 or self.dbscan_eps <= 0.0:
            raise BadInput("head model pixel_stride must be >= 1, voxel >= 0 and dbscan_eps > 0")


@dataclass(frozen=True, eq=False)
class HeadModel:
    """The head's points and normals in the model frame (centred), and where that frame was at capture.

    A pose (R, t) places the model in a camera frame: p = R @ p_model + t. At capture R = I and
    t = ``centroid``. ``landmarks`` are face points (forehead, cheeks, mouth) in the model frame for the
    paper's initial translation (Eq. 2).
    """

    points: FloatArray  # (N, 3) m
    normals: FloatArray  # (N, 3) unit, toward the capturing camera
    mouth: FloatArray  # (3,) m
    landmarks: FloatArray  # (L, 3) m
    centroid: FloatArray  # (3,) the model frame's origin in the capture camera frame

    def placed(self, rotation: FloatArray, translation: FloatArray) -> FloatArray:
        """The model's points under the pose (R, t)."""
        return self.points @ rotation.T + translation

    def mouth_at(self, rotation: FloatArray, translation: FloatArray) -> FloatArray:
        result: FloatArray = rotation @ self.mouth + translation
        return result

    @property
    def radius(self) -> float:
        return float(np.max(np.linalg.norm(self.points, axis=1)))


def _check_depth(depth: NDArray[np.float32], intrinsics: Intrinsics) -> None:
    if depth.ndim != 2 or depth.shape != (intrinsics.height, intrinsics.width):
        raise BadInput(
            f"depth image {depth.shape} does not match the intrinsics {intrinsics.width}x{intrinsics.height}"
        )


def depth_points(
    depth: NDArray[np.float32],
    intrinsics: Intrinsics,
    region: tuple[int, int, int, int],
    stride: int = 1,
) -> FloatArray:
    """The valid depth pixels of ``region`` (x0, y0, x1, y1; clipped to the image) as optical-frame points."""
    _check_depth(depth, intrinsics)
    x0, y0 = max(region[0], 0), max(region[1], 0)
    x1, y1 = min(region[2], intrinsics.width), min(region[3], intrinsics.height)
    if x0 >= x1 or y0 >= y1:
        return np.empty((0, 3))
    v, u = np.mgrid[y0:y1:stride, x0:x1:stride]
    z = depth[v, u].astype(np.float64)
    valid = np.isfinite(z) & (z > MIN_VALID_DEPTH) & (z < MAX_VALID_DEPTH)
    pixels = np.stack([u[valid], v[valid]], axis=-1)
    return deproject(pixels, z[valid], intrinsics)


def voxel_downsample(points: FloatArray, voxel: float) -> FloatArray:
    """One point per occupied cube of side ``voxel`` (the mean of its points); 0 returns ``points``."""
    if voxel <= 0.0 or len(points) == 0:
        return points
    cells = np.floor(points / voxel).astype(np.int64)
    cells -= cells.min(axis=0)
    span = cells.max(axis=0) + 1
    # One integer per cell: a 1-D unique is several times faster than np.unique(axis=0).
    keys = (cells[:, 0] * span[1] + cells[:, 1]) * span[2] + cells[:, 2]
    _, inverse, counts = np.unique(keys, return_inverse=True, return_counts=True)
    sums = np.zeros((len(counts), 3))
    np.add.at(sums, inverse, points)
    result: FloatArray = sums / counts[:, np.newaxis]
    return result


def head_cluster(
    points: FloatArray, inside_face: NDArray[np.bool_], eps: float, min_samples: int
) -> FloatArray:
    """The DBSCAN cluster holding most of the points seen inside the face box (noise never counts)."""
    if len(points) == 0:
        return points
    labels = DBSCAN(eps=eps, min_samples=min_samples).fit_predict(points)
    face_labels = labels[inside_face & (labels >= 0)]
    if face_labels.size == 0:
        return np.empty((0, 3))
    head = int(np.bincount(face_labels).argmax())
    result: FloatArray = points[labels == head]
    return result


def estimate_normals(points: FloatArray, neighbours: int, viewpoint: FloatArray) -> FloatArray:
    """Unit normals from the smallest principal axis of each point's neighbourhood, turned toward
    ``viewpoint`` (a surface seen by a camera faces it)."""
    k = min(neighbours, len(points))
    _, index = cKDTree(points).query(points, k=k)
    patches = points[index.reshape(len(points), k)]
    centred = patches - patches.mean(axis=1, keepdims=True)
    covariance = np.einsum("nki,nkj->nij", centred, centred)
    _, vectors = np.linalg.eigh(covariance)
    normals = vectors[:, :, 0]  # eigh sorts ascending: the flattest direction
    flip = np.einsum("ni,ni->n", normals, viewpoint - points) < 0.0
    normals[flip] = -normals[flip]
    result: FloatArray = normals
    return result


def head_region(face: FaceBox, params: HeadModelParams) -> tuple[int, int, int, int]:
    cx, cy = face.center
    cy -= params.region_up_shift * face.height
    half_w = 0.5 * params.region_width_scale * face.width
    half_h = 0.5 * params.region_height_scale * face.height
    return round(cx - half_w), round(cy - half_h), round(cx + half_w) + 1, round(cy + half_h) + 1


def build_head_model(
    depth: NDArray[np.float32],
    intrinsics: Intrinsics,
    face: FaceBox,
    params: HeadModelParams | None = None,
    mouth_in_camera: FloatArray | None = None,
) -> HeadModel:
    """The head model of ``face`` in this depth frame.

    The mouth comes from the face box and depth (feedd.vision.mouth_depth) unless ``mouth_in_camera``
    is given (a landmark detector's, or the sim's truth for evaluation). Raises BadInput when the face
    has too few depth points or no readable mouth: no model is better than a wrong one.
    """
    params = params or HeadModelParams()
    _check_depth(depth, intrinsics)
    raw = depth_points(depth, intrinsics, head_region(face, params), params.pixel_stride)
    points = voxel_downsample(raw, params.voxel)
    if len(points) < params.min_points:
        raise BadInput(f"the head region has {len(points)} depth points, need {params.min_points}")
    pixels = project(points, intrinsics)
    inside = (
        (pixels[:, 0] >= face.x)
        & (pixels[:, 0] < face.x + face.width)
        & (pixels[:, 1] >= face.y)
        & (pixels[:, 1] < face.y + face.height)
    )
    head = head_cluster(points, inside, params.dbscan_eps, params.dbscan_min_samples)
    if len(head) < params.min_points:
        raise BadInput(f"the head cluster has {len(head)} points, need {params.min_points}")
    # The landmarks are measured as they will be on later frames (Eq. 2 pairs them); the mouth may
    # come from elsewhere.
    found = face_landmarks(depth, intrinsics, face)
    if found is None:
        raise BadInput("no depth at the mouth, forehead or cheeks: cannot place the face on the model")
    mouth = found[0] if mouth_in_camera is None else np.asarray(mouth_in_camera, dtype=np.float64)
    centroid = head.mean(axis=0)
    normals = estimate_normals(head, params.normal_neighbours, viewpoint=np.zeros(3))  # the camera
    return HeadModel(
        points=head - centroid,
        normals=normals,
        mouth=mouth - centroid,
        landmarks=found - centroid,
        centroid=centroid,
    )


def face_landmarks(
    depth: NDArray[np.float32], intrinsics: Intrinsics, face: FaceBox, window_fraction: float = 0.04
) -> FloatArray | None:
    """The face's landmark points in the optical frame: mouth, forehead, left and right cheek (the face
    box's golden-ratio and face-plane points: feedd.vision.mouth_depth), or None where depth is missing.
    They stand in for the paper's MTCNN landmarks (Eq. 2)."""
    measured = measure_mouth(depth, intrinsics, face, None)
    if measured is None:
        return None
    radius = max(1, round(window_fraction * face.width))
    points = [measured.position_in_camera]
    for pixel in face_plane_pixels(face):
        z = robust_depth(depth, pixel, radius)
        if z is None:
            return None
        points.append(deproject(pixel, z, intrinsics))
    return np.array(points)


def scene_cloud(
    depth: NDArray[np.float32],
    intrinsics: Intrinsics,
    centre: FloatArray,
    radius: float,
    stride: int = 2,
    voxel: float = 0.008,
) -> FloatArray:
    """The scene's depth points within ``radius`` of ``centre`` (optical frame, e.g. where the head is
    predicted): only the image rectangle that sphere projects to is read, so the cost follows the head's
    size in pixels, not the frame's."""
    _check_depth(depth, intrinsics)
    if centre[2] - radius <= MIN_VALID_DEPTH:
        raise BadInput("the scene sphere reaches behind the camera")
    # The sphere's image lies inside that of its bounding box, whose image is the hull of its corners'.
    signs = np.array([[i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)], dtype=np.float64)
    pixels = project(centre + radius * signs, intrinsics)
    (u0, v0), (u1, v1) = pixels.min(axis=0), pixels.max(axis=0)
    region = (int(np.floor(u0)), int(np.floor(v0)), int(np.ceil(u1)) + 1, int(np.ceil(v1)) + 1)
    points = depth_points(depth, intrinsics, region, stride)
    points = points[np.linalg.norm(points - centre, axis=1) <= radius]
    return voxel_downsample(points, voxel)


def coarser_model(model: HeadModel, voxel: float, normal_neighbours: int = 10) -> HeadModel:
    """The same model on a coarser voxel grid (fewer points: DO's feature has two entries per point)."""
    points = voxel_downsample(model.points, voxel)
    if len(points) < 3:
        raise BadInput(f"a {voxel} m grid leaves {len(points)} model points")
    normals = estimate_normals(points, normal_neighbours, viewpoint=-model.centroid)
    return HeadModel(points, normals, model.mouth, model.landmarks, model.centroid)
