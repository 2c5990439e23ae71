"""A driver made of two: the arm (and its clock) from one registered driver, the cameras from another.

Configured as

    [driver]
    name = "composite"
    [driver.settings]
    arm = "franka"                      # a driver in feedd.drivers: its arm, clock and info
    cameras = "realsense"               # a camera plugin (entry point in feedd.cameras)
    calibration = "config/setup.json"   # what `feedd calibrate` wrote: the cameras' extrinsics
    [driver.settings.arm_settings]      # the arm part's own table, checked by its declaration
    host = "172.16.0.2"
    [driver.settings.camera_settings.cameras.scene]   # the cameras part's own table
    serial = "..."
    [driver.settings.mounts]
    scene = "table"                     # fixed: camera_pose is base_from_camera
    spoon = "wrist"                     # on the hand: camera_pose = tool_pose(q) @ tool_from_camera

The parts' tables are nested in ``[driver.settings]`` because that is the one table the daemon hands
a driver factory. Every camera needs a mount, every mount a camera, and every camera its extrinsics
(from the calibration file, or a ``[driver.settings.extrinsics] NAME`` matrix typed in): a camera whose
pose is unknown would put the mouth somewhere else. A part that fails to start is a DriverError that
names it and its table; the part already started is closed again and nothing has moved.
"""

from __future__ import annotations

import contextlib
import inspect
import json
import re
from collections.abc import Callable, Mapping
from dataclasses import replace
from importlib.metadata import entry_points
from pathlib import Path
from typing import Any, cast

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from feedd.drivers.protocol import (
    Arm,
    Camera,
    Driver,
    DriverError,
    DriverOptions,
    FloatArray,
    Frame,
    HealthReport,
    Intrinsics,
)
from feedd.drivers.registry import (
    CAMERA_SETTINGS_GROUP,
    CAMERAS_GROUP,
    GROUP,
    SETTINGS_GROUP,
    DriverDeclaration,
    KeyProblem,
    PartsReport,
    join_key,
    load_driver_factory,
    parse_driver_settings,
    settings_problems,
)
from feedd.errors import ConfigError
from feedd.vision.calibration import CalibrationError, CameraExtrinsics, Mount, extrinsics_from_dict

NAME = "composite"
SETTINGS_PATH = "driver.settings"
MAX_CALIBRATION_BYTES = 1 << 20

CameraOpener = Callable[[Mapping[str, object], Callable[[], float]], Mapping[str, Camera]]


class CompositeSettings(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True, allow_inf_nan=False)

    arm: str = Field(description="the driver (entry point in feedd.drivers) whose arm and clock are used")
    cameras: str = Field(description="the camera plugin (entry point in feedd.cameras) that opens them")
    arm_settings: dict[str, Any] = Field(default_factory=dict, description="the arm part's own table")
    camera_settings: dict[str, Any] = Field(default_factory=dict, description="the cameras part's table")
    mounts: dict[str, Mount] = Field(min_length=1, description="camera name -> table or wrist")
    calibration: str | None = Field(
        default=None, description="the file `feedd calibrate --out` wrote for this setup (JSON)"
    )
    extrinsics: dict[str, list[list[float]]] = Field(
        default_factory=dict,
        description="4x4 extrinsics typed in per camera (table: base_from_camera; wrist: "
        "tool_from_camera); they win over the calibration file",
    )


# ------------------------------------------------------------------------------------- the parts


def _names(group: str) -> list[str]:
    return sorted(ep.name for ep in entry_points(group=group))


def _entry(group: str, name: str) -> tuple[Any, str]:
    """The object entry point ``name`` of ``group`` names, or None and why not: a broken plugin is a
    config problem that names it, not a traceback."""
    for ep in entry_points(group=group):
        if ep.name == name:
            try:
                return ep.load(), ""
            except Exception as err:
                return None, f"{ep.value} cannot be loaded: {type(err).__name__}: {err}"
    return None, f"no entry point {name} in {group}"


def _arm_choices() -> str:
    return ", ".join(n for n in _names(GROUP) if n != NAME) or "none installed"


