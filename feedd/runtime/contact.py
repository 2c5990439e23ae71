"""Contact force on the person: the limit by phase, the trip, and the peak per bite or sip.

Pure logic, fed once a tick by the runtime with the driver's reading (``JointState.person_contact_n``)
and where the tool and the mouth are. ADA's limits: about 1 N at the mouth, 4 N in free space. A trip
is reported once per excursion: the force must fall back under the limit before it can trip again, so a
back-off that takes a few ticks to clear the face is not a stream of faults.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from feedd.config import SafetyConfig
from feedd.drivers.protocol import FloatArray


@dataclass(frozen=True)
class ContactTrip:
    force_n: float
    limit_n: float
    near_mouth: bool

    @property
    def message(self) -> str:
        where = "at the mouth" if self.near_mouth else "away from the mouth"
        return (
            f"contact force {self.force_n:.2f} N on the person, over the {self.limit_n:g} N limit {where}: "
            "the arm stops and backs off"
        )


def contact_limit(safety: SafetyConfig, tool: FloatArray, mouth: FloatArray | None) -> tuple[float, bool]:
    """(limit in N, near the mouth). Without a (fresh) mouth estimate the tighter, mouth limit applies:
    the person is somewhere and the robot does not know where."""
    near = mouth is None or float(np.linalg.norm(tool - mouth)) <= safety.contact_mouth_zone_m
    return (safety.contact_limit_mouth_n if near else safety.contact_limit_free_n), near


class ContactMonitor:
    def __init__(self, safety: SafetyConfig) -> None:
        self._safety = safety
        self.peak_n: float | None = None  # since reset_peak; None until the driver measured any
        self.max_n: float | None = None  # since start
        self.trips = 0
        self._over = False  # above the limit now (tripped, not yet back under it)

    def reset_peak(self) -> None:
        self.peak_n = None

    def observe(
        self, force_n: float, tool: FloatArray, mouth: FloatArray | None, *, act: bool = True
    ) -> ContactTrip | None:
        """One reading; a trip when the force has just gone over the limit. ``act=False`` (the arm is
        e-stopped or faulted) records the peaks only: the first reading over the limit once acting
        again trips."""
        self.peak_n = force_n if self.peak_n is None else max(self.peak_n, force_n)
        self.max_n = force_n if self.max_n is None else max(self.max_n, force_n)
        limit, near = contact_limit(self._safety, tool, mouth)
        if force_n <= limit or not act:
            self._over = False
            return None
        if self._over:
            return None
        self._over = True
        self.trips += 1
        return ContactTrip(force_n, limit, near)
