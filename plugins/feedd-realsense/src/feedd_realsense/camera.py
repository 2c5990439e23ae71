"""A RealSense RGB-D camera as a feedd Camera: colour plus depth aligned to colour, in a thread of its own.

The camera thread opens the device's colour and depth sensors at the configured mode, takes each
frameset from a syncer, aligns depth to colour (``rs.align``), converts it (RGB uint8, depth float32
metres) and publishes it as the latest Frame, at most ``set_rate`` frames a second of clock time.
``latest`` and ``health`` only read what it published. When no frame comes for ``frame_timeout_s``
(the cable was pulled) the camera reports DISCONNECTED, closes the sensors and looks for the device
again, by serial, every ``_RECONNECT_S``, until frames flow again.

Sensors are opened directly rather than through ``rs.pipeline`` so that the same code runs on a real
D435 and on librealsense's software device, which the tests feed with frames.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
import pyrealsense2 as rs
from feedd.drivers.protocol import DriverError, Frame, Health, HealthReport, Intrinsics

from feedd_realsense.settings import CameraSettings, parse_settings

_RECONNECT_S = 0.5
DeviceFinder = Callable[[str | None], Any]  # serial (None: the only one) -> rs.device; raises DriverError


def find_device(serial: str | None, context: Any = None) -> Any:
    """The connected RealSense with ``serial``; a DriverError that lists what is connected otherwise."""
    devices = list((context or rs.context()).query_devices())
    serials = [d.get_info(rs.camera_info.serial_number) for d in devices]
    if serial is None:
        if len(devices) == 1:
            return devices[0]
        found = ", ".join(serials) or "none"
        raise DriverError(
            f"{len(devices)} RealSense cameras connected (serials: {found}): set the camera's serial "
            "in driver.settings.cameras.NAME.serial"
        )
    for device, candidate in zip(devices, serials, strict=True):
        if candidate == serial:
            return device
    raise DriverError(
        f"no RealSense camera with serial {serial} is connected (connected: {', '.join(serials) or 'none'}): "
        "check the USB 3 cable and the serial in driver.settings.cameras"
    )


def _profile(sensor: Any, stream: Any, fmt: Any, settings: CameraSettings, what: str) -> Any:
    modes = []
    for profile in sensor.get_stream_profiles():
        if profile.stream_type() != stream or not profile.is_video_stream_profile():
            continue
        video = profile.as_video_stream_profile()
        modes.append((video.width(), video.height(), video.fps()))
        if (video.width(), video.height(), video.fps()) == (
            settings.width,
            settings.height,
            settings.fps,
        ) and profile.format() == fmt:
            return profile
    have = ", ".join(f"{w}x{h}@{f}" for w, h, f in sorted(set(modes))) or "none"
    raise DriverError(
        f"the camera cannot stream {what} at {settings.width}x{settings.height} {settings.fps} fps "
        f"(it has {have}): change width/height/fps in driver.settings.cameras"
    )


def _sensor_with(device: Any, stream: Any) -> Any:
    for sensor in device.query_sensors():
        if any(profile.stream_type() == stream for profile in sensor.get_stream_profiles()):
            return sensor
    return None


class _Streams:
    """A device's open colour (and depth) sensors feeding one syncer."""

    def __init__(self, device: Any, settings: CameraSettings) -> None:
        self._sensors: list[Any] = []
        # By the streams a sensor has (a software device's sensors have no colour or depth class).
        color = _sensor_with(device, rs.stream.color)
        depth = _sensor_with(device, rs.stream.depth)
        if color is None:
            raise DriverError("the camera has no colour sensor")
        wanted = [(color, _profile(color, rs.stream.color, rs.format.rgb8, settings, "colour"))]
        if settings.depth:
            if depth is None:
                raise DriverError("the camera has no depth sensor: set depth = false for a colour camera")
            wanted.append((depth, _profile(depth, rs.stream.depth, rs.format.z16, settings, "depth")))
        self.syncer = rs.syncer()
        self.align = rs.align(rs.stream.color)
        intrinsics = wanted[0][1].as_video_stream_profile().get_intrinsics()
        self.intrinsics = Intrinsics(
            intrinsics.width, intrinsics.height, intrinsics.fx, intrinsics.fy, intrinsics.ppx, intrinsics.ppy
        )
        for sensor, profile in wanted:
            sensor.open(profile)
            self._sensors.append(sensor)
            sensor.start(self.syncer)

    def close(self) -> None:
        for sensor in self._sensors:
            try:
                sensor.stop()
                sensor.close()
            except RuntimeError:
                pass  # already gone with the device
        self._sensors = []