def _camera_choices() -> str:
    return ", ".join(_names(CAMERAS_GROUP)) or "none"


def _arm_declaration(name: str) -> tuple[DriverDeclaration | None, str | None]:
    if name == NAME or name not in _names(GROUP):
        return None, f"no arm driver called {name!r} (installed: {_arm_choices()})"
    declaration, why = _entry(SETTINGS_GROUP, name)
    if not isinstance(declaration, DriverDeclaration):
        return None, f"driver {name!r} has no settings declaration ({why or 'not a DriverDeclaration'})"
    if declaration.check_parts is not None:
        return None, f"driver {name!r} is itself made of parts: name the arm's own driver"
    return declaration, None


def _camera_model(name: str) -> tuple[type[BaseModel] | None, str | None]:
    """A camera plugin's settings model. A whole driver is no cameras part: a simulator's cameras render
    only as its own clock advances, and the composite advances the arm's."""
    if name in _names(CAMERAS_GROUP):
        model, why = _entry(CAMERA_SETTINGS_GROUP, name)
        if isinstance(model, type) and issubclass(model, BaseModel):
            return model, None
        return None, f"camera plugin {name!r} has no settings model ({why or 'not a pydantic model'})"
    return None, f"no camera plugin called {name!r} (installed: {_camera_choices()})"


def check_parts(raw: Mapping[str, object]) -> PartsReport:
    """Each part's table by its own declaration, the mounts against the extrinsics: what check-config
    reports for a composite (paths relative to [driver.settings])."""
    problems: list[KeyProblem] = []
    arm_dof: int | None = None
    arm = raw.get("arm")
    if isinstance(arm, str):
        declaration, problem = _arm_declaration(arm)
        if declaration is None:
            problems.append(("arm", str(problem)))
        else:
            arm_dof = declaration.arm_dof
            table = raw.get("arm_settings", {})
            if isinstance(table, Mapping):
                found = settings_problems(declaration.settings_model, table)
                problems += [(join_key("arm_settings", where), why) for where, why in found]
    cameras = raw.get("cameras")
    if isinstance(cameras, str):
        model, problem = _camera_model(cameras)
        if model is None:
            problems.append(("cameras", str(problem)))
        else:
            table = raw.get("camera_settings", {})
            if isinstance(table, Mapping):
                found = settings_problems(model, table)
                problems += [(join_key("camera_settings", where), why) for where, why in found]
    try:
        settings = CompositeSettings.model_validate_json(json.dumps(dict(raw)))
    except (TypeError, ValueError):
        return PartsReport(problems, arm_dof)  # the model's own errors are reported beside these
    try:
        _extrinsics(settings)
    except ConfigError as err:
        where, _, why = err.message.partition(": ")
        problems.append((where.removeprefix(SETTINGS_PATH + "."), why))
    return PartsReport(problems, arm_dof)


DECLARATION = DriverDeclaration(settings_model=CompositeSettings, check_parts=check_parts)


# -------------------------------------------------------------------------------- the extrinsics


def read_calibration_file(path: Path) -> dict[str, CameraExtrinsics]:
    """The cameras' extrinsics in a file `feedd calibrate` wrote; ConfigError naming the file."""
    try:
        if path.stat().st_size > MAX_CALIBRATION_BYTES:
            raise ConfigError(f"{path}: not a calibration file (over {MAX_CALIBRATION_BYTES} bytes)")
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(
            f"calibration file not found: {path} (run `feedd calibrate ... --out {path}`)"
        ) from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ConfigError(f"{path}: not a calibration file: {err}") from None
    try:
        return extrinsics_from_dict(data)
    except CalibrationError as err:
        raise ConfigError(f"{path}: {err}") from None


