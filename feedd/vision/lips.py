"""Lip landmarks and a mouth-open input.

The speech paper puts the mouth at the centroid of the lip landmarks; issue 13 wants "mouth open" as
an input for a person with no other: an open mouth held for a settable time is a go. The landmarks
are dlib's 68-point shape predictor (points 48-67 are the lips) run on a face box from the Haar
detector (feedd/vision/face.py) or from dlib's own HOG detector.

dlib and the predictor's model are an optional extra, ``pip install 'feedd[lips]'`` (dlib-bin and
face-recognition-models; the model's licence restricts commercial use): feedd imports and runs without
them, and only ``lip_landmarks`` and ``detect_faces_hog`` need them, failing with a ConfigError that
names the extra. ``MouthOpenDetector`` is plain logic on the opening numbers and needs neither.
"""

from __future__ import annotations

import importlib
import importlib.util
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from feedd.errors import BadInput, ConfigError
from feedd.vision.face import FaceBox, Pixel

INSTALL_HINT = "pip install 'feedd[lips]'"
MODEL_PACKAGE = "face_recognition_models"
MODEL_FILE = "shape_predictor_68_face_landmarks.dat"
LIPS_UNAVAILABLE = "lips_unavailable"

# In the 68-point scheme (iBUG 300-W): 48-59 the outer lip contour from the right corner (image left)
# clockwise, 60-67 the inner contour, 60 and 64 its corners, 61-63 the upper inner lip, 65-67 the lower.
LIP_FIRST, LIP_END = 48, 68
# The inner-lip pairs one above the other: (61, 67), (62, 66), (63, 65).
_INNER_PAIRS = (
    (61 - LIP_FIRST, 67 - LIP_FIRST),
    (62 - LIP_FIRST, 66 - LIP_FIRST),
    (63 - LIP_FIRST, 65 - LIP_FIRST),
)
_INNER_CORNERS = (60 - LIP_FIRST, 64 - LIP_FIRST)
# An inner mouth narrower than this is no mouth the ratio can be read from (a box far too small).
_MIN_MOUTH_WIDTH_PX = 4.0
# Stamps are sums of frame periods: 1.4 - 0.4 is 0.9999999999999999, and a hold of 1 s must count it.
_STAMP_SLACK_S = 1e-6


def mouth_opening(lips: NDArray[np.float64]) -> float:
    """The mouth-aspect ratio of 20 lip points (68-point indices 48-67, in order): the mean of the
    inner-lip gaps |p61-p67|, |p62-p66|, |p63-p65| over the inner mouth's width |p60-p64|. Closed
    lips read about 0; it does not change with the face's distance or the image's size."""
    points = np.asarray(lips, dtype=np.float64)
    if points.shape != (LIP_END - LIP_FIRST, 2):
        raise BadInput(f"expected the 20 lip points as a (20, 2) array, got {points.shape}")
    gaps = [float(np.linalg.norm(points[a] - points[b])) for a, b in _INNER_PAIRS]
    width = float(np.linalg.norm(points[_INNER_CORNERS[0]] - points[_INNER_CORNERS[1]]))
    if width <= 0.0:
        raise BadInput("the inner lip corners (points 60 and 64) coincide: no mouth width")
    return float(np.mean(gaps)) / width


@dataclass(frozen=True)
class LipLandmarks:
    """The 20 lip points of one face in pixels (u, v), 68-point indices 48-67 in order."""

    points: NDArray[np.float64]

    @property
    def centroid(self) -> Pixel:
        """The mouth pixel as the speech paper defines it: the centroid of the lip landmarks."""
        u, v = self.points.mean(axis=0)
        return float(u), float(v)

    @property
    def opening(self) -> float:
        """How open the mouth is: ``mouth_opening`` (inner-lip gap over the inner mouth's width)."""
        return mouth_opening(self.points)


# --- dlib, loaded once on first use ---------------------------------------------------------------


def _unavailable(what: str) -> ConfigError:
    return ConfigError(
        f"lip landmarks need {what}: install the optional extra with `{INSTALL_HINT}` "
        "(dlib-bin and face-recognition-models; the model's licence restricts commercial use)",
        code=LIPS_UNAVAILABLE,
    )


def _import_dlib() -> Any:
    try:
        return importlib.import_module("dlib")
    except ImportError as error:
        raise _unavailable(f"dlib, which cannot be imported ({error})") from error