class RealSenseCamera:
    """The Camera protocol over the camera thread's slot."""

    def __init__(
        self,
        name: str,
        settings: CameraSettings,
        clock: Callable[[], float],
        finder: DeviceFinder | None = None,
    ) -> None:
        self._name = name
        self._settings = settings
        self._clock = clock
        # Looked up when called, not when defined: a test (or a composite driver's) can put a
        # software device in its place.
        self._finder = finder or find_device
        self._pose = settings.pose_matrix()
        self._lock = threading.Lock()
        self._latest: Frame | None = None
        self._rate = 0.0
        self._last_publish = -np.inf
        self._sequence = 0
        self._health = HealthReport(Health.OK)
        self._stop = threading.Event()
        # Open once here so that a missing camera or a wrong mode is an error at start, not a fault later.
        self._streams: _Streams | None = _Streams(self._finder(settings.serial), settings)
        self._intrinsics = self._streams.intrinsics
        self._thread = threading.Thread(target=self._run, name=f"feedd-realsense-{name}", daemon=True)
        self._thread.start()

    @property
    def name(self) -> str:
        return self._name

    @property
    def intrinsics(self) -> Intrinsics:
        return self._intrinsics

    def latest(self) -> Frame | None:
        return self._latest

    def set_rate(self, hz: float) -> None:
        if not np.isfinite(hz) or hz < 0:
            raise DriverError(f"camera rate must be a finite number of frames per second >= 0, got {hz!r}")
        self._rate = float(hz)

    def health(self) -> HealthReport:
        return self._health

    def _convert(self, frames: Any) -> Frame | None:
        if self._settings.depth:
            if not (frames.get_color_frame() and frames.get_depth_frame()):
                return None  # the syncer's partial set: wait for a pair
            frames = self._streams.align.process(frames) if self._streams is not None else frames
        color = frames.get_color_frame()
        if not color:
            return None
        rgb = np.array(np.asanyarray(color.get_data()), dtype=np.uint8)
        depth = None
        if self._settings.depth:
            raw = frames.get_depth_frame()
            depth = (np.asanyarray(raw.get_data()).astype(np.float32) * np.float32(raw.get_units())).astype(
                np.float32
            )
        self._sequence += 1
        return Frame(rgb, depth, self._clock(), self._intrinsics, self._pose.copy(), self._sequence)

    def _reconnect(self) -> None:
        try:
            self._streams = _Streams(self._finder(self._settings.serial), self._settings)
        except (DriverError, RuntimeError) as err:
            self._health = HealthReport(Health.DISCONNECTED, f"camera {self._name}: reconnecting: {err}")
            self._stop.wait(_RECONNECT_S)

    def _run(self) -> None:
        timeout_ms = round(self._settings.frame_timeout_s * 1000)
        while not self._stop.is_set():
            if self._streams is None:
                self._reconnect()
                continue
            try:
                frames = self._streams.syncer.wait_for_frames(timeout_ms)
            except RuntimeError:  # "Frame didn't arrive within ..." : unplugged, or the stream died
                self._health = HealthReport(
                    Health.DISCONNECTED,
                    f"camera {self._name}: no frame for {self._settings.frame_timeout_s} s (unplugged?); "
                    "reconnecting",
                )
                self._streams.close()
                self._streams = None
                continue
            now = self._clock()
            if self._rate <= 0 or now - self._last_publish < 1.0 / self._rate - 1e-3:
                self._health = HealthReport(Health.OK)
                continue  # the device streams at its own rate; feedd takes what it asked for
            frame = self._convert(frames)
            if frame is not None:
                self._last_publish = now
                self._latest = frame
                self._health = HealthReport(Health.OK)

    def close(self) -> None:
        self._stop.set()
        if threading.current_thread() is not self._thread:
            self._thread.join(timeout=3.0)
        if self._streams is not None:
            self._streams.close()
            self._streams = None


def open_cameras(
    raw: Mapping[str, object], clock: Callable[[], float], finder: DeviceFinder | None = None
) -> dict[str, RealSenseCamera]:
    """Open every camera of ``raw`` (the cameras' settings table); DriverError naming the camera that
    is missing or cannot stream its mode, and then none is left open."""
    settings = parse_settings(raw)
    opened: dict[str, RealSenseCamera] = {}
    try:
        for name, camera in settings.cameras.items():
            try:
                opened[name] = RealSenseCamera(name, camera, clock, finder)
            except DriverError as err:
                raise DriverError(f"camera {name!r} (driver.settings.cameras.{name}): {err}") from None
            except RuntimeError as err:  # librealsense's own: the device is busy, the USB link failed
                raise DriverError(f"camera {name!r} (driver.settings.cameras.{name}): {err}") from None
    except BaseException:
        for camera_ in opened.values():
            camera_.close()
        raise
    return opened
