"""The portion-control paper's 3D estimator: the volume of the food on the spoon (Sec. 3.2).

From the spoon camera's depth frame: the point cloud, cropped to a cylinder around the spoon head
(Eq. 6), decimated, merged with the empty spoon's cloud pcd_init (captured once, when the spoon is
picked up), meshed by Delaunay triangulation, and the mesh's volume compared with V_d (Eq. 7).

Which volume. A 3D Delaunay of the merged cloud (what scipy, trimesh or open3d give) fills its convex
hull. The paper's skimmer is flat, so the hull of "empty skimmer + food" is the food. A spoon is a
bowl: its empty hull already holds the bowl's cavity up to the rim, and food lying below the rim does
not grow the hull at all (``VolumeMethod.CONVEX_HULL`` is kept to show it; tests/test_vision_portion.py
measures it). So the default, ``HEIGHT_FIELD``, meshes the same merged cloud in the spoon's own
plane: a 2D Delaunay over the cylinder's cross-section, each vertex carrying the food's height above
the empty spoon's surface (current top surface minus pcd_init's surface there, the empty spoon's
rim closing the mesh at zero). Its volume is the exact integral of that piecewise-linear surface:
for each triangle, its area times the mean of its three heights.

Decimation keeps, per cell of a grid in the spoon's plane, the highest point: the top surface the
camera sees, about a thousand points for a spoon at 1 mm cells whatever the camera's resolution.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import ConvexHull, Delaunay, QhullError

from feedd.drivers.protocol import FloatArray, Intrinsics
from feedd.errors import BadInput
from feedd.vision.geometry import MAX_VALID_DEPTH, MIN_VALID_DEPTH

CM3_PER_M3 = 1e6


class VolumeMethod(StrEnum):
    HEIGHT_FIELD = "height_field"  # 2D Delaunay in the spoon's plane: right for a bowl-shaped spoon
    CONVEX_HULL = "convex_hull"  # 3D Delaunay / hull of the merged cloud, minus the empty hull


@dataclass(frozen=True)
class Cylinder:
    """Eq. 6's static region around the spoon head, in the camera's optical frame (m).

    ``axis`` is the spoon's up normal (the side the food is on); the cylinder spans ``height / 2``
    either side of ``center`` along it.
    """

    center: tuple[float, float, float]
    axis: tuple[float, float, float]
    radius: float
    height: float

    def __post_init__(self) -> None:
        values = (*self.center, *self.axis, self.radius, self.height)
        if not all(math.isfinite(v) for v in values):
            raise BadInput("cylinder values must be finite numbers")
        if self.radius <= 0.0 or self.height <= 0.0:
            raise BadInput(f"cylinder radius and height must be > 0, got {self.radius}, {self.height}")
        if math.hypot(*self.axis) < 1e-9:
            raise BadInput("cylinder axis must not be zero")

    def frame(self) -> tuple[FloatArray, FloatArray]:
        """The cylinder's centre and a rotation whose columns are (in-plane s, in-plane t, axis)."""
        axis = np.asarray(self.axis, dtype=np.float64)
        axis = axis / np.linalg.norm(axis)
        helper = np.array([1.0, 0.0, 0.0]) if abs(axis[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        s = np.cross(axis, helper)
        s /= np.linalg.norm(s)
        t = np.cross(axis, s)
        return np.asarray(self.center, dtype=np.float64), np.column_stack([s, t, axis])


def cylinder_in_camera(
    center_in_tool: tuple[float, float, float],
    axis_in_tool: tuple[float, float, float],
    radius: float,
    height: float,
    camera_in_tool: FloatArray,
) -> Cylinder:
    """The cylinder given in the tool (spoon) frame, expressed in the camera's optical frame.

    ``camera_in_tool`` is the 4x4 pose of the optical frame in the tool frame: it is fixed, since the
    camera rides on the hand that holds the spoon.
    """
    pose = np.asarray(camera_in_tool, dtype=np.float64)
    if pose.shape != (4, 4) or not np.all(np.isfinite(pose)):
        raise BadInput("camera_in_tool must be a finite 4x4 pose")
    rotation, origin = pose[:3, :3], pose[:3, 3]
    center = (np.asarray(center_in_tool, dtype=np.float64) - origin) @ rotation
    axis = np.asarray(axis_in_tool, dtype=np.float64) @ rotation
    return Cylinder(
        (float(center[0]), float(center[1]), float(center[2])),
        (float(axis[0]), float(axis[1]), float(axis[2])),
        radius,
        height,
    )


@dataclass(frozen=True)
class VolumeParams:
    # Side of the decimation grid's cells in the spoon's plane. 1 mm: about the spoon camera's pixel at
    # 160x120 and 9 cm, a thousand cells over a 4 cm x 3 cm bowl.
    cell_m: float = 0.001
    # Decimation of the depth image before deprojection (a RealSense "decimation filter"): every n-th
    # pixel in each direction. 0 picks n so that one pixel spans about one cell at the spoon.
    pixel_stride: int = 0
    method: VolumeMethod = VolumeMethod.HEIGHT_FIELD
    # Fewer points than this in the cylinder (empty spoon or a frame) is no usable depth.
    min_points: int = 30
    min_depth_m: float = MIN_VALID_DEPTH
    max_depth_m: float = MAX_VALID_DEPTH

    def __post_init__(self) -> None:
        if not (math.isfinite(self.cell_m) and self.cell_m > 0.0):
            raise BadInput(f"cell_m must be > 0, got {self.cell_m}")
        if self.pixel_stride < 0:
            raise BadInput(f"pixel_stride must be >= 0, got {self.pixel_stride}")


def auto_stride(cylinder: Cylinder, intrinsics: Intrinsics, cell_m: float) -> int:
    """The pixel stride at which one pixel spans about one decimation cell at the cylinder's centre."""
    distance = max(float(np.linalg.norm(cylinder.center)), MIN_VALID_DEPTH)
    pixel_m = distance / max(intrinsics.fx, intrinsics.fy)
    return max(1, int(cell_m / pixel_m))


def pixel_box(cylinder: Cylinder, intrinsics: Intrinsics, margin_px: int = 2) -> tuple[int, int, int, int]:
    """x0, y0, x1, y1 (exclusive) of the pixels the cylinder can appear in: only those are deprojected.

    The whole image if part of the cylinder is at or behind the camera plane.
    """
    center, rotation = cylinder.frame()
    angles = np.linspace(0.0, 2.0 * math.pi, 48, endpoint=False)
    ring = cylinder.radius * (
        np.cos(angles)[:, np.newaxis] * rotation[:, 0] + np.sin(angles)[:, np.newaxis] * rotation[:, 1]
    )
    half = 0.5 * cylinder.height * rotation[:, 2]
    corners = np.concatenate([center + ring + half, center + ring - half])
    if np.any(corners[:, 2] <= MIN_VALID_DEPTH):
        return 0, 0, intrinsics.width, intrinsics.height
    u = intrinsics.fx * corners[:, 0] / corners[:, 2] + intrinsics.cx
    v = intrinsics.fy * corners[:, 1] / corners[:, 2] + intrinsics.cy
    x0 = max(0, math.floor(u.min()) - margin_px)
    y0 = max(0, math.floor(v.min()) - margin_px)
    x1 = min(intrinsics.width, math.ceil(u.max()) + 1 + margin_px)
    y1 = min(intrinsics.height, math.ceil(v.max()) + 1 + margin_px)
    return x0, y0, max(x0, x1), max(y0, y1)


def spoon_cloud(
    depth: NDArray[np.float32],
    intrinsics: Intrinsics,
    box: tuple[int, int, int, int] | None = None,
    *,
    stride: int = 1,
    min_depth_m: float = MIN_VALID_DEPTH,
    max_depth_m: float = MAX_VALID_DEPTH,
) -> FloatArray:
    """(N, 3) points in the optical frame from every ``stride``-th valid depth pixel inside ``box``
    (x0, y0, x1, y1)."""
    if not isinstance(depth, np.ndarray) or depth.ndim != 2:
        raise BadInput(
            f"expected an HxW depth image, got {getattr(depth, 'shape', type(depth))}", code="bad_depth"
        )
    if depth.shape != (intrinsics.height, intrinsics.width):
        raise BadInput(
            f"depth image is {depth.shape[1]}x{depth.shape[0]}, intrinsics say "
            f"{intrinsics.width}x{intrinsics.height}",
            code="bad_depth",
        )
    x0, y0, x1, y1 = box if box is not None else (0, 0, intrinsics.width, intrinsics.height)
    step = max(1, stride)
    z = np.asarray(depth[y0:y1:step, x0:x1:step], dtype=np.float64)
    valid = np.isfinite(z) & (z >= min_depth_m) & (z <= max_depth_m)
    rows, cols = np.nonzero(valid)
    zs = z[rows, cols]
    xs = (cols * step + x0 - intrinsics.cx) * zs / intrinsics.fx
    ys = (rows * step + y0 - intrinsics.cy) * zs / intrinsics.fy
    return np.column_stack([xs, ys, zs])


def to_cylinder_frame(cloud: FloatArray, cylinder: Cylinder) -> FloatArray:
    """Points as (s, t, h): in-plane coordinates and height along the axis, from the cylinder's centre."""
    center, rotation = cylinder.frame()
    return (np.asarray(cloud, dtype=np.float64) - center) @ rotation


def crop_cylinder(cloud: FloatArray, cylinder: Cylinder) -> FloatArray:
    """Eq. 6: the optical-frame points within ``radius`` of the axis and ``height / 2`` of the centre
    along it, returned in the cylinder's frame (s, t, h), where the rest of the estimate works."""
    local = to_cylinder_frame(cloud, cylinder)
    keep = (local[:, 0] ** 2 + local[:, 1] ** 2 <= cylinder.radius**2) & (
        np.abs(local[:, 2]) <= 0.5 * cylinder.height
    )
    return local[keep]


def decimate_top(local: FloatArray, cell_m: float) -> FloatArray:
    """The highest point of each cell of a grid in the spoon's plane (the surface the camera sees)."""
    if local.shape[0] == 0:
        return local
    cells = np.floor(local[:, :2] / cell_m).astype(np.int64)
    cells -= cells.min(axis=0)
    key = cells[:, 0] * (int(cells[:, 1].max()) + 1) + cells[:, 1]
    order = np.lexsort((local[:, 2], key))
    sorted_key = key[order]
    last = np.ones(sorted_key.size, dtype=bool)
    last[:-1] = sorted_key[1:] != sorted_key[:-1]
    return local[order[last]]


def _interpolate_on(triangulation: Delaunay, heights: FloatArray, points: FloatArray) -> FloatArray:
    """Linear interpolation of per-vertex ``heights`` at 2D ``points``; NaN outside the triangulation."""
    simplex = triangulation.find_simplex(points)
    inside = simplex >= 0
    out = np.full(points.shape[0], np.nan)
    if not np.any(inside):
        return out
    transform = triangulation.transform[simplex[inside]]
    delta = points[inside] - transform[:, 2]
    bary = np.einsum("ijk,ik->ij", transform[:, :2], delta)
    weights = np.column_stack([bary, 1.0 - bary.sum(axis=1)])
    vertices = triangulation.simplices[simplex[inside]]
    out[inside] = np.sum(heights[vertices] * weights, axis=1)
    return out


def mesh_volume(plane_points: FloatArray, heights: FloatArray) -> float:
    """Volume (m^3) under a piecewise-linear surface: a 2D Delaunay of the points, each triangle's
    area times the mean of its vertices' heights. 0 for fewer than three points or a degenerate set."""
    if plane_points.shape[0] < 3:
        return 0.0
    try:
        triangulation = Delaunay(plane_points)
    except QhullError:
        return 0.0
    corners = plane_points[triangulation.simplices]
    edge_a = corners[:, 1] - corners[:, 0]
    edge_b = corners[:, 2] - corners[:, 0]
    areas = 0.5 * np.abs(edge_a[:, 0] * edge_b[:, 1] - edge_a[:, 1] * edge_b[:, 0])
    return float(np.sum(areas * heights[triangulation.simplices].mean(axis=1)))


def hull_volume(points: FloatArray) -> float:
    """Volume (m^3) of the convex hull (= the 3D Delaunay tetrahedra) of ``points``; 0 if degenerate."""
    if points.shape[0] < 4:
        return 0.0
    try:
        return float(ConvexHull(points).volume)
    except QhullError:
        return 0.0


@dataclass(frozen=True, eq=False)
class EmptySpoonCloud:
    """pcd'_init: the empty spoon's cloud cropped and decimated, and what each frame compares with."""

    cylinder: Cylinder
    intrinsics: Intrinsics
    box: tuple[int, int, int, int]
    stride: int
    points: FloatArray  # (N, 3) decimated, in the cylinder's frame (s, t, h)
    surface: Delaunay  # the empty spoon's surface over the plane, for its height under each point
    rim: FloatArray  # (M, 2) the surface's outline in the plane: where the food mesh closes at zero
    hull_volume_m3: float  # its convex hull, for VolumeMethod.CONVEX_HULL
    params: VolumeParams


def empty_spoon_cloud(
    depth: NDArray[np.float32], intrinsics: Intrinsics, cylinder: Cylinder, params: VolumeParams | None = None
) -> EmptySpoonCloud:
    """pcd_init from a depth frame of the empty spoon, cropped and decimated.

    Raises BadInput (code ``no_spoon_depth``) when too few depth points fall in the cylinder.
    """
    params = params or VolumeParams()
    box = pixel_box(cylinder, intrinsics)
    stride = params.pixel_stride or auto_stride(cylinder, intrinsics, params.cell_m)
    cloud = spoon_cloud(
        depth, intrinsics, box, stride=stride, min_depth_m=params.min_depth_m, max_depth_m=params.max_depth_m
    )
    local = decimate_top(crop_cylinder(cloud, cylinder), params.cell_m)
    if local.shape[0] < max(params.min_points, 3):
        raise BadInput(
            f"the empty spoon's depth has {local.shape[0]} points in the spoon cylinder, need "
            f"{params.min_points}: is the spoon in view and the cylinder where its head is?",
            code="no_spoon_depth",
        )
    try:
        surface = Delaunay(local[:, :2])
        rim_index = ConvexHull(local[:, :2]).vertices
    except QhullError as exc:
        raise BadInput(
            "the empty spoon's depth points are degenerate (all on a line)", code="no_spoon_depth"
        ) from exc
    return EmptySpoonCloud(
        cylinder=cylinder,
        intrinsics=intrinsics,
        box=box,
        stride=stride,
        points=local,
        surface=surface,
        rim=local[rim_index, :2],
        hull_volume_m3=hull_volume(local),
        params=params,
    )


def frame_points(depth: NDArray[np.float32], empty: EmptySpoonCloud) -> FloatArray:
    """pcd'_t: this frame's cloud cropped to the cylinder and decimated, in the cylinder's frame."""
    p = empty.params
    cloud = spoon_cloud(
        depth,
        empty.intrinsics,
        empty.box,
        stride=empty.stride,
        min_depth_m=p.min_depth_m,
        max_depth_m=p.max_depth_m,
    )
    return decimate_top(crop_cylinder(cloud, empty.cylinder), p.cell_m)


def food_volume(depth: NDArray[np.float32], empty: EmptySpoonCloud) -> float:
    """V_t in cm^3: the food on the spoon in this depth frame, measured against pcd_init.

    Raises BadInput (code ``no_spoon_depth``) when the frame has too few points in the cylinder.
    """
    local = frame_points(depth, empty)
    if local.shape[0] < empty.params.min_points:
        raise BadInput(
            f"the depth frame has {local.shape[0]} points in the spoon cylinder, "
            f"need {empty.params.min_points}",
            code="no_spoon_depth",
        )
    if empty.params.method is VolumeMethod.CONVEX_HULL:
        merged = np.concatenate([local, empty.points])
        return max(0.0, hull_volume(merged) - empty.hull_volume_m3) * CM3_PER_M3
    # Heights above the empty spoon; points off the empty spoon's outline are not over the spoon.
    food_height = local[:, 2] - _interpolate_on(empty.surface, empty.points[:, 2], local[:, :2])
    over_spoon = np.isfinite(food_height)
    plane = np.concatenate([local[over_spoon, :2], empty.rim])
    heights = np.concatenate([food_height[over_spoon], np.zeros(empty.rim.shape[0])])
    # Depth noise is signed, so it is summed as is; only the total is kept >= 0.
    return max(0.0, mesh_volume(plane, heights)) * CM3_PER_M3


def volume_reached(food_volume_cm3: float, target_volume_cm3: float) -> bool:
    """Eq. 7, C_3D: the scoop has the target when V_t >= V_d."""
    return food_volume_cm3 >= target_volume_cm3
