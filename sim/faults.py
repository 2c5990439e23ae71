"""Named fault injections of the sim driver, for tests and drills: ``driver.sim.faults``.

Each fault acts where the real one would (a camera slot, the arm's link, the physics process), so the
daemon meets it only through the driver protocol::

    faults = driver.sim.faults  # a sim.driver.SimHandle
    faults.inject("camera_stopped", camera="scene")
    faults.clear("camera_stopped")

The daemon's safe reaction to each is in tests/test_safety_faults.py (and SECURITY.md).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from feedd.errors import BadInput
from sim.arm import ArmSlots
from sim.cameras import CameraSlot

FAULTS: Mapping[str, str] = {
    "camera_stopped": "the camera delivers no new frame (latest() keeps returning the last one)",
    "camera_frozen": "new stamps and sequence numbers, but always the pixels of one frame",
    "render_stalled": "a render blocks the physics process for `seconds` of wall time, at the next tick",
    "driver_disconnected": "the link to the arm is gone: every arm call raises DriverError; the arm brakes",
}


class SimFaults:
    def __init__(self, arm: ArmSlots, cameras: Mapping[str, CameraSlot]) -> None:
        self._arm = arm
        self._cameras = cameras
        self.active: dict[str, dict[str, Any]] = {}

    def _camera(self, name: object) -> CameraSlot:
        if not isinstance(name, str) or name not in self._cameras:
            raise BadInput(f"camera must be one of {sorted(self._cameras)}, not {name!r}")
        return self._cameras[name]

    def inject(self, fault: str, **options: Any) -> None:
        """Start ``fault`` (one of FAULTS) with its options; a bad name or option raises BadInput."""
        if fault not in FAULTS:
            raise BadInput(f"unknown fault {fault!r}; known: {sorted(FAULTS)}")
        if fault == "camera_stopped":
            self._camera(options.get("camera", "scene")).stopped = True
        elif fault == "camera_frozen":
            slot = self._camera(options.get("camera", "scene"))
            slot.frozen_on = slot.latest()
            slot.frozen = True
        elif fault == "render_stalled":
            seconds = options.get("seconds", 0.5)
            if not isinstance(seconds, int | float) or not 0 < seconds <= 10:
                raise BadInput(f"render_stalled needs 0 < seconds <= 10, not {seconds!r}")
            self._camera(options.get("camera", "scene")).stall_next_render_s = float(seconds)
        elif fault == "driver_disconnected":
            # A real arm that loses its controller link brakes by itself; so does the sim's.
            self._arm.disconnected = str(options.get("reason", "the arm's link is disconnected (injected)"))
            self._arm.halt()
        self.active[fault] = dict(options)

    def clear(self, fault: str | None = None) -> None:
        """End ``fault`` (all faults when None). A cleared disconnect still needs ``enable``."""
        for name in [fault] if fault is not None else list(self.active):
            self.active.pop(name, None)
            if name in ("camera_stopped", "camera_frozen"):
                for slot in self._cameras.values():
                    slot.stopped = slot.stopped and name != "camera_stopped"
                    if name == "camera_frozen":
                        slot.frozen, slot.frozen_on = False, None
            elif name == "driver_disconnected":
                self._arm.disconnected = None
