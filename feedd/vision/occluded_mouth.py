"""The mouth while the cup hides it (the drinking paper, Mouth Detection, eqs. 1-5).

One unoccluded frame calibrates the per-user offset u (the mouth's signed distance from the plane
through the forehead and both cheeks, feedd/vision/mouth_depth.py; MouthFinder.calibrate). Then, in
every frame, the plane is fitted again from those three points (they stay visible while the cup is
at the lips), shifted by u, and the mouth is where the camera ray through the golden-ratio mouth pixel
meets it. The depth image at the mouth itself is never read: it sees the cup.

When the face detector loses the face (the robot's forearm and hand, between the scene camera and
the face on the way to the lips, cover an eye or the forehead; the cup covers the lower half), the box
is found again in this frame by ``track_face_box``: patches of the face as last seen whole (a
detection with nothing in front of the face in depth, at most ``hold_box_s`` ago) are matched in the
frame near where the face was last found, and the patches that are still visible agree on where it
is now; a box only from patches that agree, else no face. Holding the last box instead (as before)
put the mouth pixel where the face had been: the head drifts 1-3 cm while the cup comes in, and the
estimate drifted with it (measured in the sim, seed 3: 1.5 cm off after 0.2 s, 2.9 cm after 1 s,
until every plane point landed on the arm and the approach gave up with face_lost).

The robot's forearm and hand can hide the forehead or a cheek point too. So, as the paper's "three
points that can typically be observed", there are many triples of face points (the paper's forehead
and cheeks first, then the others widest first), each with its own offset u calibrated in the same
unoccluded frame; each frame uses the first triple whose points are not behind something nearer (by
depth) and whose plane is still turned as it was at calibration (a point on the hand turns the plane
away), and says which one it used.

The plane's normal (toward the camera, turned into the base frame) is also the face's normal: the
cup comes in along it.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass, field

import cv2
import numpy as np
from numpy.typing import NDArray

from feedd.drivers.protocol import FloatArray, Frame
from feedd.errors import BadInput
from feedd.vision.face import FaceBox, FaceDetectionParams, detect_faces, mouth_pixel, plausible_faces
from feedd.vision.geometry import camera_to_base, robust_depth
from feedd.vision.mouth_depth import (
    FacePlaneParams,
    MouthDepthParams,
    fit_face_plane,
    measure_mouth,
    mouth_offset,
    mouth_on_plane,
)
from feedd.vision.mouth_finder import MouthFinder, MouthFinderParams

# Points of the face that a plane may be fitted through (fractions of the face box: width, height),
# above the mouth, where the cup does not reach. "Left" is the image's left.
FACE_POINTS: tuple[tuple[float, float], ...] = tuple(
    (fx, fy) for fy in (0.12, 0.3, 0.45, 0.58) for fx in (0.2, 0.35, 0.5, 0.65, 0.8)
)
_MIN_TRIANGLE = 0.03  # area (box fractions squared) of a usable triple; the paper's is 0.115; a third
# of the box wide (the forearm hides all but the far side of the face): 1 mm of depth noise turns its
# plane about 3 degrees, 2-3 mm at the mouth


def _area(a: tuple[float, float], b: tuple[float, float], c: tuple[float, float]) -> float:
    return abs((b[0] - a[0]) * (c[1] - a[1]) - (c[0] - a[0]) * (b[1] - a[1])) / 2.0


def _plane_triples() -> tuple[FacePlaneParams, ...]:
    """The paper's forehead and cheeks first, then every wide-enough triple of FACE_POINTS, widest
    first: the forearm on the way in hides the forehead and one side, the tilted hand more, and a wide
    triangle of what is still visible gives the steadiest plane."""
    paper = FacePlaneParams()
    wide = sorted(
        (
            (_area(a, b, c), a, b, c)
            for i, a in enumerate(FACE_POINTS)
            for j, b in enumerate(FACE_POINTS[i + 1 :], i + 1)
            for c in FACE_POINTS[j + 1 :]
            if _area(a, b, c) >= _MIN_TRIANGLE
        ),
        key=lambda t: -t[0],
    )
    return (paper, *(FacePlaneParams(forehead=a, left_cheek=b, right_cheek=c) for _, a, b, c in wide))


PLANE_TRIPLES: tuple[FacePlaneParams, ...] = _plane_triples()


@dataclass(frozen=True)
class FaceTrackParams:
    """Finding a face the detector lost again, from patches of the face last seen whole."""

    grid: int = 5  # the face box is cut into grid x grid patches
    search_fraction: float = 0.35  # each patch is looked for this far (of the box width) each way
    min_texture: float = 6.0  # grey-level std: a flat patch (skin, a wall) matches anywhere
    min_score: float = 0.8  # normalised correlation of a patch that votes
    agree_px: float = 2.5  # votes this close to their median agree
    min_agreeing: int = 3  # at least this many patches, and more than half of the voters
    scales: tuple[float, ...] = (1.0, 0.92, 1.08)  # of the face as last seen whole
    # A detection this much smaller or larger than the calibration's box is of a face the arm half
    # hides (the Haar box shrinks onto the visible part: sim seed 4, 62 px for a 77 px face, the mouth
    # 1.5 cm off); it is not taken, the face is found from the last good detection's patches instead.
    # The head's own lean (5 cm at 45 cm) changes the size by about 11 %.
    max_size_change: float = 0.15
    # A face point is hidden when it is this much nearer than the farthest (a face's forehead and
    # cheeks lie within 2-3 cm of one plane; the forearm and the hand pass 3-10 cm in front). A face is
    # "seen whole" with no point hidden and at most ``max_occluded_fraction`` of its box that near:
    # patches kept from a face with the arm across it would follow the arm.
    occluder_in_front_m: float = 0.05
    max_occluded_fraction: float = 0.01


@dataclass(frozen=True)
class OccludedMouthParams:
    face: FaceDetectionParams = field(default_factory=FaceDetectionParams)
    triples: tuple[FacePlaneParams, ...] = PLANE_TRIPLES
    # s the face last seen whole is used to find a lost face again: long (a drink's approach and sip),
    # as each frame's plane must still be turned as at the calibration (a point off the face turns it)
    hold_box_s: float = 90.0
    track: FaceTrackParams = field(default_factory=FaceTrackParams)
    max_turn_rad: float = 0.35  # a plane turned more than this from its calibration has a point off the face


@dataclass(frozen=True, eq=False)
class PlaneMouth:
    """One frame's mouth from the shifted face plane, in the base frame."""

    position: FloatArray  # m
    face_normal: FloatArray  # unit, out of the face (toward the camera's side)
    stamp: float
    face: FaceBox
    detected: bool  # the face was detected in this frame (False: found again by its patches)
    triple: int = 0  # which of PLANE_TRIPLES (0: the paper's forehead and cheeks)


