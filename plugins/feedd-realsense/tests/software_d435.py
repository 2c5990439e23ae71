"""A RealSense made in software (librealsense's software device), fed with synthetic RGB-D frames.

The scene: a table 0.8 m away with a 0.5 m near box in the middle of the view; the colour image's
red channel counts the frames. ``unplug`` stops the frames and makes the device unfindable, as
pulling the cable does; ``plug_in`` brings a fresh device with the same serial.
"""

from __future__ import annotations

import contextlib
import threading
import time

import numpy as np
import pyrealsense2 as rs
from feedd.drivers.protocol import DriverError

SERIAL = "823112060000"
TABLE_M, BOX_M = 0.8, 0.5


class SoftwareD435:
    def __init__(self, width: int = 64, height: int = 48, fps: int = 30, serial: str = SERIAL) -> None:
        self.width, self.height, self.fps, self.serial = width, height, fps, serial
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._plugged = False
        self.device: rs.software_device | None = None
        self.plug_in()
        self._thread = threading.Thread(target=self._feed, name="software-d435", daemon=True)
        self._thread.start()

    def _intrinsics(self) -> rs.intrinsics:
        intr = rs.intrinsics()
        intr.width, intr.height = self.width, self.height
        intr.fx = intr.fy = 0.9 * self.width
        intr.ppx, intr.ppy = self.width / 2, self.height / 2
        intr.model = rs.distortion.none
        intr.coeffs = [0.0] * 5
        return intr

    def _stream(self, kind: rs.stream, uid: int, fmt: rs.format, bpp: int) -> rs.video_stream:
        stream = rs.video_stream()
        stream.type, stream.index, stream.uid = kind, 0, uid
        stream.width, stream.height, stream.fps, stream.bpp, stream.fmt = (
            self.width,
            self.height,
            self.fps,
            bpp,
            fmt,
        )
        stream.intrinsics = self._intrinsics()
        return stream

    def plug_in(self) -> None:
        device = rs.software_device()
        device.register_info(rs.camera_info.name, "Intel RealSense D435 (software)")
        device.register_info(rs.camera_info.serial_number, self.serial)
        depth = device.add_sensor("Stereo Module")
        color = device.add_sensor("RGB Camera")
        depth_profile = depth.add_video_stream(self._stream(rs.stream.depth, 0, rs.format.z16, 2))
        color_profile = color.add_video_stream(self._stream(rs.stream.color, 1, rs.format.rgb8, 3))
        depth.add_read_only_option(rs.option.depth_units, 0.001)
        extrinsics = rs.extrinsics()
        extrinsics.rotation = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
        extrinsics.translation = [0.0, 0.0, 0.0]
        depth_profile.register_extrinsics_to(color_profile, extrinsics)
        device.create_matcher(rs.matchers.dlr_c)
        with self._lock:
            self.device = device
            self._sensors = ((depth, depth_profile, 2), (color, color_profile, 3))
            self._plugged = True

    def unplug(self) -> None:
        with self._lock:
            self._plugged = False

    def find(self, serial: str | None) -> rs.device:
        with self._lock:
            if not self._plugged or serial not in (None, self.serial):
                raise DriverError(f"no RealSense camera with serial {serial} is connected (connected: none)")
            return self.device

    def _images(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        depth = np.full((self.height, self.width), round(TABLE_M * 1000), np.uint16)
        h, w = self.height // 4, self.width // 4
        depth[h : 3 * h, w : 3 * w] = round(BOX_M * 1000)
        color = np.zeros((self.height, self.width, 3), np.uint8)
        color[..., 0] = n % 256
        color[..., 1] = 128
        return depth, color

    def _feed(self) -> None:
        n = 0
        while not self._stop.wait(1.0 / self.fps):
            with self._lock:
                if not self._plugged:
                    continue
                sensors = self._sensors
            n += 1
            depth, color = self._images(n)
            stamp = time.time() * 1000
            for (sensor, profile, bpp), pixels in zip(sensors, (depth, color), strict=True):
                frame = rs.software_video_frame()
                frame.pixels, frame.bpp, frame.stride = pixels, bpp, self.width * bpp
                frame.timestamp, frame.frame_number = stamp, n
                frame.domain = rs.timestamp_domain.hardware_clock
                frame.profile = profile.as_video_stream_profile()
                if bpp == 2:
                    frame.depth_units = 0.001
                with contextlib.suppress(RuntimeError):  # the sensor is closed (the camera reconnects)
                    sensor.on_video_frame(frame)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
