"""Cup detection (the drinking paper, Cup Detection): a colour classifier on the workspace camera.

The RGB image goes to HSV; the pixels of the cup's taught hue make a mask, dilated then eroded (a
closing, which fills the gaps the drink and the rim's shading leave); the largest blob is the cup.
Its pixels' depth gives 3-D points in the base frame; the highest of them are the rim band, and the
rim's height is read there. The axis is the centre of a circle fitted to the band: the band's mean is
not, because a camera that looks down at a slant sees more of the near wall's outside than of the far
wall's inside (in the sim the mean sat 6-14 mm toward the camera, enough to push the cup over as the
fingers closed).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from feedd.drivers.protocol import FloatArray, Frame
from feedd.errors import BadInput
from feedd.vision.geometry import MAX_VALID_DEPTH, MIN_VALID_DEPTH, camera_to_base, deproject


@dataclass(frozen=True)
class CupColour:
    """The taught cup's colour as an OpenCV HSV box (H 0-179, S and V 0-255)."""

    hue: tuple[int, int] = (140, 170)  # magenta
    saturation: tuple[int, int] = (90, 255)
    value: tuple[int, int] = (60, 255)


@dataclass(frozen=True)
class CupParams:
    colour: CupColour = CupColour()
    kernel_px: int = 5  # the closing's structuring element
    min_pixels: int = 60  # a smaller blob is not the cup (a 7.6 cm cup at 0.8 m is ~900 px at 480x360)
    rim_band_m: float = 0.012  # points this close below the highest are the rim
    # A fitted rim radius outside this range is not a cup's rim (too few or too straight a band): the
    # band's mean is used instead.
    rim_radius_m: tuple[float, float] = (0.015, 0.08)


@dataclass(frozen=True, eq=False)
class CupSighting:
    axis_top: FloatArray  # m, base frame: the rim's centre (on the cup's axis, at the rim's height)
    pixels: int
    bbox_px: tuple[int, int, int, int]  # x, y, w, h
    centroid_px: tuple[float, float]
    stamp: float


def cup_mask(rgb: np.ndarray, params: CupParams | None = None) -> np.ndarray:
    """The closed colour mask (uint8 0/255) of the cup's hue."""
    params = params or CupParams()
    hsv = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2HSV)
    c = params.colour
    lower = np.array([c.hue[0], c.saturation[0], c.value[0]], dtype=np.uint8)
    upper = np.array([c.hue[1], c.saturation[1], c.value[1]], dtype=np.uint8)
    mask = cv2.inRange(hsv, lower, upper)
    kernel = np.ones((params.kernel_px, params.kernel_px), np.uint8)
    mask = cv2.dilate(mask, kernel)
    result: np.ndarray = cv2.erode(mask, kernel)
    return result


def fit_circle(points: FloatArray) -> tuple[FloatArray, float] | None:
    """The least-squares circle (centre, radius) through 2-D ``points`` (Kasa's algebraic fit: linear,
    no start needed), or None for fewer than 3 points or points on a line."""
    points = np.asarray(points, dtype=np.float64)
    if len(points) < 3:
        return None
    # |p - c|^2 = r^2  <=>  2 p.c + (r^2 - |c|^2) = |p|^2: linear in (c, r^2 - |c|^2)
    design = np.column_stack([2.0 * points, np.ones(len(points))])
    target = np.sum(points**2, axis=1)
    solution, _, rank, _ = np.linalg.lstsq(design, target, rcond=None)
    if rank < 3:
        return None
    centre = solution[:2]
    squared = float(solution[2] + centre @ centre)
    if squared <= 0.0:
        return None
    return centre, float(np.sqrt(squared))


def rim_axis(rim_xy: FloatArray, radius_range: tuple[float, float]) -> FloatArray:
    """Where the cup's axis crosses the rim band (x, y): the fitted circle's centre when its radius is a
    rim's, else the band's mean."""
    fitted = fit_circle(rim_xy)
    if fitted is not None and radius_range[0] <= fitted[1] <= radius_range[1]:
        return fitted[0]
    mean: FloatArray = np.mean(np.asarray(rim_xy, dtype=np.float64), axis=0)
    return mean


def find_cup(frame: Frame, params: CupParams | None = None) -> CupSighting | None:
    """The cup in a workspace RGB-D frame, or None when no blob of its colour is big enough."""
    params = params or CupParams()
    if frame.depth is None:
        raise BadInput("cup detection needs a depth camera; this frame has no depth")
    mask = cup_mask(frame.rgb, params)
    count, labels, stats, centroids = cv2.connectedComponentsWithStats(mask, connectivity=8)
    if count <= 1:
        return None
    best = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    area = int(stats[best, cv2.CC_STAT_AREA])
    if area < params.min_pixels:
        return None
    vs, us = np.nonzero(labels == best)
    depth = frame.depth[vs, us].astype(np.float64)
    valid = np.isfinite(depth) & (depth > MIN_VALID_DEPTH) & (depth < MAX_VALID_DEPTH)
    if np.count_nonzero(valid) < params.min_pixels // 2:
        return None
    pixels = np.stack([us[valid], vs[valid]], axis=1).astype(np.float64)
    points = camera_to_base(deproject(pixels, depth[valid], frame.intrinsics), frame.camera_pose)
    top = float(np.max(points[:, 2]))
    rim = points[points[:, 2] > top - params.rim_band_m]
    xy = rim_axis(rim[:, :2], params.rim_radius_m)
    centre = np.array([xy[0], xy[1], float(np.median(rim[:, 2]))])
    x, y, w, h = (int(v) for v in stats[best, :4])
    return CupSighting(
        axis_top=centre,
        pixels=area,
        bbox_px=(x, y, w, h),
        centroid_px=(float(centroids[best][0]), float(centroids[best][1])),
        stamp=frame.stamp,
    )
