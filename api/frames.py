"""Camera frames as JPEG for the dashboard, with what the perception saw drawn on them when asked.

Encoding and drawing are OpenCV work (a few ms per frame): callers run ``frame_jpeg`` in a thread.
The drawings come from feedd.vision.overlay; this module only picks the inputs and encodes.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from feedd.drivers.protocol import Frame
from feedd.vision.mouth_finder import MouthEstimate
from feedd.vision.overlay import draw_mouth_overlay, draw_spoon_overlay
from feedd.vision.spoon import SpoonCalibration, SpoonCheck

JPEG_QUALITY = 80


@dataclass(frozen=True)
class OverlayInputs:
    """A snapshot, taken on the event loop, of what to draw (the controller is not thread-safe)."""

    mouth: MouthEstimate | None = None
    mouth_age_s: float | None = None
    spoon_cal: SpoonCalibration | None = None
    spoon_check: SpoonCheck | None = None


def draw(camera: str, rgb: NDArray[np.uint8], inputs: OverlayInputs) -> NDArray[np.uint8]:
    if camera == "scene":
        age = (
            None if inputs.mouth_age_s is None or not np.isfinite(inputs.mouth_age_s) else inputs.mouth_age_s
        )
        return draw_mouth_overlay(rgb, inputs.mouth, age=age)
    cal = inputs.spoon_cal
    if camera == "spoon" and cal is not None and cal.mask_u8.shape == rgb.shape[:2]:
        return draw_spoon_overlay(rgb, cal, inputs.spoon_check)
    return rgb


def frame_jpeg(camera: str, frame: Frame, overlay: OverlayInputs | None) -> bytes:
    """The frame as JPEG bytes (RGB in, so it is swapped to OpenCV's BGR before encoding)."""
    rgb = draw(camera, frame.rgb, overlay) if overlay is not None else frame.rgb
    bgr = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2BGR)
    ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
    if not ok:
        raise RuntimeError("JPEG encoding failed")
    return bytes(buf.tobytes())
