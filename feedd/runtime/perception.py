"""Perception scheduling: camera rates, the latest mouth estimate with its age, vision off the loop.

The control loop never waits on a camera: each tick it hands a new scene frame (one at a time) to the
mouth finder in a thread, and motions read the latest estimate and its age. A scene camera that
repeats one image while the arm moves in its view is frozen: its frames are not fed to the tracker,
so the estimate ages and whatever tracks the mouth holds, then backs off.
"""

from __future__ import annotations

import asyncio
import contextlib
import hashlib
import logging
import math
from collections.abc import Awaitable, Callable
from typing import Any

import numpy as np

from feedd.config import Config
from feedd.drivers.protocol import Driver, DriverError, FloatArray, Frame, KinematicModel
from feedd.events import EventBus, EventKind
from feedd.runtime.timers import ClockTimers
from feedd.vision.mouth import MouthEstimate, MouthFinder

log = logging.getLogger(__name__)

# A scene camera whose pixels stay bit-identical while the spoon moved this far near the face is
# frozen (the spoon is in its view there, so the image must change; a still scene may repeat itself).
FROZEN_SCENE_MOTION_M = 0.02
FROZEN_SCENE_NEAR_FACE_M = 0.3


def _frame_digest(frame: Frame) -> bytes:
    """A digest of the frame's pixels: a real sensor never repeats itself bit for bit."""
    h = hashlib.blake2b(frame.rgb.tobytes(), digest_size=16)
    if frame.depth is not None:
        h.update(frame.depth.tobytes())
    return h.digest()


class Perception:
    def __init__(
        self,
        driver: Driver,
        config: Config,
        bus: EventBus,
        timers: ClockTimers,
        *,
        off_loop: Callable[..., Awaitable[Any]],
        report_fault: Callable[[str, str], None],
    ) -> None:
        self.driver = driver
        self.config = config
        self.bus = bus
        self.clock = driver.clock
        self.timers = timers
        self.kin: KinematicModel = driver.arm.kinematics
        self._off_loop = off_loop
        self._report_fault = report_fault
        self.mouth_finder = MouthFinder()
        self.scene_frozen = False
        self._scene_digest: bytes | None = None
        self._scene_still_tool: FloatArray | None = None
        self._job: asyncio.Task[None] | None = None
        self._last_scene_seq = -1

    def set_camera(self, name: str, hz: float) -> None:
        camera = self.driver.cameras.get(name)
        if camera is not None:
            camera.set_rate(hz)

    def poll_scene(self) -> None:
        """Feed each new scene frame to the mouth finder, one at a time, never blocking the tick."""
        if self._job is not None and not self._job.done():
            return
        camera = self.driver.cameras.get("scene")
        frame = camera.latest() if camera else None
        if frame is None or frame.sequence == self._last_scene_seq:
            return  # a stopped camera: no new frame, the estimate ages and goes stale
        self._last_scene_seq = frame.sequence
        try:
            tool = self.kin.tool_pose(self.driver.arm.joint_state().positions)[:3, 3]
        except DriverError:
            return
        self._job = asyncio.create_task(self._find_mouth(frame, tool))

    async def stop(self) -> None:
        if self._job is not None:
            self._job.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await self._job

    def _scene_repeats(self, digest: bytes, tool: FloatArray) -> bool:
        """True when the frame brings nothing new because the camera is frozen (same pixels while the
        spoon moved in its view). A frozen camera stays frozen until its pixels change."""
        if digest != self._scene_digest or self._scene_still_tool is None:
            if self.scene_frozen:
                log.warning("scene camera delivers new pixels again")
            self._scene_digest, self._scene_still_tool, self.scene_frozen = digest, tool, False
            return False
        if self.scene_frozen:
            return True
        face = self.face_point(self.clock.now())
        near = (
            face is not None
            and max(float(np.linalg.norm(tool - face)), float(np.linalg.norm(self._scene_still_tool - face)))
            < FROZEN_SCENE_NEAR_FACE_M
        )
        if near and float(np.linalg.norm(tool - self._scene_still_tool)) > FROZEN_SCENE_MOTION_M:
            self.scene_frozen = True
            message = "the scene camera repeats one image while the spoon moves: its estimates are stale"
            log.warning(message)
            self._report_fault("camera_frozen", message)
            return True
        return False

    async def _find_mouth(self, frame: Frame, tool: FloatArray) -> None:
        digest = await self._off_loop(_frame_digest, frame)
        if self._scene_repeats(digest, tool):
            return  # not fed to the tracker: its estimate ages, the approach holds, then retreats
        estimate = await self._off_loop(self.mouth_finder.update, frame)
        self.bus.publish(
            EventKind.PERCEPTION,
            sensor="scene",
            found=estimate is not None,
            mouth=None if estimate is None else [round(float(v), 4) for v in estimate.position],
            method=None if estimate is None else estimate.method,
            frame_stamp=frame.stamp,
        )

    def mouth_estimate(self) -> tuple[MouthEstimate | None, float]:
        """The latest mouth estimate and its age in seconds (inf when there is none)."""
        found = self.mouth_finder.latest(self.clock.now(), max_age=math.inf)
        return found if found is not None else (None, math.inf)

    def face_point(self, _now: float) -> FloatArray | None:
        """Where the face is, for slowing near it: the latest estimate, else the taught delivery point."""
        est, _ = self.mouth_estimate()
        return est.position if est is not None else np.array(self.config.poses.delivery_fallback)

    async def fresh_frame(self, name: str, after: float) -> Frame:
        """The first frame of camera ``name`` captured after clock time ``after``."""
        camera = self.driver.cameras[name]
        while True:
            frame = camera.latest()
            if frame is not None and frame.stamp > after:
                return frame
            await self.timers.next_tick()
