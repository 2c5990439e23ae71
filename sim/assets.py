"""Files the simulation generates at start-up: the arm's URDF (Panda + spoon frame + camera), the face.

Nothing binary is committed: the Panda comes from pybullet_data, the face from scikit-image's
public-domain astronaut photograph. Files go to one temporary folder per process, removed at exit.
"""

from __future__ import annotations

import atexit
import shutil
import tempfile
import threading
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pybullet_data
from numpy.typing import NDArray

from sim.spoon import (
    HAND_TO_TOOL_POSITION,
    HAND_TO_TOOL_ROTATION,
    SPOON_CAMERA_EYE,
    rotation_rpy,
    spoon_camera_rotation,
)

TOOL_LINK = "spoon"
SPOON_CAMERA_LINK = "spoon_camera"

_lock = threading.Lock()
_folder: Path | None = None


def _asset_folder() -> Path:
    global _folder
    if _folder is None:
        _folder = Path(tempfile.mkdtemp(prefix="feedd-sim-"))
        atexit.register(shutil.rmtree, _folder, True)
    return _folder


def prepare_assets() -> Path:
    """Write every generated asset and return their folder. The daemon does it once and hands the
    folder to each physics process (``use_asset_folder``): a process writing its own would leave a
    folder behind at every world (it ends without running atexit) and import skimage each time."""
    robot_urdf()
    face_texture()
    return _asset_folder()


def use_asset_folder(folder: Path) -> None:
    """In a physics process: read the assets the daemon prepared (``prepare_assets``)."""
    global _folder
    with _lock:
        _folder = folder


def _vec(values: tuple[float, ...] | list[float]) -> str:
    return " ".join(f"{v:.6f}" for v in values)


def _spoon_urdf() -> str:
    tool_rpy = _vec(rotation_rpy(HAND_TO_TOOL_ROTATION))
    camera_rpy = _vec(rotation_rpy(spoon_camera_rotation()))
    # The tool frame is where the held spoon's bowl is: a frame with no shape (the spoon is a body of
    # its own, sim/tools.py). The inertial origin is the link frame so calculateJacobian's local point
    # (0, 0, 0), which is relative to the centre of mass, is the tool point itself.
    return f"""
  <link name="{TOOL_LINK}">
    <inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="0.001"/>
      <inertia ixx="1e-7" ixy="0" ixz="0" iyy="1e-7" iyz="0" izz="1e-7"/></inertial>
  </link>
  <joint name="spoon_mount" type="fixed">
    <parent link="panda_hand"/><child link="{TOOL_LINK}"/>
    <origin xyz="{_vec(HAND_TO_TOOL_POSITION)}" rpy="{tool_rpy}"/>
  </joint>
  <link name="{SPOON_CAMERA_LINK}">
    <inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="0.005"/>
      <inertia ixx="1e-7" ixy="0" ixz="0" iyy="1e-7" iyz="0" izz="1e-7"/></inertial>
    <visual><origin xyz="0 0 -0.012" rpy="0 0 0"/><geometry><box size="0.012 0.012 0.012"/></geometry>
      <material name="camera_black"><color rgba="0.1 0.1 0.1 1"/></material></visual>
  </link>
  <joint name="spoon_camera_mount" type="fixed">
    <parent link="{TOOL_LINK}"/><child link="{SPOON_CAMERA_LINK}"/>
    <origin xyz="{_vec(tuple(SPOON_CAMERA_EYE))}" rpy="{camera_rpy}"/>
  </joint>
"""


def robot_urdf() -> Path:
    """The Panda from pybullet_data with the spoon's tool frame and its camera fixed to the hand."""
    with _lock:
        path = _asset_folder() / "panda_spoon_frame.urdf"
        if not path.exists():
            panda_dir = Path(pybullet_data.getDataPath()) / "franka_panda"
            text = (panda_dir / "panda.urdf").read_text()
            # Render the collision meshes: ~3 k triangles instead of the visual meshes' ~100 k, which
            # made TinyRenderer take 35 ms for even a 160x120 frame; grey so the arm shows on the cloth.
            text = text.replace("package://meshes/visual/", "package://meshes/collision/")
            text = text.replace("package://meshes/", f"{panda_dir / 'meshes'}/")
            text = text.replace('rgba="1. 1. 1. 1."', 'rgba="0.78 0.78 0.80 1"')
            text = text.replace("</robot>", _spoon_urdf() + "</robot>")
            path.write_text(text)
        return path


@dataclass(frozen=True)
class FaceTexture:
    path: Path
    width_m: float  # size of the textured quad
    height_m: float
    mouth_uv: tuple[float, float]  # mouth centre in texture coordinates (u right, v down, 0..1)
    # The same photograph with the mouth drawn open (``open_mouth``): same size, same mouth point.
    open_mouth_path: Path


