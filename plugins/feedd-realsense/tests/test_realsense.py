"""The RealSense camera over librealsense's software device: no camera needed."""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable, Iterator

import numpy as np
import pytest
from feedd.drivers import conformance
from feedd.drivers.protocol import Camera, Driver, DriverError, Health
from feedd.errors import ConfigError

from feedd_realsense.camera import RealSenseCamera, open_cameras
from feedd_realsense.settings import parse_settings

from .software_d435 import BOX_M, SERIAL, TABLE_M, SoftwareD435


@pytest.fixture
def device() -> Iterator[SoftwareD435]:
    d435 = SoftwareD435()
    try:
        yield d435
    finally:
        d435.close()


def _settings(**camera: object) -> dict[str, object]:
    return {"cameras": {"scene": {"serial": SERIAL, "width": 64, "height": 48, "fps": 30, **camera}}}


def _clock() -> float:
    return time.monotonic()


def _wait_for(predicate: Callable[[], bool], seconds: float = 3.0) -> bool:
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.01)
    return False


def test_frames_are_aligned_rgbd_in_metres_with_the_device_intrinsics(device: SoftwareD435) -> None:
    cameras = open_cameras(_settings(frame_timeout_s=0.3), _clock, device.find)
    camera = cameras["scene"]
    try:
        assert isinstance(camera, Camera)
        assert camera.intrinsics.fx == pytest.approx(0.9 * 64) and camera.intrinsics.cx == 32
        camera.set_rate(10.0)
        assert _wait_for(lambda: camera.latest() is not None)
        first = camera.latest()
        assert first is not None
        assert _wait_for(lambda: camera.latest().sequence > first.sequence)  # type: ignore[union-attr]
        frame = camera.latest()
        assert frame is not None and frame.depth is not None
        assert frame.rgb.shape == (48, 64, 3) and frame.rgb.dtype == np.uint8
        assert frame.depth.dtype == np.float32
        assert frame.depth[24, 32] == pytest.approx(BOX_M, abs=1e-3)
        assert frame.depth[2, 2] == pytest.approx(TABLE_M, abs=1e-3)
        assert frame.stamp > first.stamp and frame.stamp <= _clock()
        # 10 Hz asked of a 30 fps device: about a third of its frames are published.
        gap = frame.stamp - first.stamp
        assert gap > 0.05
    finally:
        camera.close()


def test_set_rate_zero_stops_the_frames(device: SoftwareD435) -> None:
    camera = open_cameras(_settings(), _clock, device.find)["scene"]
    try:
        camera.set_rate(30.0)
        assert _wait_for(lambda: camera.latest() is not None)
        camera.set_rate(0.0)
        time.sleep(0.1)
        before = camera.latest()
        time.sleep(0.3)
        assert camera.latest() is before
    finally:
        camera.close()


def test_an_unplugged_camera_reports_disconnected_and_comes_back(device: SoftwareD435) -> None:
    camera = open_cameras(_settings(frame_timeout_s=0.2), _clock, device.find)["scene"]
    try:
        camera.set_rate(30.0)
        assert _wait_for(lambda: camera.latest() is not None)
        device.unplug()
        assert _wait_for(lambda: camera.health().status is Health.DISCONNECTED)
        assert "reconnecting" in camera.health().detail
        stale = camera.latest()
        device.plug_in()  # a fresh device, same serial: as after the cable is back
        assert _wait_for(lambda: camera.health().status is Health.OK and camera.latest() is not stale, 5.0)
    finally:
        camera.close()


def test_a_missing_camera_is_a_clear_error(device: SoftwareD435) -> None:
    with pytest.raises(DriverError, match=r"camera 'scene'.*no RealSense camera with serial 1234"):
        open_cameras(_settings(serial="1234"), _clock, device.find)


def test_a_wrong_resolution_names_what_the_camera_has(device: SoftwareD435) -> None:
    with pytest.raises(DriverError, match=r"cannot stream colour at 1280x720 30 fps \(it has 64x48@30\)"):
        open_cameras(_settings(width=1280, height=720), _clock, device.find)


def test_settings_are_strict() -> None:
    with pytest.raises(ConfigError, match=r"driver\.settings\.cameras\.scene\.fps: "):
        parse_settings(_settings(fps="30"))
    with pytest.raises(ConfigError, match=r"cameras\.scene\.exposure: unknown setting"):
        parse_settings(_settings(exposure=10))


def test_the_real_finder_says_no_camera_is_connected() -> None:
    # This machine has no RealSense: the real lookup must say so, naming what to fix.
    with pytest.raises(DriverError, match="no RealSense camera with serial 42"):
        RealSenseCamera("scene", parse_settings(_settings(serial="42")).cameras["scene"], _clock)


class _WallClock:
    def __init__(self) -> None:
        self._start = time.monotonic()

    def now(self) -> float:
        return time.monotonic() - self._start

    async def advance(self, dt: float) -> None:
        await asyncio.sleep(dt)


async def test_the_cameras_pass_the_conformance_check(device: SoftwareD435) -> None:
    clock = _WallClock()
    cameras = open_cameras(_settings(), clock.now, device.find)
    try:
        # check_cameras uses only the cameras and the clock; no arm is needed for it.
        driver = Driver(name="realsense", arm=None, cameras=cameras, clock=clock)  # type: ignore[arg-type]
        await conformance.check_cameras(driver)
    finally:
        for camera in cameras.values():
            camera.close()
