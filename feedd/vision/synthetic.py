"""Synthetic camera frames with known ground truth, for tests, benchmarks and a first calibration
before sim or recorded data exists.

- ``spoon_image``: the spoon camera's view, a blue spoon over white paper, with off-white "rice" grains
  and brown "peanuts" in the bowl. Grains are placed from per-kind random streams, so for one seed a
  larger count keeps every grain of a smaller one: food only ever gets added.
- ``face_scene``: an RGB-D scene camera frame of one or more people, each the public-domain astronaut
  photograph from scikit-image pasted where a head at a given 3D position would appear, with a head-like
  depth surface and optionally something (a spoon) in front of the mouth.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from feedd.drivers.protocol import FloatArray, Frame, Intrinsics
from feedd.vision.face import FaceBox
from feedd.vision.geometry import camera_to_base, deproject

RGB = tuple[int, int, int]

SPOON_BLUE: RGB = (40, 90, 200)
PAPER_WHITE: RGB = (246, 245, 240)
RICE_WHITE: RGB = (238, 230, 205)
PEANUT_BROWN: RGB = (150, 100, 55)


@dataclass(frozen=True)
class SpoonImage:
    rgb: NDArray[np.uint8]
    spoon_mask: NDArray[np.bool_]  # the drawn spoon, food or not
    food_mask: NDArray[np.bool_]  # the drawn food


def _ellipse_params(width: int, height: int) -> tuple[tuple[int, int], tuple[int, int]]:
    # The camera sits close behind the bowl, as on the end effector: the bowl fills much of the view.
    return (width // 2, int(0.45 * height)), (int(0.3 * width), int(0.36 * height))


def spoon_image(
    width: int = 320,
    height: int = 240,
    *,
    rice: int = 0,
    peanuts: int = 0,
    seed: int = 0,
    noise_seed: int | None = None,
    spoon_rgb: RGB = SPOON_BLUE,
    background_rgb: RGB = PAPER_WHITE,
    noise_std: float = 2.0,
) -> SpoonImage:
    """The spoon camera's view: bowl (an ellipse) and handle (running to the bottom edge) over paper."""
    shade = np.linspace(1.0, 0.93, height, dtype=np.float32)[:, np.newaxis, np.newaxis]
    rgb = np.empty((height, width, 3), dtype=np.float32)
    rgb[:] = np.asarray(background_rgb, dtype=np.float32) * shade

    spoon = np.zeros((height, width), np.uint8)
    center, axes = _ellipse_params(width, height)
    cv2.ellipse(spoon, center, axes, 0.0, 0.0, 360.0, 255, -1)
    handle_half = max(2, int(0.06 * width))
    cv2.rectangle(spoon, (center[0] - handle_half, center[1]), (center[0] + handle_half, height - 1), 255, -1)
    rgb[spoon > 0] = spoon_rgb

    food = np.zeros((height, width), np.uint8)
    layer = rgb.copy()
    # Food stays inside the bowl, away from its rim.
    inner = (int(0.88 * axes[0]), int(0.88 * axes[1]))
    grain = max(2, round(0.012 * width))
    for kind, count, colour, size in (
        ("rice", rice, RICE_WHITE, (grain, max(1, grain // 2))),
        ("peanut", peanuts, PEANUT_BROWN, (round(1.8 * grain), round(1.5 * grain))),
    ):
        rng = np.random.default_rng([seed, 1 if kind == "rice" else 2])
        for _ in range(count):
            radius, angle = math.sqrt(rng.random()), rng.random() * 2.0 * math.pi
            at = (
                round(center[0] + radius * inner[0] * math.cos(angle)),
                round(center[1] + radius * inner[1] * math.sin(angle)),
            )
            tilt = float(rng.random() * 180.0)
            tone = 0.92 + 0.08 * float(rng.random())
            grain_colour = tuple(float(c * tone) for c in colour)
            cv2.ellipse(layer, at, size, tilt, 0.0, 360.0, grain_colour, -1)
            cv2.ellipse(food, at, size, tilt, 0.0, 360.0, 255, -1)
    rgb = np.where(food[..., np.newaxis] > 0, layer, rgb)

    noise_rng = np.random.default_rng(seed if noise_seed is None else noise_seed + 1_000_003)
    rgb += noise_rng.normal(0.0, noise_std, rgb.shape).astype(np.float32)
    out = np.clip(np.rint(rgb), 0, 255).astype(np.uint8)
    return SpoonImage(out, spoon > 0, food > 0)


# --- the scene camera ---------------------------------------------------------------------------------

# Where things are in skimage.data.astronaut() (512x512): the Haar detector's face box (it finds this one
# at scale 1.1-1.2) and the mouth's centre, read off the photograph.
ASTRONAUT_FACE_BOX = FaceBox(177, 66, 95, 95)
ASTRONAUT_MOUTH = (222.0, 146.0)
# The part of the photograph pasted into a scene: the head with margins the detector needs.
_ASTRONAUT_CROP = (130, 10, 320, 240)  # x0, y0, x1, y1
FACE_WIDTH_M = 0.15  # the width the face box spans on a person


def scene_intrinsics(
    width: int = 640, height: int = 480, horizontal_fov_rad: float = math.radians(60.0)
) -> Intrinsics:
    fx = (width / 2.0) / math.tan(horizontal_fov_rad / 2.0)
    return Intrinsics(width, height, fx, fx, (width - 1) / 2.0, (height - 1) / 2.0)


@dataclass(frozen=True)
class Occluder:
    """A flat disc (a spoon bowl, a cup) centred on the mouth's line of sight."""

    radius: float = 0.03  # m
    in_front: float = 0.08  # m nearer the camera than the mouth
    paint: bool = True  # also hide the mouth in the colour image
    colour: RGB = (160, 160, 170)


@dataclass(frozen=True)
class Head:
    face_center_in_camera: tuple[float, float, float]  # the face box's centre on the face, optical frame (m)
    occluder: Occluder | None = None


@dataclass(frozen=True, eq=False)
class HeadTruth:
    face_box: FaceBox  # where the detector's box should be
    mouth_pixel: tuple[float, float]
    mouth_in_camera: FloatArray
    mouth_in_base: FloatArray


@dataclass(frozen=True, eq=False)
class FaceScene:
    frame: Frame
    heads: list[HeadTruth] = field(default_factory=list)

    @property
    def depth(self) -> NDArray[np.float32]:
        """The frame's depth image (a synthetic scene always has one)."""
        assert self.frame.depth is not None
        return self.frame.depth


def _astronaut() -> NDArray[np.uint8]:
    from skimage import data  # imported here: only synthetic scenes need scikit-image

    image: NDArray[np.uint8] = data.astronaut()
    return image


def _head_depth(
    intrinsics: Intrinsics, center: FloatArray, shape: tuple[int, int]
) -> tuple[NDArray[np.float32], NDArray[np.bool_]]:
    """A head-like surface: an ellipsoid cap 5 cm deep, 18 cm wide and 24 cm tall, nearest at the centre."""
    height, width = shape
    u = np.arange(width, dtype=np.float64)[np.newaxis, :]
    v = np.arange(height, dtype=np.float64)[:, np.newaxis]
    z0 = float(center[2])
    x = (u - intrinsics.cx) * z0 / intrinsics.fx - center[0]
    y = (v - intrinsics.cy) * z0 / intrinsics.fy - center[1]
    r2 = (x / 0.09) ** 2 + (y / 0.12) ** 2
    inside = r2 < 1.0
    depth = z0 + 0.05 * (1.0 - np.sqrt(np.clip(1.0 - r2, 0.0, 1.0)))
    return depth.astype(np.float32), inside


def face_scene(
    heads: Sequence[Head],
    *,
    width: int = 640,
    height: int = 480,
    intrinsics: Intrinsics | None = None,
    camera_pose: ArrayLike | None = None,
    background_depth: float = 1.5,
    depth_noise_std: float = 0.0,
    seed: int = 0,
    stamp: float = 0.0,
    sequence: int = 0,
) -> FaceScene:
    """An RGB-D frame of the given heads in front of a wall, with each head's ground truth."""
    intr = intrinsics or scene_intrinsics(width, height)
    pose = np.eye(4) if camera_pose is None else np.asarray(camera_pose, dtype=np.float64)
    shape = (intr.height, intr.width)
    gradient = np.linspace(150, 120, intr.width, dtype=np.float32)[np.newaxis, :, np.newaxis]
    rgb = np.broadcast_to(gradient, (*shape, 3)).copy()
    depth = np.full(shape, background_depth, dtype=np.float32)
    photo = _astronaut()
    x0, y0, x1, y1 = _ASTRONAUT_CROP
    crop = photo[y0:y1, x0:x1]
    truths: list[HeadTruth] = []

    # Paste far heads first so nearer ones cover them.
    for head in sorted(heads, key=lambda h: -h.face_center_in_camera[2]):
        center = np.asarray(head.face_center_in_camera, dtype=np.float64)
        box_px = intr.fx * FACE_WIDTH_M / center[2]
        scale = box_px / ASTRONAUT_FACE_BOX.width
        cu = intr.fx * center[0] / center[2] + intr.cx
        cv = intr.fy * center[1] / center[2] + intr.cy
        bx, by = ASTRONAUT_FACE_BOX.center
        # Photograph pixel -> scene pixel for this head: scale about the face box's centre.
        origin = np.array([cu - bx * scale, cv - by * scale])

        def to_scene(
            px: float, py: float, origin: FloatArray = origin, scale: float = scale
        ) -> tuple[float, float]:
            return float(origin[0] + px * scale), float(origin[1] + py * scale)

        # Paste the scaled crop with clipping at the frame's edges.
        left, top = to_scene(x0, y0)
        size = (round(crop.shape[1] * scale), round(crop.shape[0] * scale))
        resized = cv2.resize(crop, size, interpolation=cv2.INTER_AREA)
        left_i, top_i = round(left), round(top)
        sx0, sy0 = max(0, -left_i), max(0, -top_i)
        dx0, dy0 = max(0, left_i), max(0, top_i)
        w = min(resized.shape[1] - sx0, intr.width - dx0)
        h = min(resized.shape[0] - sy0, intr.height - dy0)
        if w > 0 and h > 0:
            rgb[dy0 : dy0 + h, dx0 : dx0 + w] = resized[sy0 : sy0 + h, sx0 : sx0 + w]

        head_depth, inside = _head_depth(intr, center, shape)
        depth = np.where(inside, np.minimum(depth, head_depth), depth)

        mouth_px = to_scene(*ASTRONAUT_MOUTH)
        mu, mv = round(mouth_px[0]), round(mouth_px[1])
        in_view = 0 <= mu < intr.width and 0 <= mv < intr.height
        mouth_z = float(head_depth[mv, mu]) if in_view else float(center[2])
        mouth_cam = deproject(mouth_px, mouth_z, intr)
        fx0, fy0 = to_scene(ASTRONAUT_FACE_BOX.x, ASTRONAUT_FACE_BOX.y)
        truths.append(
            HeadTruth(
                face_box=FaceBox(round(fx0), round(fy0), round(box_px), round(box_px)),
                mouth_pixel=mouth_px,
                mouth_in_camera=mouth_cam,
                mouth_in_base=camera_to_base(mouth_cam, pose),
            )
        )

        if head.occluder is not None:
            occ = head.occluder
            z_occ = mouth_z - occ.in_front
            radius_px = round(intr.fx * occ.radius / z_occ)
            disc = np.zeros(shape, np.uint8)
            cv2.circle(disc, (mu, mv), radius_px, 255, -1)
            depth = np.where(disc > 0, np.minimum(depth, z_occ), depth).astype(np.float32)
            if occ.paint:
                rgb[disc > 0] = occ.colour

    if depth_noise_std > 0.0:
        depth = depth + np.random.default_rng(seed).normal(0.0, depth_noise_std, shape).astype(np.float32)
    frame = Frame(
        rgb=np.clip(rgb, 0, 255).astype(np.uint8),
        depth=depth.astype(np.float32),
        stamp=stamp,
        intrinsics=intr,
        camera_pose=pose,
        sequence=sequence,
    )
    # Report heads in the order given.
    order = sorted(range(len(heads)), key=lambda i: -heads[i].face_center_in_camera[2])
    by_input = [truths[order.index(i)] for i in range(len(heads))]
    return FaceScene(frame, by_input)