def _grey(rgb: NDArray[np.uint8]) -> NDArray[np.uint8]:
    return np.asarray(cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY), dtype=np.uint8)


def track_face_box(
    template: NDArray[np.uint8],
    box: FaceBox,
    grey: NDArray[np.uint8],
    params: FaceTrackParams | None = None,
    near: FaceBox | None = None,
) -> FaceBox | None:
    """Where the face of ``box`` (in the grey image ``template``) is in ``grey``: each textured patch of
    it is looked for around where it was (or around ``near``, where the face was last found), at a few
    scales (the head leans in or back); the patches that agree place the box. None when too few
    visible patches agree (the face is hidden or gone)."""
    params = params or FaceTrackParams()
    best: tuple[int, FaceBox] | None = None
    for scale in params.scales:
        if scale == 1.0:
            scaled, scaled_box = template, box
        else:
            resized = cv2.resize(template, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
            scaled = np.asarray(resized, dtype=np.uint8)
            size = round(box.width * scale)
            scaled_box = FaceBox(round(box.x * scale), round(box.y * scale), size, size)
        shifted = near
        if near is not None and scale != 1.0:  # keep the search about the same face centre
            offset = round((box.width - scaled_box.width) / 2)
            shifted = FaceBox(near.x + offset, near.y + offset, scaled_box.width, scaled_box.height)
        found = _vote(scaled, scaled_box, grey, params, shifted)
        if found is not None and (best is None or found[0] > best[0]):
            best = found
    return None if best is None else best[1]


def _vote(
    template: NDArray[np.uint8],
    box: FaceBox,
    grey: NDArray[np.uint8],
    params: FaceTrackParams,
    near: FaceBox | None,
) -> tuple[int, FaceBox] | None:
    """(how many patches agree, the box they place) at one scale of the template."""
    height, width = grey.shape[:2]
    step_x, step_y = box.width / params.grid, box.height / params.grid
    reach = max(2, round(params.search_fraction * box.width))
    centre_x, centre_y = (0, 0) if near is None else (near.x - box.x, near.y - box.y)
    votes: list[tuple[float, float]] = []
    for row in range(params.grid):
        for column in range(params.grid):
            x0, y0 = round(box.x + column * step_x), round(box.y + row * step_y)
            x1, y1 = round(box.x + (column + 1) * step_x), round(box.y + (row + 1) * step_y)
            if x0 < 0 or y0 < 0 or x1 > template.shape[1] or y1 > template.shape[0] or x1 - x0 < 4:
                continue
            patch = template[y0:y1, x0:x1]
            if float(patch.std()) < params.min_texture:
                continue
            sx0, sy0 = max(0, x0 + centre_x - reach), max(0, y0 + centre_y - reach)
            sx1, sy1 = min(width, x1 + centre_x + reach), min(height, y1 + centre_y + reach)
            if sx1 - sx0 <= x1 - x0 or sy1 - sy0 <= y1 - y0:
                continue
            scores = cv2.matchTemplate(grey[sy0:sy1, sx0:sx1], patch, cv2.TM_CCOEFF_NORMED)
            _, best, _, (bx, by) = cv2.minMaxLoc(scores)
            if best >= params.min_score:
                votes.append((sx0 + bx - x0, sy0 + by - y0))
    if len(votes) < params.min_agreeing:
        return None
    shifts = np.array(votes, dtype=np.float64)
    median = np.median(shifts, axis=0)
    agreeing = shifts[np.linalg.norm(shifts - median, axis=1) <= params.agree_px]
    if len(agreeing) < params.min_agreeing or 2 * len(agreeing) <= len(votes):
        return None
    dx, dy = np.mean(agreeing, axis=0)
    return len(agreeing), FaceBox(round(box.x + dx), round(box.y + dy), box.width, box.height, 0)


def seen_whole(depth: NDArray[np.float32], face: FaceBox, params: OccludedMouthParams | None = None) -> bool:
    """Nothing stands in front of the face in ``face``'s box (the arm, the hand, the cup), by depth: no
    face point hidden, and at most ``max_occluded_fraction`` of the box nearer than the face."""
    params = params or OccludedMouthParams()
    face_depth = _face_depth(depth, face, params)
    if face_depth is None or _hidden_points(depth, face, params):
        return False
    x0, y0 = max(0, face.x), max(0, face.y)
    region = depth[y0 : face.y + face.height, x0 : face.x + face.width]
    valid = region[np.isfinite(region) & (region > 0.0)]
    nearer = int(np.count_nonzero(valid < face_depth - params.track.occluder_in_front_m))
    return valid.size > 0 and nearer <= params.track.max_occluded_fraction * valid.size


def _point_depths(
    depth: NDArray[np.float32], face: FaceBox, params: OccludedMouthParams
) -> dict[tuple[float, float], float | None]:
    radius = max(1, round(0.04 * face.width))
    points = {p for t in params.triples for p in (t.forehead, t.left_cheek, t.right_cheek)}
    return {point: robust_depth(depth, face.point(*point), radius) for point in points}


def _face_depth(depth: NDArray[np.float32], face: FaceBox, params: OccludedMouthParams) -> float | None:
    """The farthest of the face points (on the face; the others on it or on something in front)."""
    seen = [z for z in _point_depths(depth, face, params).values() if z is not None]
    return max(seen) if seen else None


def _hidden_points(
    depth: NDArray[np.float32], face: FaceBox, params: OccludedMouthParams
) -> set[tuple[float, float]]:
    """The triples' points of ``face`` that something stands in front of: nearer than the farthest of
    them by ``occluder_in_front_m``. A point without depth counts as hidden."""
    depths = _point_depths(depth, face, params)
    seen = [z for z in depths.values() if z is not None]
    if not seen:
        return set(depths)
    nearer_than = max(seen) - params.track.occluder_in_front_m
    return {point for point, z in depths.items() if z is None or z < nearer_than}


def face_normal_in_base(normal_in_camera: FloatArray, camera_pose: FloatArray) -> FloatArray:
    n: FloatArray = camera_pose[:3, :3] @ np.asarray(normal_in_camera, dtype=np.float64)
    return n / float(np.linalg.norm(n))


class OccludedMouth:
    """The plane-and-offset mouth of one person. ``estimate`` runs off the event loop; thread-safe."""

    def __init__(self, params: OccludedMouthParams | None = None, *, offset: float | None = None) -> None:
        self.params = params or OccludedMouthParams()
        self._lock = threading.Lock()
        self._offset = offset
        # Per triple: (u, the plane's normal in the camera frame at calibration); None: not fitted then.
        self._triples: list[tuple[float, FloatArray | None] | None] = []
        # the face last seen whole: its box, frame stamp and grey image (to find the face again)
        self._whole: tuple[FaceBox, float, NDArray[np.uint8]] | None = None
        self._box: FaceBox | None = None  # where the face was last found, detected or found again
        self._calibration_width: int | None = None  # px: the box u was calibrated with
        self._latest: PlaneMouth | None = None

    @property
    def offset(self) -> float | None:
        """u (m), once calibrated."""
        with self._lock:
            return self._offset

    def calibrate(self, frame: Frame) -> float:
        """u from one frame with the mouth in clear view (BadInput saying why when it is not); returns
        the paper's triple's u (each other triple gets its own from the same frame)."""
        finder = MouthFinder(
            MouthFinderParams(face=self.params.face, depth=MouthDepthParams(plane=self.params.triples[0]))
        )
        offset = finder.calibrate(frame)
        assert frame.depth is not None  # calibrate refuses a frame without depth
        faces = plausible_faces(detect_faces(frame.rgb, self.params.face), frame.depth, frame.intrinsics)
        measured = measure_mouth(frame.depth, frame.intrinsics, faces[0], offset) if faces else None
        triples: list[tuple[float, FloatArray | None] | None] = []
        for triple in self.params.triples:
            plane = fit_face_plane(frame.depth, frame.intrinsics, faces[0], triple) if faces else None
            if plane is None or measured is None:
                triples.append(None)
                continue
            triples.append((mouth_offset(plane, measured.position_in_camera), plane.normal.copy()))
        with self._lock:
            self._offset = offset
            self._triples = triples
            self._whole = (faces[0], frame.stamp, _grey(frame.rgb)) if faces else None
            self._box = faces[0] if faces else None
            self._calibration_width = faces[0].width if faces else None
        return offset

    def _face(self, frame: Frame) -> tuple[FaceBox, bool] | None:
        faces = detect_faces(frame.rgb, self.params.face)
        grey = _grey(frame.rgb)
        track = self.params.track
        with self._lock:
            whole, near, width = self._whole, self._box, self._calibration_width
        fresh = whole is not None and frame.stamp - whole[1] <= self.params.hold_box_s
        if faces and not (
            fresh and width is not None and abs(faces[0].width - width) > track.max_size_change * width
        ):
            face = faces[0]
            clean = frame.depth is not None and seen_whole(frame.depth, face, self.params)
            with self._lock:
                self._box = face
                if clean:
                    self._whole = (face, frame.stamp, grey)
            return face, True
        if whole is None or not fresh:
            return None
        box = track_face_box(whole[2], whole[0], grey, track, near)
        if box is not None:
            with self._lock:
                self._box = box
        return None if box is None else (box, False)

    def estimate(self, frame: Frame) -> PlaneMouth | None:
        """The mouth in ``frame`` from the shifted plane; None without u, a face or the three points."""
        offset = self.offset
        if offset is None:
            raise BadInput("the mouth offset is not calibrated: one unoccluded frame first")
        if frame.depth is None:
            raise BadInput("the plane needs a depth camera; this frame has no depth")
        found = self._face(frame)
        if found is None:
            return None
        face, detected = found
        with self._lock:
            triples = list(self._triples) if self._triples else [(offset, None)]
        hidden = _hidden_points(frame.depth, face, self.params)
        for index, calibrated in enumerate(triples):
            if calibrated is None or index >= len(self.params.triples):
                continue
            triple = self.params.triples[index]
            if {triple.forehead, triple.left_cheek, triple.right_cheek} & hidden:
                continue  # a point is on the arm, the hand or the cup
            u, normal = calibrated
            plane = fit_face_plane(frame.depth, frame.intrinsics, face, triple)
            if plane is None:
                continue
            if normal is not None and math.acos(float(np.clip(np.dot(plane.normal, normal), -1.0, 1.0))) > (
                self.params.max_turn_rad
            ):
                continue  # a point of this triple is on the hand or the cup
            in_camera = mouth_on_plane(plane, mouth_pixel(face), frame.intrinsics, u)
            if in_camera is not None:
                break
        else:
            return None
        estimate = PlaneMouth(
            position=camera_to_base(in_camera, frame.camera_pose),
            face_normal=face_normal_in_base(plane.normal, frame.camera_pose),
            stamp=frame.stamp,
            face=face,
            detected=detected,
            triple=index,
        )
        with self._lock:
            if self._latest is None or estimate.stamp >= self._latest.stamp:
                self._latest = estimate
        return estimate

    def latest(self, now: float, max_age: float) -> PlaneMouth | None:
        """The newest estimate if it is at most ``max_age`` s old at clock time ``now``."""
        with self._lock:
            latest = self._latest
        if latest is None or now - latest.stamp > max_age:
            return None
        return latest