def landmark_model_path() -> Path:
    """The 68-point predictor's file in face_recognition_models, found without importing the package
    (its __init__ imports pkg_resources, which new setuptools no longer ship)."""
    try:
        spec = importlib.util.find_spec(MODEL_PACKAGE)
    except (ImportError, ValueError):
        spec = None
    folders = list(spec.submodule_search_locations or []) if spec is not None else []
    for folder in folders:
        path = Path(folder) / "models" / MODEL_FILE
        if path.is_file():
            return path
    if not folders:
        raise _unavailable(f"the {MODEL_PACKAGE} package, which is not installed")
    raise _unavailable(f"{MODEL_FILE}, which is not in {MODEL_PACKAGE} ({', '.join(folders)})")


class _Dlib:
    """dlib's predictor and HOG detector, loaded on first use (the model is 100 MB and takes about a
    second). One of each is shared: calls are serialised by a lock, since dlib does not promise that
    one object may run on two threads at once; a call takes a few ms."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._module: Any = None
        self._predictor: Any = None
        self._detector: Any = None

    def load(self) -> None:
        with self._lock:
            self._load()

    def _load(self) -> None:
        if self._module is None:
            module = _import_dlib()
            path = landmark_model_path()
            try:
                self._predictor = module.shape_predictor(str(path))
            except RuntimeError as error:  # dlib's "Error deserializing": a truncated or foreign file
                raise _unavailable(f"a readable {MODEL_FILE} ({path}: {error})") from error
            self._detector = module.get_frontal_face_detector()
            self._module = module

    def predict(self, rgb: NDArray[np.uint8], face: FaceBox) -> NDArray[np.float64]:
        with self._lock:
            self._load()
            box = self._module.rectangle(face.x, face.y, face.x + face.width - 1, face.y + face.height - 1)
            shape = self._predictor(rgb, box)
            return np.array([(shape.part(i).x, shape.part(i).y) for i in range(LIP_FIRST, LIP_END)], float)

    def detect(self, rgb: NDArray[np.uint8], upsample: int) -> list[FaceBox]:
        with self._lock:
            self._load()
            rectangles, scores, _ = self._detector.run(rgb, upsample, 0.0)
        faces = [
            FaceBox(r.left(), r.top(), r.right() - r.left() + 1, r.bottom() - r.top() + 1, round(10 * s))
            for r, s in zip(rectangles, scores, strict=True)
        ]
        return sorted(faces, key=lambda face: face.area, reverse=True)


_dlib = _Dlib()


def load_lips() -> None:
    """Load dlib and its landmark model now (about a second, holding the GIL, so before the robot moves:
    the first frame must not stall the control loop); the ConfigError naming the extra without them."""
    _dlib.load()


def _check_rgb(rgb: NDArray[np.uint8]) -> NDArray[np.uint8]:
    if rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
        raise BadInput(f"expected a uint8 HxWx3 RGB image, got {rgb.dtype} {rgb.shape}")
    return np.ascontiguousarray(rgb)


def lip_landmarks(rgb: NDArray[np.uint8], face: FaceBox) -> LipLandmarks | None:
    """The lips in ``face`` (a box from ``detect_faces`` or ``detect_faces_hog``), or None when the
    box is not in the image or the lips found are too small to read. The predictor always places 68
    points in a box; whether a face is there is the detector's call."""
    image = _check_rgb(rgb)
    height, width = image.shape[:2]
    if face.width <= 0 or face.height <= 0 or face.x >= width or face.y >= height:
        return None
    if face.x + face.width <= 0 or face.y + face.height <= 0:
        return None
    points = _dlib.predict(image, face)
    inner_width = float(np.linalg.norm(points[_INNER_CORNERS[0]] - points[_INNER_CORNERS[1]]))
    if inner_width < _MIN_MOUTH_WIDTH_PX:
        return None
    return LipLandmarks(points)


def detect_faces_hog(rgb: NDArray[np.uint8], upsample: int = 0) -> list[FaceBox]:
    """Frontal faces by dlib's HOG detector, largest first (``neighbours`` is 10 x its score). Its
    smallest face is 80 px (40 px with ``upsample`` 1, at about 4 times the cost)."""
    if upsample < 0:
        raise BadInput(f"upsample must be >= 0, got {upsample}")
    return _dlib.detect(_check_rgb(rgb), upsample)


# --- mouth open, held, as an input ------------------------------------------------------------------


