"""Perception scheduling: camera rates, the latest mouth estimate with its age, the object table,
vision off the loop.

The control loop never waits on a camera: each tick it hands a new scene frame (one at a time) to the
mouth finder in a thread, and motions read the latest estimate, predicted along the mouth's track to
the tick (feedd.vision.mouth_tracker), and the age of its frame. A scene camera that
repeats one image while the arm moves in its view is frozen: its frames are not fed to the tracker,
so the estimate ages and whatever tracks the mouth holds, then backs off.

The workspace camera (off unless a flow needs the table: ``set_camera("workspace", hz)``) is
segmented the same way, one frame at a time in a thread (feedd.vision.objects), and each frame's
objects go into the ``SceneTable`` through the camera's pose in the base frame: the three-point
calibration's when one was run (``calibrate_workspace``), else the pose the driver reports with the
frame. The sim's ground truth never enters the table.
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

from feedd.config import Config, MouthPixel
from feedd.drivers.protocol import Driver, DriverError, FloatArray, Frame, KinematicModel
from feedd.errors import FeeddError
from feedd.events import EventBus, EventKind
from feedd.runtime.timers import ClockTimers
from feedd.scene.table import SceneObject, SceneTable
from feedd.vision.lips import load_lips
from feedd.vision.mouth import MouthEstimate, MouthFinder, MouthFinderParams
from feedd.vision.mouth_tracker import MouthTrackerParams
from feedd.vision.objects import Segmentation, segment_objects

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


def tracker_params(config: Config) -> MouthTrackerParams:
    """The mouth track's parameters from ``vision.mouth_tracker`` (the rest keep their defaults)."""
    c = config.vision.mouth_tracker
    return MouthTrackerParams(
        measurement_std_m=c.measurement_std_m,
        acceleration_std_mps2=c.acceleration_std_mps2,
        gate_sigma=c.gate_sigma,
        gate_min_m=c.gate_min_m,
        gate_max_m=c.gate_max_m,
        max_extrapolation_s=c.max_extrapolation_s,
    )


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
        self.measure_lips = self._lips_for_mouth_open(config)
        self.mouth_finder = MouthFinder(
            MouthFinderParams(
                tracking=tracker_params(config),
                lips=self.measure_lips,
                mouth_from_lips=config.vision.mouth_pixel is MouthPixel.LIPS,
            )
        )
        if config.vision.mouth_pixel is MouthPixel.LIPS:
            load_lips()  # a ConfigError naming the extra: this config cannot run without dlib
        self.scene_frozen = False
        self._scene_digest: bytes | None = None
        self._scene_still_tool: FloatArray | None = None
        self._job: asyncio.Task[None] | None = None
        self._last_scene_seq = -1
        # The object table from the workspace camera.
        self.objects = SceneTable(person_facing=tuple(config.inputs.speech.person_facing))
        self.workspace_pose: FloatArray | None = None  # base_from_camera of a three-point calibration
        self.workspace_frames = 0  # frames segmented (a flow waits for one taken after its command)
        self.last_segmentation: Segmentation | None = None
        self._objects_job: asyncio.Task[None] | None = None
        self._last_workspace_seq = -1
        self._workspace_error = ""

    def set_camera(self, name: str, hz: float) -> None:
        camera = self.driver.cameras.get(name)
        if camera is not None:
            camera.set_rate(hz)

    def poll_scene(self) -> None:
        """Feed each new scene frame to the mouth finder, one at a time, never blocking the tick (and
        each new workspace frame to the object table)."""
        self.poll_workspace()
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
        for job in (self._job, self._objects_job):
            if job is not None:
                job.cancel()
                with contextlib.suppress(asyncio.CancelledError, Exception):
                    await job

    # ------------------------------------------------------------------ the object table

    def poll_workspace(self) -> None:
        """Segment each new workspace frame, one at a time, never blocking the tick."""
        if self._objects_job is not None and not self._objects_job.done():
            return
        camera = self.driver.cameras.get("workspace")
        frame = camera.latest() if camera else None
        if frame is None or frame.sequence == self._last_workspace_seq or frame.depth is None:
            return
        self._last_workspace_seq = frame.sequence
        self._objects_job = asyncio.create_task(self._see_objects(frame))

    async def _see_objects(self, frame: Frame) -> None:
        assert frame.depth is not None
        try:
            segmentation = await self._off_loop(segment_objects, frame.rgb, frame.depth, frame.intrinsics)
        except ValueError as err:  # no table in the view (the arm fills it, the camera is covered)
            if str(err) != self._workspace_error:
                log.warning("workspace camera: %s", err)
            self._workspace_error = str(err)
            self.workspace_frames += 1
            return
        self._workspace_error = ""
        pose = self.workspace_pose if self.workspace_pose is not None else frame.camera_pose
        self.objects.update(segmentation.candidates, pose, frame.stamp)
        self.last_segmentation = segmentation
        self.workspace_frames += 1
        self.bus.publish(
            EventKind.PERCEPTION,
            sensor="workspace",
            found=len(segmentation.candidates),
            objects=[o.spoken() for o in self.objects.snapshot(self.clock.now())],
            frame_stamp=frame.stamp,
        )

    async def look_at_table(
        self, after: float, hz: float = 2.0, timeout_s: float = 5.0
    ) -> tuple[SceneObject, ...]:
        """The table as seen in a workspace frame taken after clock time ``after``: the camera is turned
        on for it and off again (it costs a render and a segmentation per frame). Empty when the robot
        has no workspace camera or it gave nothing in ``timeout_s``."""
        camera = self.driver.cameras.get("workspace")
        if camera is None:
            return ()
        camera.set_rate(hz)
        try:
            deadline = self.clock.now() + timeout_s
            while self.clock.now() < deadline:
                updated = self.objects.last_update
                if updated is not None and updated > after:
                    break
                await self.timers.next_tick()
        finally:
            camera.set_rate(0.0)
        return self.objects.snapshot(self.clock.now())

    def objects_status(self) -> list[dict[str, Any]]:
        """The object table for the status: names, colours, positions, sides, ages, image boxes."""
        return [o.as_status() for o in self.objects.snapshot(self.clock.now())]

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
        lips: dict[str, float | None] = {}
        if self.measure_lips:
            # None without a face, or when this frame's face was an outlier (it may be someone else's).
            found = None if estimate is None or estimate.outlier else estimate.lips
            lips["mouth_opening"] = None if found is None else round(found.opening, 3)
        self.bus.publish(
            EventKind.PERCEPTION,
            sensor="scene",
            found=estimate is not None,
            outlier=estimate is not None and estimate.outlier,
            mouth=None if estimate is None else [round(float(v), 4) for v in estimate.position],
            method=None if estimate is None else estimate.method,
            frame_stamp=frame.stamp,
            **lips,
        )

    @staticmethod
    def _lips_for_mouth_open(config: Config) -> bool:
        """Whether to measure the lips' opening on each scene frame: for the mouth-open input, and only
        when dlib loads (loaded now, before the robot moves: it takes about a second). Without it the
        input itself refuses to start and says why; the mouth is still found from the face box."""
        if not config.inputs.mouth_open.enabled:
            return False
        try:
            load_lips()
        except FeeddError as err:
            log.warning("no lip landmarks for the mouth-open input: %s", err.message)
            return False
        return True

    def mouth_estimate(self) -> tuple[MouthEstimate | None, float]:
        """The mouth now: the latest estimate predicted along its track to this clock time (plus the
        configured lead), and the age in seconds of the frame it came from (inf when there is none).
        The age, not the prediction, decides staleness: callers keep their max-age rules."""
        now = self.clock.now()
        found = self.mouth_finder.predicted(
            now, max_age=math.inf, lead=self.config.vision.mouth_tracker.lead_s
        )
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
