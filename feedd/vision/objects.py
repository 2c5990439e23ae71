"""Objects standing on the table, found in one RGB-D frame: what "give me the red jar" can mean.

The speech paper segments the described object with a referring-segmentation network. Here the
workspace is a table seen from above, so depth does the cutting and colour and shape do the naming:

1. fit the table plane to the depth (RANSAC, then least squares on its inliers);
2. keep what stands on it: pixels between ``min_height`` and ``max_height`` above the plane, in
   connected blobs of a plausible size that do not touch the image border (a partly seen thing is
   not measured);
3. per blob, the colour names its pixels show (HSV ranges), the colour of its top, its footprint
   (length, width) and height in metres, how flat its top is, and from those a class guess;
4. its 3-D centre in the camera's optical frame: the mean of its top points dropped onto the
   plane, raised by half its height (the centre of the bounding volume, whatever side the camera
   sees it from).

Everything is arrays in, dataclasses out; nothing here knows the sim.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Final, Literal

import cv2
import numpy as np
from numpy.typing import NDArray

from feedd.drivers.protocol import FloatArray, Intrinsics
from feedd.vision.geometry import MAX_VALID_DEPTH, MIN_VALID_DEPTH, pixel_ray

ObjectClass = Literal["jar", "bottle", "thermometer", "apple", "bread", "bowl", "cup", "object"]
COLOUR_NAMES: Final = ("red", "brown", "yellow", "green", "blue", "white", "grey")


@dataclass(frozen=True)
class HueBand:
    """OpenCV HSV: H in 0-179, S and V in 0-255. A chromatic colour needs this much saturation."""

    name: str
    hue_low: int
    hue_high: int  # inclusive; red wraps, so it has two bands
    min_saturation: int = 90
    min_value: int = 40


# Bands fitted to the sim's objects under its light; a real camera needs its own (white balance).
HUE_BANDS: Final = (
    HueBand("red", 0, 5),
    HueBand("red", 168, 179),
    HueBand("brown", 6, 21),
    HueBand("yellow", 22, 34),
    HueBand("green", 35, 85),
    HueBand("blue", 95, 130),
)
_ACHROMATIC_SATURATION = 50  # below this a pixel is white or grey, whatever its hue
_WHITE_VALUE = 185  # V at or above: white; below: grey


@dataclass(frozen=True)
class TablePlane:
    """n . p = offset in the optical frame, n unit and pointing toward the camera (height > 0 above)."""

    normal: FloatArray
    offset: float
    inlier_fraction: float
    rms: float  # m, of the inliers

    def height(self, points: FloatArray) -> FloatArray:
        return np.asarray(points) @ self.normal - self.offset


@dataclass(frozen=True)
class SegmentationSettings:
    min_height: float = 0.005  # m above the plane: a thermometer lying flat is 12 mm
    max_height: float = 0.25  # m: taller is the arm or the person, not an object on the table
    min_area_px: int = 60
    max_footprint: float = 0.25  # m: longer is not something a hand takes
    plane_inlier_distance: float = 0.004  # m
    plane_iterations: int = 60
    plane_sample: int = 3000  # pixels the RANSAC draws from
    colour_min_fraction: float = 0.12  # of a blob's pixels, for a colour to be named


@dataclass(frozen=True)
class ObjectCandidate:
    """One thing standing on the table, as the camera sees it."""

    label: int  # its number in the label image
    pixel_centroid: tuple[float, float]  # (u, v)
    bbox: tuple[int, int, int, int]  # x, y, width, height (px)
    area_px: int
    colours: tuple[str, ...]  # most frequent first, each at least colour_min_fraction of the blob
    top_colour: str  # the colour of its highest part (a jar's cover)
    height: float  # m above the table
    length: float  # m: footprint's long side on the table plane
    width: float  # m: footprint's short side
    flat_top: float  # fraction of its pixels within 6 mm of its top: a jar's lid ~1, an apple less
    circularity: float  # 4 pi area / perimeter^2 of the image contour
    kind: ObjectClass
    centre_in_camera: FloatArray  # m, optical frame: centre of the bounding volume
    # Unit vector along the footprint's long side on the table, optical frame (the fingers close
    # across it); None when not measured.
    long_axis_in_camera: FloatArray | None = None


@dataclass(frozen=True)
class Segmentation:
    plane: TablePlane
    candidates: tuple[ObjectCandidate, ...]
    labels: NDArray[np.int32]  # per pixel: candidate label, 0 for none


def deproject_image(
    depth: NDArray[np.float32], intrinsics: Intrinsics
) -> tuple[FloatArray, NDArray[np.bool_]]:
    """Optical-frame point of every pixel (H, W, 3) and where the depth is a reading."""
    height, width = depth.shape
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    z = depth.astype(np.float64)
    valid = np.isfinite(z) & (z > MIN_VALID_DEPTH) & (z < MAX_VALID_DEPTH)
    points = pixel_ray(np.stack([u, v], axis=-1), intrinsics) * np.where(valid, z, 0.0)[..., np.newaxis]
    return points, valid


def fit_table_plane(
    points: FloatArray,
    valid: NDArray[np.bool_],
    settings: SegmentationSettings = SegmentationSettings(),
    rng: np.random.Generator | None = None,
) -> TablePlane:
    """The dominant plane of the image (RANSAC on a sample, least squares on the inliers).

    The lower half of a tilted view is the table nearest the camera, so the sample is drawn from
    there when it holds enough readings; an overhead view is mostly table anyway.
    """
    generator = rng if rng is not None else np.random.default_rng(0)
    rows = points.shape[0]
    lower = valid.copy()
    lower[: rows // 2] = False
    pool = points[lower] if np.count_nonzero(lower) >= 500 else points[valid]
    if len(pool) < 50:
        raise ValueError("too few depth readings to find the table")
    sample = pool[generator.choice(len(pool), size=min(settings.plane_sample, len(pool)), replace=False)]
    best_inliers: NDArray[np.bool_] | None = None
    for _ in range(settings.plane_iterations):
        a, b, c = sample[generator.choice(len(sample), size=3, replace=False)]
        normal = np.cross(b - a, c - a)
        norm = float(np.linalg.norm(normal))
        if norm < 1e-9:
            continue
        normal /= norm
        inliers = np.abs((sample - a) @ normal) < settings.plane_inlier_distance
        if best_inliers is None or np.count_nonzero(inliers) > np.count_nonzero(best_inliers):
            best_inliers = inliers
    if best_inliers is None or np.count_nonzero(best_inliers) < 3:
        raise ValueError("no plane found in the depth")
    normal, offset = _least_squares_plane(sample[best_inliers])
    # Refit on every reading near that plane: the sample's plane is good to a millimetre or two.
    everything = points[valid]
    near = np.abs(everything @ normal - offset) < settings.plane_inlier_distance
    normal, offset = _least_squares_plane(everything[near])
    residual = everything[near] @ normal - offset
    return TablePlane(
        normal=normal,
        offset=offset,
        inlier_fraction=float(np.count_nonzero(near)) / max(len(everything), 1),
        rms=float(np.sqrt(np.mean(residual**2))),
    )


def _least_squares_plane(points: FloatArray) -> tuple[FloatArray, float]:
    centroid = points.mean(axis=0)
    _, _, vt = np.linalg.svd(points - centroid, full_matrices=False)
    normal = vt[2]
    if normal @ centroid > 0:  # the camera is at the origin: point the normal toward it
        normal = -normal
    return normal, float(normal @ centroid)


def colour_names(rgb: NDArray[np.uint8]) -> NDArray[np.int8]:
    """Index into COLOUR_NAMES per pixel (-1: none), from the HSV bands."""
    hsv = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2HSV)
    h, s, v = hsv[..., 0], hsv[..., 1], hsv[..., 2]
    out = np.full(h.shape, -1, dtype=np.int8)
    for band in HUE_BANDS:
        mask = cv2.inRange(
            hsv, (band.hue_low, band.min_saturation, band.min_value), (band.hue_high, 255, 255)
        ).astype(bool)
        out[mask] = COLOUR_NAMES.index(band.name)
    achromatic = s < _ACHROMATIC_SATURATION
    out[achromatic & (v >= _WHITE_VALUE)] = COLOUR_NAMES.index("white")
    out[achromatic & (v < _WHITE_VALUE) & (v >= 40)] = COLOUR_NAMES.index("grey")
    return out


def segment_objects(
    rgb: NDArray[np.uint8],
    depth: NDArray[np.float32],
    intrinsics: Intrinsics,
    settings: SegmentationSettings = SegmentationSettings(),
) -> Segmentation:
    """The objects standing on the table in one RGB-D frame (see the module's docstring)."""
    if rgb.shape[:2] != depth.shape:
        raise ValueError(f"colour {rgb.shape[:2]} and depth {depth.shape} differ in size")
    points, valid = deproject_image(depth, intrinsics)
    plane = fit_table_plane(points, valid, settings)
    heights = np.where(valid, plane.height(points), 0.0)
    standing = valid & (heights > settings.min_height) & (heights < settings.max_height + 0.05)
    mask = cv2.morphologyEx(standing.astype(np.uint8), cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
    count, labels, stats, centroids = cv2.connectedComponentsWithStats(mask, connectivity=8)
    colours = colour_names(rgb)
    rows, cols = depth.shape
    candidates: list[ObjectCandidate] = []
    kept = np.zeros_like(labels)
    for label in range(1, count):
        x, y, w, h, area = (int(v) for v in stats[label])
        if area < settings.min_area_px or x == 0 or y == 0 or x + w >= cols or y + h >= rows:
            continue
        blob = labels == label
        candidate = _describe_blob(
            label, blob, points, heights, colours, plane, settings, (x, y, w, h), area, centroids[label]
        )
        if candidate is not None:
            candidates.append(candidate)
            kept[blob] = label
    return Segmentation(plane, tuple(candidates), kept.astype(np.int32))


def _describe_blob(
    label: int,
    blob: NDArray[np.bool_],
    points: FloatArray,
    heights: FloatArray,
    colours: NDArray[np.int8],
    plane: TablePlane,
    settings: SegmentationSettings,
    bbox: tuple[int, int, int, int],
    area: int,
    centroid: NDArray[np.float64],
) -> ObjectCandidate | None:
    blob_heights = heights[blob]
    top = float(np.percentile(blob_heights, 98))
    if top > settings.max_height:
        return None
    blob_points = points[blob]
    on_plane = blob_points - np.outer(plane.height(blob_points), plane.normal)
    # Footprint: the blob's points dropped onto the table, measured along their principal axes.
    flat, plane_axes = _plane_coordinates(on_plane, plane.normal)
    centred = flat - flat.mean(axis=0)
    _, _, axes = np.linalg.svd(centred, full_matrices=False)
    spans = centred @ axes.T
    extent = np.percentile(spans, 99, axis=0) - np.percentile(spans, 1, axis=0)
    length, width = float(max(extent)), float(min(extent))
    long_2d = axes[int(np.argmax(extent))]
    long_axis = long_2d[0] * plane_axes[0] + long_2d[1] * plane_axes[1]
    if length > settings.max_footprint:
        return None
    high = blob_heights > 0.6 * top
    centre_on_plane = on_plane[high].mean(axis=0)
    centre = centre_on_plane + plane.normal * (top / 2)
    names = colours[blob]
    named = names[names >= 0]
    counts = np.bincount(named.astype(np.int64), minlength=len(COLOUR_NAMES)) if named.size else None
    listed: tuple[str, ...] = ()
    if counts is not None:
        order = np.argsort(-counts, kind="stable")
        listed = tuple(
            COLOUR_NAMES[i] for i in order if counts[i] >= settings.colour_min_fraction * blob_heights.size
        )
    top_names = names[high & (names >= 0)]
    top_colour = (
        COLOUR_NAMES[int(np.bincount(top_names.astype(np.int64)).argmax())]
        if top_names.size
        else (listed[0] if listed else "")
    )
    flat_top = float(np.count_nonzero(blob_heights > top - 0.006)) / blob_heights.size
    contours, _ = cv2.findContours(blob.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    perimeter = max(cv2.arcLength(max(contours, key=cv2.contourArea), True), 1.0)
    circularity = float(4 * math.pi * area / perimeter**2)
    kind = classify(top, length, width, flat_top, listed)
    return ObjectCandidate(
        label=label,
        pixel_centroid=(float(centroid[0]), float(centroid[1])),
        bbox=bbox,
        area_px=area,
        colours=listed,
        top_colour=top_colour,
        height=top,
        length=length,
        width=width,
        flat_top=flat_top,
        circularity=circularity,
        kind=kind,
        centre_in_camera=centre,
        long_axis_in_camera=long_axis / float(np.linalg.norm(long_axis)),
    )


def _plane_coordinates(
    points: FloatArray, normal: FloatArray
) -> tuple[FloatArray, tuple[FloatArray, FloatArray]]:
    """2-D coordinates of points on the plane, and the plane's two axes (optical frame)."""
    helper = np.array([1.0, 0.0, 0.0]) if abs(normal[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    first = np.cross(normal, helper)
    first /= np.linalg.norm(first)
    second = np.cross(normal, first)
    return np.stack([points @ first, points @ second], axis=-1), (first, second)


def classify(
    height: float, length: float, width: float, flat_top: float, colours: tuple[str, ...]
) -> ObjectClass:
    """A class guess from size and shape (metres) and colour; "object" when nothing fits.

    Thresholds are for things of a household's size: a bowl is wide and low, a bottle tall, a
    thermometer a thin stick, bread a low slab, a cup round and hollow, an apple round with a domed
    top, a jar round with a flat lid.
    """
    elongation = length / max(width, 1e-3)
    if elongation > 3.0 and height < 0.04:
        return "thermometer"
    if height >= 0.11 and length < 0.09:  # narrow: a wide tall blob is not one (liquid poured in)
        return "bottle"
    if length >= 0.08 and height < 0.07 and elongation < 1.4 and flat_top < 0.5:
        return "bowl"
    if height < 0.045 and elongation < 3.0 and "brown" in colours[:1]:
        return "bread"
    if elongation < 1.4 and 0.085 <= height < 0.13 and flat_top < 0.3:
        return "cup"  # round, a hand tall, hollow: its rim stands above what is inside
    if elongation < 1.4 and 0.03 <= height < 0.11:
        return "jar" if flat_top >= 0.45 else "apple"
    return "object"