@dataclass(frozen=True)
class MouthOpenParams:
    """Thresholds on ``mouth_opening``, chosen from the sim's rendered face (``bench/bench_lips.py
    --separation --seeds 1 2 3 --frames 30``, 320x240, every head motion; the tests use seed 4): closed
    lips (her smile shows teeth) read 0.12-0.24, median 0.19, but now and then a single frame of a
    turned head reads 0.29-0.35; the open mouth has a median of 0.37, with single frames far lower
    (down to 0) while the head turns or nods, where dlib puts the inner lips together. The band sits
    between the medians; the hold is what keeps a single frame from being a go."""

    # The mouth counts as open at or above this...
    open_ratio: float = 0.27
    # ...and as closed again only below this: between the two it stays as it was, so a reading
    # that wobbles around one threshold does not open and close it frame by frame.
    close_ratio: float = 0.23
    # s the mouth must stay open for a go. Long enough that speaking or a yawn's start is not one;
    # at the scene camera's 5 Hz it is 6 frames.
    hold_s: float = 1.0
    # s after a go during which no other can come; the mouth must also read closed before the next
    # hold counts (a lost face does not re-arm), so a mouth kept open is one go, not one every hold_s.
    refractory_s: float = 2.0
    # s between two frames beyond which the hold starts over (2.5 frames of the 5 Hz scene camera): a
    # hold judged from two frames 5 s apart says nothing of the seconds between them.
    max_gap_s: float = 0.5

    def __post_init__(self) -> None:
        if not 0.0 < self.close_ratio < self.open_ratio < 2.0:
            raise ConfigError(
                "lips.close_ratio and lips.open_ratio must satisfy 0 < close_ratio < open_ratio < 2, got "
                f"{self.close_ratio} and {self.open_ratio}"
            )
        if not (0.0 < self.hold_s <= 30.0 and 0.0 <= self.refractory_s <= 300.0):
            raise ConfigError(
                f"lips.hold_s must be in (0, 30] s and refractory_s in [0, 300] s, got {self.hold_s} and "
                f"{self.refractory_s}"
            )
        if not 0.0 < self.max_gap_s <= 10.0:
            raise ConfigError(f"lips.max_gap_s must be in (0, 10] s, got {self.max_gap_s}")


class MouthOpenDetector:
    """Turns one opening a frame (``LipLandmarks.opening``, or None without a face) into "open held":
    ``update`` is True on the frame where the mouth has stayed open for ``hold_s``, once per opening.
    A frame with no face, or a closed one, starts the hold over. Pure logic, no dlib."""

    def __init__(self, params: MouthOpenParams | None = None) -> None:
        self.params = params or MouthOpenParams()
        self._open = False
        self._open_since: float | None = None
        self._armed = True  # False from a go until the mouth closes or the face is lost
        self._refractory_until = float("-inf")
        self._last_stamp: float | None = None

    @property
    def is_open(self) -> bool:
        """The mouth as the hysteresis sees it now."""
        return self._open

    def held_s(self, stamp: float) -> float:
        """How long the mouth has been open at ``stamp`` (0 when closed)."""
        return 0.0 if self._open_since is None else max(0.0, stamp - self._open_since)

    def reset(self) -> None:
        """Forget everything: closed, armed, no refractory time (e.g. when the input is re-enabled)."""
        self._open = False
        self._open_since = None
        self._armed = True
        self._refractory_until = float("-inf")
        self._last_stamp = None

    def update(self, stamp: float, opening: float | None) -> bool:
        """Feed one frame; True once when the open mouth has been held for ``hold_s``. A frame with a
        stamp not after the last is the same frame again (ignored); an earlier one means the clock
        jumped back, which starts over. Frames further apart than ``max_gap_s`` (missed, or a camera
        that stalled) start the hold over: it is not known to have lasted through the gap."""
        p = self.params
        if self._last_stamp is not None:
            if stamp == self._last_stamp:
                return False
            if stamp < self._last_stamp:
                self.reset()
            elif stamp - self._last_stamp > p.max_gap_s + _STAMP_SLACK_S:
                self._restart_hold()
        self._last_stamp = stamp
        if opening is None or not np.isfinite(opening):
            self._restart_hold()  # no face: the hold starts over (but only a closed mouth re-arms)
            return False
        if opening < p.close_ratio:
            self._closed()
        elif not self._open and opening >= p.open_ratio:
            self._open = True
            self._open_since = stamp
        if not (self._open and self._armed and self._open_since is not None):
            return False
        if (
            stamp - self._open_since < p.hold_s - _STAMP_SLACK_S
            or stamp < self._refractory_until - _STAMP_SLACK_S
        ):
            return False
        self._armed = False
        self._refractory_until = stamp + p.refractory_s
        return True

    def elsewhere(self, stamp: float, opening: float | None) -> None:
        """A frame while an opening does not count (the spoon is not at the mouth): the hold starts over,
        but a go's rules stay: only a closed reading re-arms, and the refractory time runs on. So a
        mouth kept open through a tilt and back is still the one go it was."""
        self._restart_hold()
        self._last_stamp = stamp
        if opening is not None and np.isfinite(opening) and opening < self.params.close_ratio:
            self._armed = True

    def _restart_hold(self) -> None:
        self._open = False
        self._open_since = None

    def _closed(self) -> None:
        self._restart_hold()
        self._armed = True
