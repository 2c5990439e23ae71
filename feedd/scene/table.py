"""The object table: what the workspace camera has seen on the table, in the base frame, with ages.

``SceneTable.update`` takes one frame's segmentation and the camera's pose (from the calibration);
an object seen again near where it was (same class, within ``match_distance``) keeps its entry and
gets the new position; one not seen in a frame keeps its last position and ages (the arm may hide
it for a moment), and is forgotten after ``forget_after_s``. ``snapshot(now)`` is the table as the
person would be told about it: names, colours, side as the person sees it, and ages.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from feedd.drivers.protocol import FloatArray
from feedd.inputs.scene import Category, person_right
from feedd.inputs.scene import SceneObject as SpokenObject
from feedd.vision.geometry import camera_to_base
from feedd.vision.objects import ObjectCandidate, ObjectClass

Side = Literal["left", "middle", "right"]

# What a person calls each class (the noun a description must name), and what it is for.
CLASS_NAMES: dict[ObjectClass, str] = {
    "jar": "jar",
    "bottle": "bottle",
    "thermometer": "thermometer",
    "apple": "apple",
    "bread": "bread",
    "bowl": "bowl",
    "object": "object",
}
CLASS_CATEGORIES: dict[ObjectClass, Category] = {
    "jar": "object",
    "bottle": "object",
    "thermometer": "object",
    "apple": "food",
    "bread": "food",
    "bowl": "food",
    "object": "object",
}


@dataclass(frozen=True)
class SceneObject:
    """One object of the table at the moment of a snapshot."""

    id: int  # stable while the table keeps the object
    name: str  # the class noun: "jar"
    category: Category
    colours: tuple[str, ...]  # most visible first
    top_colour: str  # a jar's cover
    position: FloatArray  # m, base frame: centre of its bounding volume
    side: Side  # as the person sees it, relative to the other objects on the table
    age: float  # s since it was last seen

    def spoken(self) -> str:
        colour = self.colours[0] if self.colours else ""
        return f"{colour} {self.name}".strip()

    def as_spoken_object(self) -> SpokenObject:
        """The speech side's view of it (feedd.inputs.scene), for the read-back and listings."""
        x, y, z = (float(v) for v in self.position)
        return SpokenObject(self.name, self.colours[0] if self.colours else "", (x, y, z), self.category)


@dataclass
class _Entry:
    id: int
    kind: ObjectClass
    colours: tuple[str, ...]
    top_colour: str
    position: FloatArray
    seen_at: float


@dataclass
class SceneTable:
    person_facing: Sequence[float] = (-1.0, 0.0, 0.0)  # SpeechConfig.person_facing
    middle_band_m: float = 0.05  # within this of the objects' lateral centre: "middle"
    match_distance_m: float = 0.05  # a detection this near an entry of its class is that entry
    forget_after_s: float = 30.0  # unseen this long: gone (taken away, not just hidden)
    _entries: list[_Entry] = field(default_factory=list)
    _next_id: int = 1
    last_update: float | None = None

    def update(
        self, candidates: Sequence[ObjectCandidate], base_from_camera: FloatArray, stamp: float
    ) -> None:
        """Take one frame's objects (optical frame), seen at ``stamp`` from ``base_from_camera``."""
        unmatched = list(self._entries)
        for candidate in candidates:
            position = camera_to_base(candidate.centre_in_camera, base_from_camera)
            same_kind = [e for e in unmatched if e.kind == candidate.kind]
            nearest = min(same_kind, key=lambda e: float(np.linalg.norm(e.position - position)), default=None)
            if nearest is not None and np.linalg.norm(nearest.position - position) <= self.match_distance_m:
                unmatched.remove(nearest)
                nearest.position, nearest.colours, nearest.top_colour = (
                    position,
                    candidate.colours,
                    candidate.top_colour,
                )
                nearest.seen_at = stamp
            else:
                self._entries.append(
                    _Entry(
                        self._next_id,
                        candidate.kind,
                        candidate.colours,
                        candidate.top_colour,
                        position,
                        stamp,
                    )
                )
                self._next_id += 1
        self._entries = [e for e in self._entries if stamp - e.seen_at <= self.forget_after_s]
        self.last_update = stamp

    def snapshot(self, now: float) -> tuple[SceneObject, ...]:
        """The objects as of ``now``, with their sides and ages."""
        if not self._entries:
            return ()
        lateral = np.array([e.position for e in self._entries]) @ person_right(self.person_facing)
        centre = float(lateral.mean())
        out = []
        for entry, offset in zip(self._entries, lateral, strict=True):
            side: Side = (
                "middle"
                if abs(offset - centre) <= self.middle_band_m
                else ("right" if offset > centre else "left")
            )
            out.append(
                SceneObject(
                    id=entry.id,
                    name=CLASS_NAMES[entry.kind],
                    category=CLASS_CATEGORIES[entry.kind],
                    colours=entry.colours,
                    top_colour=entry.top_colour,
                    position=entry.position.copy(),
                    side=side,
                    age=max(0.0, now - entry.seen_at),
                )
            )
        return tuple(out)
