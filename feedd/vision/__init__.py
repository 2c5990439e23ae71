"""Perception: the spoon check (how much food is on the spoon) and the mouth finder (where to bring it).

Everything here is pure (arrays in, arrays out) except ``MouthFinder``, which keeps a track between
frames. OpenCV calls block for milliseconds to tens of milliseconds: call them off the event loop.
"""

from feedd.vision.face import FaceBox, FaceDetectionParams, detect_faces, mouth_pixel
from feedd.vision.geometry import base_to_camera, camera_to_base, deproject, pixel_ray, project, robust_depth
from feedd.vision.mouth_depth import (
    FacePlane,
    FacePlaneParams,
    MouthDepthParams,
    MouthMeasurement,
    MouthMethod,
    fit_face_plane,
    measure_mouth,
    mouth_offset,
    mouth_on_plane,
)
from feedd.vision.mouth_finder import MouthEstimate, MouthFinder, MouthFinderParams
from feedd.vision.overlay import draw_mouth_overlay, draw_spoon_overlay
from feedd.vision.spoon import (
    SpoonCalibration,
    SpoonCalibrationParams,
    SpoonCheck,
    SpoonCheckParams,
    calibrate_spoon,
    check_spoon,
    food_mask,
    histogram_correlation,
    spoon_correlation,
    spoon_histogram,
)
from feedd.vision.spoon_models import (
    GramsRegression,
    LinearSvm,
    LogisticModel,
    fit_grams_regression,
    fit_linear_svm,
    fit_logistic,
)
from feedd.vision.track_filter import AlphaBetaFilter, AlphaBetaParams

__all__ = [
    "AlphaBetaFilter",
    "AlphaBetaParams",
    "FaceBox",
    "FaceDetectionParams",
    "FacePlane",
    "FacePlaneParams",
    "GramsRegression",
    "LinearSvm",
    "LogisticModel",
    "MouthDepthParams",
    "MouthEstimate",
    "MouthFinder",
    "MouthFinderParams",
    "MouthMeasurement",
    "MouthMethod",
    "SpoonCalibration",
    "SpoonCalibrationParams",
    "SpoonCheck",
    "SpoonCheckParams",
    "base_to_camera",
    "calibrate_spoon",
    "camera_to_base",
    "check_spoon",
    "deproject",
    "detect_faces",
    "draw_mouth_overlay",
    "draw_spoon_overlay",
    "fit_face_plane",
    "fit_grams_regression",
    "fit_linear_svm",
    "fit_logistic",
    "food_mask",
    "histogram_correlation",
    "measure_mouth",
    "mouth_offset",
    "mouth_on_plane",
    "mouth_pixel",
    "pixel_ray",
    "project",
    "robust_depth",
    "spoon_correlation",
    "spoon_histogram",
]
