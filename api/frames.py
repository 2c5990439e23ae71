"""Camera frames as JPEG for the dashboard, with what the perception saw drawn on them when asked.

Encoding and drawing are OpenCV work (a few ms per frame): callers run ``frame_jpeg`` in a thread.
The drawings come from feedd.vision.overlay; their inputs from the runtime's ``camera_overlays()``
(a snapshot taken on the event loop); this module only draws and encodes.
"""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray

from feedd.drivers.protocol import Frame
from feedd.flows import CameraOverlays
from feedd.vision.overlay import draw_mouth_overlay, draw_spoon_overlay

JPEG_QUALITY = 80


def draw(camera: str, rgb: NDArray[np.uint8], inputs: CameraOverlays) -> NDArray[np.uint8]:
    if camera == "scene":
        age = (
            None if inputs.mouth_age_s is None or not np.isfinite(inputs.mouth_age_s) else inputs.mouth_age_s
        )
        return draw_mouth_overlay(rgb, inputs.mouth, age=age)
    cal = inputs.spoon_cal
    if camera == "spoon" and cal is not None and cal.mask_u8.shape == rgb.shape[:2]:
        return draw_spoon_overlay(rgb, cal, inputs.spoon_check)
    return rgb


def frame_jpeg(camera: str, frame: Frame, overlay: CameraOverlays | None) -> bytes:
    """The frame as JPEG bytes (RGB in, so it is swapped to OpenCV's BGR before encoding)."""
    rgb = draw(camera, frame.rgb, overlay) if overlay is not None else frame.rgb
    bgr = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2BGR)
    ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
    if not ok:
        raise RuntimeError("JPEG encoding failed")
    return bytes(buf.tobytes())
