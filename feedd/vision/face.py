"""Frontal face detection with OpenCV's Haar cascade (the drinking paper's Viola-Jones detector)."""

from __future__ import annotations

import threading
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from cv2 import data as cv2_data
from numpy.typing import NDArray

from feedd.drivers.protocol import Intrinsics
from feedd.errors import BadInput, ConfigError
from feedd.vision.geometry import robust_depth

Pixel = tuple[float, float]

# The golden-ratio face model of the drinking paper: the mouth at 1/2 of the width, 7/9 of the height.
MOUTH_WIDTH_FRACTION = 0.5
MOUTH_HEIGHT_FRACTION = 7.0 / 9.0
# What a frontal face's Haar box spans at the depth of its centre (about 15 cm on an adult). A box far
# wider or narrower is something else: in the sim (seed 1) a 204 px box, 2.5 times the face, calibrated
# the drink's mouth 7 cm low. A hand or cup in front of the face makes the depth nearer and the width
# smaller, so the lower bound leaves room for that.
FACE_WIDTH_RANGE_M = (0.08, 0.30)


@dataclass(frozen=True)
class FaceBox:
    """A detected face in pixels: top-left corner, size, and how many detector windows agreed."""

    x: int
    y: int
    width: int
    height: int
    neighbours: int = 0

    @property
    def center(self) -> Pixel:
        return self.x + self.width / 2.0, self.y + self.height / 2.0

    @property
    def area(self) -> int:
        return self.width * self.height

    def point(self, fx: float, fy: float) -> Pixel:
        """The pixel at fractions (fx of the width, fy of the height) of the box."""
        return self.x + fx * self.width, self.y + fy * self.height

    def as_event_data(self) -> dict[str, int]:
        return {"x": self.x, "y": self.y, "width": self.width, "height": self.height}


def mouth_pixel(face: FaceBox) -> Pixel:
    """The mouth in a face box by the golden ratio: 1/2 of its width, 7/9 of its height."""
    return face.point(MOUTH_WIDTH_FRACTION, MOUTH_HEIGHT_FRACTION)


@dataclass(frozen=True)
class FaceDetectionParams:
    cascade: str = "haarcascade_frontalface_default.xml"
    # 1.1-1.2: a smaller step finds more sizes but costs more (23-33 ms per 640x480 frame measured).
    scale_factor: float = 1.1
    # Windows that must agree: the paper tuned for no false positives, since a wrong face moves the arm.
    min_neighbors: int = 5
    # Sizes in pixels of the frame given (not of the shrunk detection image). A face nearer than about
    # 1.2 m is wider than 60 px in a 640 px, 60-degree camera; 40 px keeps a 320x240 stream working.
    min_size_px: int = 40
    max_size_px: int | None = None
    # Wider frames are shrunk to this width before detection: the cost grows with the pixel count
    # (one core, scale 1.1: about 50 ms for a 640x480 frame at full size, 15 ms at 320x240), and a face at
    # feeding distance (under 1 m: over 90 px at 640) stays well above the cascade's 24 px window.
    # The box is scaled back, so the mouth pixel moves by at most a pixel or two. None: full size.
    detection_width: int | None = 320
    # Histogram equalisation helps a dim face, at about 0.2 ms.
    equalize: bool = False

    def __post_init__(self) -> None:
        if not 1.01 <= self.scale_factor <= 2.0:
            raise ConfigError(f"vision.face.scale_factor must be in 1.01..2.0, got {self.scale_factor}")
        if self.min_neighbors < 0 or self.min_size_px < 1:
            raise ConfigError("vision.face.min_neighbors must be >= 0 and min_size_px >= 1")
        if self.detection_width is not None and self.detection_width < 64:
            raise ConfigError(f"vision.face.detection_width must be >= 64 px, got {self.detection_width}")


# The frontal-face cascade's training window: nothing smaller can be found.
_CASCADE_WINDOW_PX = 24

# A CascadeClassifier keeps per-call scratch state and is not safe to share between threads.
_per_thread = threading.local()


def _cascade(name: str) -> cv2.CascadeClassifier:
    cache: dict[str, cv2.CascadeClassifier] | None = getattr(_per_thread, "cascades", None)
    if cache is None:
        cache = {}
        _per_thread.cascades = cache
    classifier = cache.get(name)
    if classifier is None:
        path = Path(name) if Path(name).is_absolute() else Path(cv2_data.haarcascades) / name
        classifier = cv2.CascadeClassifier(str(path))
        if classifier.empty():
            raise ConfigError(f"vision.face.cascade: cannot load a Haar cascade from {path}")
        cache[name] = classifier
    return classifier


def detect_faces(rgb: NDArray[np.uint8], params: FaceDetectionParams | None = None) -> list[FaceBox]:
    """Frontal faces in an RGB image, largest first."""
    params = params or FaceDetectionParams()
    if rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
        raise BadInput(f"expected a uint8 HxWx3 RGB image, got {rgb.dtype} {rgb.shape}")
    gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
    width = gray.shape[1]
    shrink = 1.0
    if params.detection_width is not None and width > params.detection_width:
        shrink = params.detection_width / width
        size = (params.detection_width, max(1, round(gray.shape[0] * shrink)))
        gray = cv2.resize(gray, size, interpolation=cv2.INTER_AREA)
    if params.equalize:
        gray = cv2.equalizeHist(gray)
    min_size = max(_CASCADE_WINDOW_PX, round(params.min_size_px * shrink))
    max_side = round(params.max_size_px * shrink) if params.max_size_px else 0
    boxes, neighbours = _cascade(params.cascade).detectMultiScale2(
        gray,
        scaleFactor=params.scale_factor,
        minNeighbors=params.min_neighbors,
        minSize=(min_size, min_size),
        maxSize=(max_side, max_side),
    )
    faces = [
        FaceBox(round(x / shrink), round(y / shrink), round(w / shrink), round(h / shrink), int(n))
        for (x, y, w, h), n in zip(boxes, np.asarray(neighbours).reshape(-1), strict=True)
    ]
    return sorted(faces, key=lambda face: face.area, reverse=True)


def face_width_m(face: FaceBox, depth: NDArray[np.float32], intrinsics: Intrinsics) -> float | None:
    """The box's width in metres at the depth of its centre, or None when the centre has no depth."""
    distance = robust_depth(depth, face.center, radius=max(2, face.width // 10))
    return None if distance is None else face.width * distance / intrinsics.fx


def plausible_faces(
    faces: list[FaceBox],
    depth: NDArray[np.float32],
    intrinsics: Intrinsics,
    width_range: tuple[float, float] = FACE_WIDTH_RANGE_M,
) -> list[FaceBox]:
    """``faces`` without the boxes whose metric width no face has (a box without depth is kept: the
    depth cannot say, and what reads the mouth there checks its own depth)."""
    kept = []
    for face in faces:
        width = face_width_m(face, depth, intrinsics)
        if width is None or width_range[0] <= width <= width_range[1]:
            kept.append(face)
    return kept
