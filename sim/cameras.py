"""Simulated cameras: TinyRenderer images with OpenCV-convention poses and pinhole intrinsics.

The physics process renders a camera when it is due and puts the frame into the camera's slot; the
controller's ``Camera`` reads the newest frame from there without waiting.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pybullet as pb
from numpy.typing import NDArray

from feedd.drivers.protocol import FloatArray, Frame, Health, HealthReport, Intrinsics

# From the light's side and a little above the person, so the face is lit; ambient high enough
# that the white cloth comes out near white (the spoon check's Otsu calibration wants contrast).
_LIGHT_DIRECTION = [0.4, -0.4, 1.0]
_AMBIENT, _DIFFUSE, _SPECULAR = 0.65, 0.45, 0.05
_GL_FROM_CV = np.diag([1.0, -1.0, -1.0, 1.0])  # OpenGL camera axes: x right, y up, looking down -z


@dataclass(frozen=True)
class CameraSpec:
    name: str
    width: int
    height: int
    vertical_fov_deg: float
    near: float  # m
    far: float  # m
    with_depth: bool

    @property
    def intrinsics(self) -> Intrinsics:
        focal = (self.height / 2.0) / math.tan(math.radians(self.vertical_fov_deg) / 2.0)
        # OpenGL's pixel centres sit at half-integers, OpenCV's at integers: the axis is at (w-1)/2.
        return Intrinsics(
            self.width, self.height, fx=focal, fy=focal, cx=(self.width - 1) / 2.0, cy=(self.height - 1) / 2.0
        )

    def projection_matrix(self) -> list[float]:
        return list(
            pb.computeProjectionMatrixFOV(
                fov=self.vertical_fov_deg, aspect=self.width / self.height, nearVal=self.near, farVal=self.far
            )
        )


def view_matrix(camera_pose: FloatArray) -> list[float]:
    """PyBullet's view matrix (column-major, OpenGL axes) for an OpenCV optical frame at ``camera_pose``."""
    world_from_gl = np.asarray(camera_pose, dtype=float) @ _GL_FROM_CV
    return np.linalg.inv(world_from_gl).T.reshape(-1).tolist()


def metric_depth(buffer: NDArray[np.float32], near: float, far: float) -> NDArray[np.float32]:
    """Depth along the optical axis (m) from an OpenGL depth buffer; 0 where nothing was hit."""
    z = np.asarray(buffer, dtype=np.float64)
    depth = far * near / (far - (far - near) * z)
    depth[z >= 1.0 - 1e-7] = 0.0  # like an RGB-D sensor: no return is 0, not "far"
    return depth.astype(np.float32)


def render(client: int, spec: CameraSpec, camera_pose: FloatArray, stamp: float, sequence: int) -> Frame:
    _, _, rgba, depth_buffer, _ = pb.getCameraImage(
        spec.width,
        spec.height,
        viewMatrix=view_matrix(camera_pose),
        projectionMatrix=spec.projection_matrix(),
        renderer=pb.ER_TINY_RENDERER,
        shadow=0,
        lightDirection=_LIGHT_DIRECTION,
        lightAmbientCoeff=_AMBIENT,
        lightDiffuseCoeff=_DIFFUSE,
        lightSpecularCoeff=_SPECULAR,
        flags=pb.ER_NO_SEGMENTATION_MASK,
        physicsClientId=client,
    )
    pixels = np.asarray(rgba, dtype=np.uint8).reshape(spec.height, spec.width, 4)
    depth = None
    if spec.with_depth:
        buffer = np.asarray(depth_buffer, dtype=np.float32).reshape(spec.height, spec.width)
        depth = metric_depth(buffer, spec.near, spec.far)
    return Frame(
        rgb=np.ascontiguousarray(pixels[:, :, :3]),
        depth=depth,
        stamp=stamp,
        intrinsics=spec.intrinsics,
        camera_pose=np.array(camera_pose, dtype=float),
        sequence=sequence,
    )


class CameraSlot:
    """Rate and newest frame of one camera: the daemon's copy (which its Camera reads) or the physics
    process's (which it renders into)."""

    def __init__(self, spec: CameraSpec, rate_hz: float) -> None:
        self.spec = spec
        self._lock = threading.Lock()
        self._rate = float(rate_hz)
        self._rate_changed = True
        self._latest: Frame | None = None
        self.renders = 0
        # Fault injection (sim/faults.py). Stopped: renders are dropped, latest() keeps the last frame.
        # Frozen: new stamps and sequence numbers, but the pixels of the frame the freeze began on.
        self.stopped = False
        self.frozen_on: Frame | None = None
        self.frozen = False
        self.stall_next_render_s = 0.0

    def set_rate(self, hz: float) -> None:
        if not math.isfinite(hz) or hz < 0:
            raise ValueError(f"camera rate must be a finite number >= 0, got {hz!r}")
        with self._lock:
            self._rate = float(hz)
            self._rate_changed = True

    @property
    def rate(self) -> float:
        return self._rate

    def take_rate_change(self) -> tuple[float, bool]:
        with self._lock:
            changed, self._rate_changed = self._rate_changed, False
            return self._rate, changed

    def publish(self, frame: Frame) -> None:
        with self._lock:
            self.renders += 1
            if self.stopped:
                return
            if self.frozen:
                stuck = self.frozen_on or self._latest or frame
                self.frozen_on = stuck
                frame = Frame(
                    stuck.rgb, stuck.depth, frame.stamp, frame.intrinsics, frame.camera_pose, frame.sequence
                )
            self._latest = frame

    def take_stall(self) -> float:
        """Seconds the next render must stall for (fault injection), once."""
        with self._lock:
            stall, self.stall_next_render_s = self.stall_next_render_s, 0.0
            return stall

    def latest(self) -> Frame | None:
        with self._lock:
            return self._latest


class CameraSchedule:
    """When a camera is next due, in sim time. Physics thread only."""

    def __init__(self, slot: CameraSlot) -> None:
        self.slot = slot
        self._next_due: float | None = None
        self._sequence = 0

    def due(self, now: float) -> bool:
        rate, changed = self.slot.take_rate_change()
        if rate <= 0:
            self._next_due = None
            return False
        if changed or self._next_due is None:
            self._next_due = now  # a camera that is (re)started renders at once
        if now + 1e-9 < self._next_due:
            return False
        period = 1.0 / rate
        self._next_due += period
        if self._next_due <= now:  # fell behind (rate raised): do not render a burst to catch up
            self._next_due = now + period
        return True

    def next_sequence(self) -> int:
        self._sequence += 1
        return self._sequence


class SimCamera:
    """The Camera protocol over a CameraSlot."""

    def __init__(self, slot: CameraSlot, engine_health: Callable[[], HealthReport]) -> None:
        self._slot = slot
        self._engine_health = engine_health

    @property
    def name(self) -> str:
        return self._slot.spec.name

    @property
    def intrinsics(self) -> Intrinsics:
        return self._slot.spec.intrinsics

    def latest(self) -> Frame | None:
        return self._slot.latest()

    def set_rate(self, hz: float) -> None:
        self._slot.set_rate(hz)

    def health(self) -> HealthReport:
        engine = self._engine_health()
        if engine.status != Health.OK:
            return engine
        if self._slot.rate <= 0:
            return HealthReport(Health.OK, "stopped (rate 0)")
        return HealthReport(Health.OK, f"{self._slot.rate:g} Hz")