# Crop of skimage.data.astronaut() around the face (rows, columns in pixels), and the mouth in it.
# 1.58 mm per pixel makes the 95-pixel Haar face box about 15 cm wide, a real face's width.
_FACE_ROWS = (25, 195)
_FACE_COLUMNS = (150, 300)
_MOUTH_PIXEL = (142, 225)  # (row, column) in the full photograph
_METRES_PER_PIXEL = 0.00158


@dataclass(frozen=True)
class MouthOpening:
    """How the open-mouth texture is drawn, in pixels of the full photograph. The lips part at
    ``split_row`` (through the teeth of her smile, so each lip keeps its row of teeth): the rows above
    move up by up to ``upper_lift_px`` (fading to 0 at ``nose_row``), the rows below down by up to
    ``jaw_drop_px`` (fading to 0 at ``chin_row``), both scaled by an ellipse's profile across the
    ``half_width_px`` either side of ``centre_column`` (0 at the lip corners); the gap between them is
    the mouth's dark inside. Measured with dlib's 68 landmarks on the photograph (once, by hand): the
    lip corners are at columns 201 and 246, the inner lips at rows 141-150, the mouth-aspect ratio of
    the smile 0.18; with the mouth open 0.37. The lift and the drop differ by 5 px so the lips' centroid
    moves little (dlib puts it 4 px, 7 mm, lower than on the closed mouth): the sim keeps one mouth
    point for both textures."""

    centre_column: int = 224
    half_width_px: int = 23
    split_row: int = 146
    upper_lift_px: int = 7
    jaw_drop_px: int = 12
    nose_row: int = 128
    chin_row: int = 188
    inside_rgb: tuple[int, int, int] = (52, 16, 20)


OPEN_MOUTH = MouthOpening()


def open_mouth(photo: NDArray[np.uint8], opening: MouthOpening = OPEN_MOUTH) -> NDArray[np.uint8]:
    """``photo`` (the full astronaut, RGB) with the mouth drawn open: the lips moved apart by a smooth
    vertical warp and the gap between them filled with the mouth's dark inside."""
    rows, columns = photo.shape[:2]
    x = np.arange(columns, dtype=np.float32)[np.newaxis, :]
    y = np.arange(rows, dtype=np.float32)[:, np.newaxis]
    # Across the mouth: an ellipse's profile, 1 at the centre and 0 at the corners, so the gap is an
    # oval and the lips stay joined at the corners.
    off_centre = np.clip(np.abs(x - opening.centre_column) / opening.half_width_px, 0.0, 1.0)
    across = np.sqrt(1.0 - off_centre**2).astype(np.float32)
    lift = opening.upper_lift_px * across
    drop = opening.jaw_drop_px * across
    top_edge = opening.split_row - lift  # where the upper lip's inner edge lands
    bottom_edge = opening.split_row + drop  # and the lower lip's
    # An inverse map: each output pixel reads the photograph's pixel that moved there.
    above = np.clip((y - opening.nose_row) / np.maximum(top_edge - opening.nose_row, 1.0), 0.0, 1.0)
    below = np.clip((opening.chin_row - y) / np.maximum(opening.chin_row - bottom_edge, 1.0), 0.0, 1.0)
    source_y = np.where(y < top_edge, y + lift * above, y - drop * below).astype(np.float32)
    source_x = np.broadcast_to(x, (rows, columns)).astype(np.float32)
    warped = cv2.remap(photo, source_x, source_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    inside_mask = ((y > top_edge) & (y < bottom_edge)).astype(np.float32)
    # Blurred: no jagged edge for a detector to key on.
    gap = np.asarray(cv2.GaussianBlur(inside_mask, (3, 3), 0), dtype=np.float32)[..., np.newaxis]
    inside = np.array(opening.inside_rgb, dtype=np.float32)
    out = warped.astype(np.float32) * (1.0 - gap) + inside * gap
    return np.clip(out + 0.5, 0, 255).astype(np.uint8)


def _write_rgb(path: Path, rgb: NDArray[np.uint8]) -> None:
    cv2.imwrite(str(path), cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2BGR))


def face_texture() -> FaceTexture:
    with _lock:
        path = _asset_folder() / "face.png"
        open_path = _asset_folder() / "face_mouth_open.png"
        if not (path.exists() and open_path.exists()):
            # Imported only to make the files: skimage takes a second to import, in every world's process.
            from skimage import data

            photo = np.asarray(data.astronaut())
            crop = (slice(*_FACE_ROWS), slice(*_FACE_COLUMNS))
            _write_rgb(path, photo[crop])
            _write_rgb(open_path, open_mouth(photo)[crop])
        rows = _FACE_ROWS[1] - _FACE_ROWS[0]
        columns = _FACE_COLUMNS[1] - _FACE_COLUMNS[0]
        mouth_uv = (
            (_MOUTH_PIXEL[1] - _FACE_COLUMNS[0]) / columns,
            (_MOUTH_PIXEL[0] - _FACE_ROWS[0]) / rows,
        )
        return FaceTexture(path, columns * _METRES_PER_PIXEL, rows * _METRES_PER_PIXEL, mouth_uv, open_path)
