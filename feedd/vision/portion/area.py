"""The portion-control paper's 2D estimator: how much of the spoon head does food cover (Sec. 3.1).

The camera rides on the hand, so the spoon head sits at the same pixels in every frame:

1. a static mask of the head, from one frame of the empty spoon, a little larger than the head so a
   small slip of the spoon in the fingers stays inside it (the paper's Fig. 2);
2. the HSV filter of Eq. 4 keeps the pixels of the tool's colour;
3. the largest contour (``cv2.findContours``, Suzuki and Abe) is the visible tool; its pixels are
   the visible tool area;
4. food area = tool area (the empty spoon's visible area, fixed) - visible tool area; the scoop stops
   when it reaches A_d (Eq. 5).

Everything after the mask works on the mask's bounding box only: the head is a small part of a
640x480 frame, and that keeps a frame well under a millisecond (bench/bench_portion.py).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from feedd.errors import BadInput

OPENCV_HUE_MAX = 179  # OpenCV's 8-bit hue is degrees / 2


@dataclass(frozen=True)
class HsvBounds:
    """Eq. 4's empirical thresholds of the tool's colour, in OpenCV units (H 0..179, S and V 0..255).

    The defaults fit the sim's blue plastic spoon (sim/spoon.py, H about 111) and the synthetic one
    (feedd/vision/synthetic.py, H about 110); rice (H about 23, S about 90) and peanuts (H about 15)
    fall outside. ``h_low > h_high`` wraps through 0, for a red tool.
    """

    h_low: int = 95
    h_high: int = 130
    s_low: int = 80
    s_high: int = 255
    v_low: int = 40
    v_high: int = 255

    def __post_init__(self) -> None:
        for name, value, top in (
            ("h_low", self.h_low, OPENCV_HUE_MAX),
            ("h_high", self.h_high, OPENCV_HUE_MAX),
            ("s_low", self.s_low, 255),
            ("s_high", self.s_high, 255),
            ("v_low", self.v_low, 255),
            ("v_high", self.v_high, 255),
        ):
            if not 0 <= value <= top:
                raise BadInput(f"HSV bound {name} must be 0..{top}, got {value}")
        if self.s_low > self.s_high or self.v_low > self.v_high:
            raise BadInput("HSV bounds need s_low <= s_high and v_low <= v_high")


@dataclass(frozen=True)
class HeadMaskParams:
    # The paper's mask is "slightly larger than the tool head": this many pixels around it.
    margin_px: int = 4
    # A head smaller than this many pixels is a speck, a wrong colour or a spoon out of view.
    min_tool_area_px: int = 50


@dataclass(frozen=True, eq=False)
class SpoonHeadMask:
    """The static mask and the empty spoon's visible tool area, fixed for the rest of the motion."""

    mask_u8: NDArray[np.uint8]  # HxW, 255 on the (dilated) head
    box: tuple[int, int, int, int]  # x, y, width, height: the mask's bounding box
    tool_area_px: int  # visible tool area of the empty spoon (the paper's "full tool area")
    hsv: HsvBounds

    @property
    def image_shape(self) -> tuple[int, int]:
        height, width = self.mask_u8.shape
        return int(height), int(width)


def _check_rgb(rgb: NDArray[np.uint8], shape: tuple[int, int] | None = None) -> None:
    if not isinstance(rgb, np.ndarray) or rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
        raise BadInput(
            f"expected a uint8 HxWx3 RGB image, got {getattr(rgb, 'dtype', type(rgb))} "
            f"{getattr(rgb, 'shape', '')}",
            code="bad_image",
        )
    if shape is not None and rgb.shape[:2] != shape:
        raise BadInput(
            f"spoon image is {rgb.shape[1]}x{rgb.shape[0]}, the head mask was made on {shape[1]}x{shape[0]}",
            code="bad_image",
        )