def _rigid(matrix: list[list[float]], where: str) -> FloatArray:
    pose = np.array(matrix, dtype=float)
    if pose.shape != (4, 4):
        raise ConfigError(f"{where}: a 4x4 matrix is needed, got {pose.shape}")
    rotation = pose[:3, :3]
    if not (
        np.allclose(rotation @ rotation.T, np.eye(3), atol=1e-6)
        and np.linalg.det(rotation) > 0
        and np.allclose(pose[3], [0.0, 0.0, 0.0, 1.0])
    ):
        raise ConfigError(f"{where}: not a rigid transform (rotation, translation, last row 0 0 0 1)")
    return pose


def _extrinsics(settings: CompositeSettings) -> dict[str, FloatArray]:
    """Each mounted camera's fixed pose (table: in the base frame; wrist: in the tool frame)."""
    stored: dict[str, CameraExtrinsics] = {}
    if settings.calibration is not None:
        try:
            stored = read_calibration_file(Path(settings.calibration))
        except ConfigError as err:
            raise ConfigError(f"{SETTINGS_PATH}.calibration: {err.message}") from None
    for name in settings.extrinsics:
        if name not in settings.mounts:
            raise ConfigError(
                f"{SETTINGS_PATH}.extrinsics.{name}: no camera {name!r} in driver.settings.mounts"
            )
    poses: dict[str, FloatArray] = {}
    for name, mount in settings.mounts.items():
        if name in settings.extrinsics:
            poses[name] = _rigid(settings.extrinsics[name], f"{SETTINGS_PATH}.extrinsics.{name}")
            continue
        found = stored.get(name)
        if found is None:
            method = "ball" if mount is Mount.TABLE else "hand-eye"
            raise ConfigError(
                f"{SETTINGS_PATH}.mounts.{name}: camera {name!r} has no extrinsics: run `feedd calibrate "
                f"{method} --camera {name} --out FILE` and set driver.settings.calibration = FILE, or type "
                f"its 4x4 pose into driver.settings.extrinsics.{name}"
            )
        if found.mount is not mount:
            raise ConfigError(
                f"{SETTINGS_PATH}.mounts.{name}: camera {name!r} is mounted on the {mount.value}, but the "
                f"calibration file has it on the {found.mount.value}: calibrate it again"
            )
        poses[name] = found.pose
    return poses


# --------------------------------------------------------------------------------- the cameras


class MountedCamera:
    """A camera whose frames carry the pose of its mount: fixed on the table, or on the wrist.

    A wrist camera's pose is the tool pose of the arm's latest joint state when the frame is first
    read, times the hand-eye transform: one pose per frame, so a frame read twice is the same frame.
    The lag is the frame's age (a 30 fps camera read each 60 Hz tick: under 50 ms, 2.5 mm at the
    planner's 5 cm/s)."""

    def __init__(self, camera: Camera, mount: Mount, extrinsics: FloatArray, arm: Arm) -> None:
        self._camera = camera
        self._mount = mount
        self._extrinsics = np.array(extrinsics, dtype=float)
        self._arm = arm
        self._last: tuple[Frame, Frame] | None = None

    @property
    def name(self) -> str:
        return self._camera.name

    @property
    def intrinsics(self) -> Intrinsics:
        return self._camera.intrinsics

    @property
    def mount(self) -> Mount:
        return self._mount

    def pose_now(self) -> FloatArray:
        if self._mount is Mount.TABLE:
            return self._extrinsics.copy()
        q = self._arm.joint_state().positions
        return cast(FloatArray, self._arm.kinematics.tool_pose(q) @ self._extrinsics)

    def latest(self) -> Frame | None:
        frame = self._camera.latest()
        if frame is None:
            return None
        if self._last is not None and self._last[0] is frame:
            return self._last[1]
        mounted = replace(frame, camera_pose=self.pose_now())
        self._last = (frame, mounted)
        return mounted

    def set_rate(self, hz: float) -> None:
        self._camera.set_rate(hz)

    def health(self) -> HealthReport:
        return self._camera.health()

    def close(self) -> None:
        _close_camera(self._camera)


def _close_camera(camera: Camera) -> None:
    """A camera plugin's cameras hold a thread and a device each: ``close`` frees them (not part of
    the Camera protocol, which the runtime alone uses)."""
    closer = getattr(camera, "close", None)
    if callable(closer):
        closer()


