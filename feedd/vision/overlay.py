"""Drawings for the caregiver dashboard: what the perception saw, on top of the frame it saw it in.

Every function returns a new RGB array and leaves its input untouched. Colours are RGB.
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np
from numpy.typing import NDArray

from feedd.vision.face import FaceBox
from feedd.vision.mouth_depth import MouthMethod, face_plane_pixels
from feedd.vision.mouth_finder import MouthEstimate
from feedd.vision.spoon import SpoonCalibration, SpoonCheck, food_mask

GREEN = (40, 200, 80)  # measured directly
AMBER = (240, 170, 20)  # inferred (mouth occluded) or not enough food yet
RED = (220, 50, 50)
GREY = (170, 170, 170)
WHITE = (255, 255, 255)
FOOD = (255, 120, 0)

_FONT = cv2.FONT_HERSHEY_SIMPLEX


Colour = tuple[int, int, int]


def _label(image: NDArray[np.uint8], text: str, origin: tuple[int, int], colour: Colour) -> None:
    scale = max(0.35, image.shape[1] / 1400.0)
    (w, h), base = cv2.getTextSize(text, _FONT, scale, 1)
    x, y = origin
    x = int(np.clip(x, 0, max(0, image.shape[1] - w - 2)))
    y = int(np.clip(y, h + 2, image.shape[0] - base - 1))
    cv2.rectangle(image, (x - 1, y - h - 2), (x + w + 1, y + base), (0, 0, 0), -1)
    cv2.putText(image, text, (x, y), _FONT, scale, colour, 1, cv2.LINE_AA)


def _point(pixel: tuple[float, float]) -> tuple[int, int]:
    return round(pixel[0]), round(pixel[1])


def draw_mouth_overlay(
    rgb: NDArray[np.uint8],
    estimate: MouthEstimate | None,
    *,
    age: float | None = None,
    other_faces: Sequence[FaceBox] = (),
) -> NDArray[np.uint8]:
    """The face box, the mouth and how its depth was found, on a scene frame."""
    out = rgb.copy()
    for face in other_faces:
        cv2.rectangle(out, (face.x, face.y), (face.x + face.width, face.y + face.height), GREY, 1)
    if estimate is None:
        _label(out, "no face", (8, 20), RED)
        return out
    face = estimate.face
    colour = GREEN if estimate.method is MouthMethod.DEPTH else AMBER
    thickness = max(1, out.shape[1] // 320)
    cv2.rectangle(out, (face.x, face.y), (face.x + face.width, face.y + face.height), colour, thickness)
    if estimate.method is MouthMethod.PLANE:
        # Show the three points the depth came from, so an observer can see why.
        for pixel in face_plane_pixels(face):
            cv2.circle(out, _point(pixel), max(2, face.width // 40), AMBER, -1)
    mouth = _point(estimate.pixel)
    size = max(6, face.width // 8)
    cv2.drawMarker(out, mouth, colour, cv2.MARKER_CROSS, size, thickness + 1)
    text = f"mouth {estimate.depth:.2f} m {estimate.method.value} {estimate.confidence:.0%}"
    if age is not None:
        text += f" {age:.1f} s ago"
    _label(out, text, (face.x, face.y - 6), colour)
    return out


def draw_spoon_overlay(
    rgb: NDArray[np.uint8], cal: SpoonCalibration, check: SpoonCheck | None = None
) -> NDArray[np.uint8]:
    """The spoon mask's outline, the pixels taken for food, and a fill gauge, on a spoon frame."""
    out = rgb.copy()
    food = food_mask(cal, rgb)
    # Half-and-half blend toward the food colour, in integers: only the food pixels are touched.
    out[food] = out[food] // 2 + np.asarray(FOOD, np.uint8) // 2
    contours, _ = cv2.findContours(cal.mask_u8, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    thickness = max(1, out.shape[1] // 320)
    cv2.drawContours(out, contours, -1, WHITE, thickness)
    if check is None:
        return out

    height, width = out.shape[:2]
    # A vertical gauge at the right edge: the fill ratio, green once the scoop is enough.
    bar_w, margin = max(6, width // 32), max(4, width // 80)
    x0, x1 = width - margin - bar_w, width - margin
    y0, y1 = margin, height - margin
    cv2.rectangle(out, (x0, y0), (x1, y1), GREY, 1)
    level = round(y1 - check.fill_ratio * (y1 - y0))
    colour = GREEN if check.enough_food else AMBER
    cv2.rectangle(out, (x0 + 1, level), (x1 - 1, y1 - 1), colour, -1)
    verdict = "empty" if check.empty else ("enough" if check.enough_food else "too little")
    text = f"{verdict} ~{check.estimated_grams:.1f} g  r={check.correlation:.2f}"
    _label(out, text, (margin, 4 + margin), colour)
    return out
