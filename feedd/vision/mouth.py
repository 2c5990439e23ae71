"""The mouth finder of the drinking paper, in one import: the golden-ratio mouth pixel (face.py), its
depth from the depth image or the forehead-cheek plane (mouth_depth.py), and the tracker the
controller reads (mouth_finder.py)."""

from feedd.vision.face import MOUTH_HEIGHT_FRACTION, MOUTH_WIDTH_FRACTION, Pixel, mouth_pixel
from feedd.vision.mouth_depth import (
    FacePlane,
    FacePlaneParams,
    MouthDepthParams,
    MouthMeasurement,
    MouthMethod,
    face_plane_pixels,
    fit_face_plane,
    measure_mouth,
    mouth_offset,
    mouth_on_plane,
)
from feedd.vision.mouth_finder import MouthEstimate, MouthFinder, MouthFinderParams

__all__ = [
    "MOUTH_HEIGHT_FRACTION",
    "MOUTH_WIDTH_FRACTION",
    "FacePlane",
    "FacePlaneParams",
    "MouthDepthParams",
    "MouthEstimate",
    "MouthFinder",
    "MouthFinderParams",
    "MouthMeasurement",
    "MouthMethod",
    "Pixel",
    "face_plane_pixels",
    "fit_face_plane",
    "measure_mouth",
    "mouth_offset",
    "mouth_on_plane",
    "mouth_pixel",
]