# ------------------------------------------------------------------------------------- startup

_PART_PATH = re.compile(r"\bdriver\.settings\b(?!\.(arm_settings|camera_settings)\b)")


def _in_part(message: str, table: str) -> str:
    """A part names its keys relative to its own [driver.settings]; in a composite that is a subtable."""
    return _PART_PATH.sub(f"{SETTINGS_PATH}.{table}", message)


async def _close_quietly(driver: Driver) -> None:
    driver.arm.halt()
    with contextlib.suppress(Exception):  # already failing: the first error is the one to show
        await driver.close()


async def _open_cameras(settings: CompositeSettings, clock: Callable[[], float]) -> Mapping[str, Camera]:
    model, problem = _camera_model(settings.cameras)
    if model is None:
        raise ConfigError(f"{SETTINGS_PATH}.cameras: {problem}")
    parse_driver_settings(model, settings.camera_settings, f"{SETTINGS_PATH}.camera_settings")
    found, why = _entry(CAMERAS_GROUP, settings.cameras)
    if not callable(found):
        raise ConfigError(
            f"{SETTINGS_PATH}.cameras: camera plugin {settings.cameras!r}: {why or 'not callable'}"
        )
    opener = cast(CameraOpener, found)
    opened = opener(settings.camera_settings, clock)
    if inspect.isawaitable(opened):
        opened = await opened
    return opened


async def create_driver(options: DriverOptions) -> Driver:
    settings = parse_driver_settings(CompositeSettings, options.settings, SETTINGS_PATH)
    declaration, problem = _arm_declaration(settings.arm)
    if declaration is None:
        raise ConfigError(f"{SETTINGS_PATH}.arm: {problem}")
    parse_driver_settings(declaration.settings_model, settings.arm_settings, f"{SETTINGS_PATH}.arm_settings")
    extrinsics = _extrinsics(settings)  # a missing calibration is refused before anything starts

    try:
        arm_driver = await load_driver_factory(settings.arm)(replace(options, settings=settings.arm_settings))
    except (DriverError, ConfigError) as err:
        raise type(err)(
            f"the arm part {settings.arm!r} did not start: {_in_part(err.message, 'arm_settings')}"
        ) from None
    try:
        cameras = await _open_cameras(settings, arm_driver.clock.now)
    except (DriverError, ConfigError) as err:
        await _close_quietly(arm_driver)
        raise type(err)(
            f"the cameras part {settings.cameras!r} did not start (the arm {settings.arm!r} was closed "
            f"again): {_in_part(err.message, 'camera_settings')}"
        ) from None
    except BaseException:
        await _close_quietly(arm_driver)
        raise

    mounted: dict[str, MountedCamera] = {}
    missing = sorted(set(settings.mounts) - set(cameras))
    unmounted = sorted(set(cameras) - set(settings.mounts))
    if missing or unmounted:
        for camera in cameras.values():
            _close_camera(camera)
        await _close_quietly(arm_driver)
        have = ", ".join(sorted(cameras)) or "none"
        what = (
            f"no camera {', '.join(map(repr, missing))} among the cameras part's ({have}): add it to "
            "driver.settings.camera_settings or remove its mount"
            if missing
            else f"camera {', '.join(map(repr, unmounted))} has no mount: add it to driver.settings.mounts"
        )
        raise DriverError(f"{SETTINGS_PATH}.mounts: {what}; the arm {settings.arm!r} was closed again")
    for name, mount in settings.mounts.items():
        mounted[name] = MountedCamera(cameras[name], mount, extrinsics[name], arm_driver.arm)

    async def close() -> None:
        try:
            for camera in mounted.values():
                camera.close()
        finally:
            await arm_driver.close()

    return Driver(
        name=NAME,
        arm=arm_driver.arm,
        cameras=mounted,
        clock=arm_driver.clock,
        truth=arm_driver.truth,
        info=arm_driver.info,
        sim=arm_driver.sim,
        closer=close,
    )