def tool_pixels(rgb: NDArray[np.uint8], hsv: HsvBounds) -> NDArray[np.uint8]:
    """Eq. 4: 255 where hue, saturation and value are all inside the bounds, else 0."""
    frame_hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)
    if hsv.h_low <= hsv.h_high:
        lower = np.array([hsv.h_low, hsv.s_low, hsv.v_low], dtype=np.uint8)
        upper = np.array([hsv.h_high, hsv.s_high, hsv.v_high], dtype=np.uint8)
        return np.asarray(cv2.inRange(frame_hsv, lower, upper), dtype=np.uint8)
    low_band = cv2.inRange(
        frame_hsv,
        np.array([hsv.h_low, hsv.s_low, hsv.v_low], dtype=np.uint8),
        np.array([OPENCV_HUE_MAX, hsv.s_high, hsv.v_high], dtype=np.uint8),
    )
    high_band = cv2.inRange(
        frame_hsv,
        np.array([0, hsv.s_low, hsv.v_low], dtype=np.uint8),
        np.array([hsv.h_high, hsv.s_high, hsv.v_high], dtype=np.uint8),
    )
    return np.asarray(cv2.bitwise_or(low_band, high_band), dtype=np.uint8)


def _largest_contour_area(binary: NDArray[np.uint8]) -> tuple[int, NDArray[np.uint8] | None]:
    """Pixels of the tool colour inside the largest outer contour, and that contour's filled region.

    Counted as pixels, not ``cv2.contourArea``: food lying in the middle of the head makes holes in
    the tool region, which an outer contour's area would not see; the count inside the filled
    contour leaves them out, and small tool-coloured specks elsewhere are ignored as the paper does.
    """
    contours, _ = cv2.findContours(binary, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    if not contours:
        return 0, None
    largest = max(contours, key=cv2.contourArea)
    region = np.zeros_like(binary)
    cv2.drawContours(region, [largest], -1, 255, thickness=cv2.FILLED)
    return int(cv2.countNonZero(cv2.bitwise_and(binary, region))), region


def spoon_head_mask(
    empty_rgb: NDArray[np.uint8], hsv: HsvBounds | None = None, params: HeadMaskParams | None = None
) -> SpoonHeadMask:
    """The static mask of the spoon head from a frame of the empty spoon (the paper's Fig. 2).

    Raises BadInput (code ``no_spoon_head``) when the frame shows no tool of the configured colour.
    """
    hsv = hsv or HsvBounds()
    params = params or HeadMaskParams()
    _check_rgb(empty_rgb)
    binary = tool_pixels(empty_rgb, hsv)
    tool_area, region = _largest_contour_area(binary)
    if region is None or tool_area < params.min_tool_area_px:
        raise BadInput(
            f"no spoon head found: the largest region of the tool's colour has {tool_area} pixels, "
            f"need {params.min_tool_area_px}; is the empty spoon in view and are the HSV bounds its colour?",
            code="no_spoon_head",
        )
    if params.margin_px > 0:
        size = 2 * params.margin_px + 1
        kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (size, size))
        region = np.asarray(cv2.dilate(region, kernel), dtype=np.uint8)
    x, y, w, h = cv2.boundingRect(region)
    return SpoonHeadMask(mask_u8=region, box=(x, y, w, h), tool_area_px=tool_area, hsv=hsv)


def visible_tool_area(rgb: NDArray[np.uint8], head: SpoonHeadMask) -> int:
    """Pixels of the tool still visible in ``rgb``: static mask, Eq. 4, the largest contour."""
    _check_rgb(rgb, head.image_shape)
    x, y, w, h = head.box
    crop = np.ascontiguousarray(rgb[y : y + h, x : x + w])
    binary = cv2.bitwise_and(tool_pixels(crop, head.hsv), head.mask_u8[y : y + h, x : x + w])
    area, _ = _largest_contour_area(np.asarray(binary, dtype=np.uint8))
    return area


def food_area(rgb: NDArray[np.uint8], head: SpoonHeadMask) -> int:
    """A_t: the head's pixels that food covers = tool area - visible tool area, never negative."""
    return max(0, head.tool_area_px - visible_tool_area(rgb, head))


def area_reached(food_area_px: float, target_area_px: float) -> bool:
    """Eq. 5, C_2D: the scoop has the target when A_t >= A_d."""
    return food_area_px >= target_area_px
