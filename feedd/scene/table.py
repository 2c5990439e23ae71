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
from typing import Any, Literal

import numpy as np

from feedd.drivers.protocol import FloatArray
from feedd.inputs.scene import Category, person_right
from feedd.inputs.scene import SceneObject as SpokenObject
from feedd.vision.geometry import camera_to_base
from feedd.vision.objects import COLOUR_NAMES, ObjectCandidate, ObjectClass

Side = Literal["left", "middle", "right"]

# What a person calls each class (the noun a description must name), and what it is for.
CLASS_NAMES: dict[ObjectClass, str] = {
    "jar": "jar",
    "bottle": "bottle",
    "thermometer": "thermometer",
    "apple": "apple",
    "bread": "bread",
    "bowl": "bowl",
    "cup": "cup",
    "object": "object",
}
CLASS_CATEGORIES: dict[ObjectClass, Category] = {
    "jar": "object",
    "bottle": "object",
    "thermometer": "object",
    "apple": "food",
    "bread": "food",
    "bowl": "food",
    "cup": "cup",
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
    bbox_px: tuple[int, int, int, int] | None = None  # x, y, w, h in the workspace image it was seen in
    height: float = 0.0  # m above the table
    long_axis: FloatArray | None = None  # unit, base frame: its footprint's long side (None: round)
    width: float = 0.0  # m: the footprint's short side (what the fingers close across)
    length: float = 0.0  # m: its long side

    def spoken(self) -> str:
        colour = self.colours[0] if self.colours else ""
        return f"{colour} {self.name}".strip()

    def as_spoken_object(self) -> SpokenObject:
        """The speech side's view of it (feedd.inputs.scene), for the read-back and listings."""
        x, y, z = (float(v) for v in self.position)
        return SpokenObject(self.name, self.colours[0] if self.colours else "", (x, y, z), self.category)

    def as_status(self) -> dict[str, Any]:
        """The object as the status's "objects" list shows it (the dashboard draws bbox_px)."""
        return {
            "id": self.id,
            "name": self.spoken(),
            "kind": self.name,
            "colours": list(self.colours),
            "position": [round(float(v), 4) for v in self.position],
            "side": self.side,
            "age_s": round(self.age, 2),
            "bbox_px": list(self.bbox_px) if self.bbox_px is not None else None,
        }


@dataclass
class _Entry:
    id: int
    kind: ObjectClass
    colours: tuple[str, ...]
    top_colour: str
    position: FloatArray
    seen_at: float
    bbox: tuple[int, int, int, int] | None = None
    height: float = 0.0
    long_axis: FloatArray | None = None
    width: float = 0.0
    length: float = 0.0

    def see(
        self, candidate: ObjectCandidate, position: FloatArray, rotation: FloatArray, stamp: float
    ) -> None:
        self.colours, self.top_colour, self.position = candidate.colours, candidate.top_colour, position
        self.bbox, self.height = candidate.bbox, candidate.height
        self.width, self.length = candidate.width, candidate.length
        axis = candidate.long_axis_in_camera
        self.long_axis = None if axis is None else rotation @ np.asarray(axis, dtype=float)
        self.seen_at = stamp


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
        rotation = np.asarray(base_from_camera, dtype=float)[:3, :3]
        for candidate in candidates:
            position = camera_to_base(candidate.centre_in_camera, base_from_camera)
            same_kind = [e for e in unmatched if e.kind == candidate.kind]
            nearest = min(same_kind, key=lambda e: float(np.linalg.norm(e.position - position)), default=None)
            if nearest is not None and np.linalg.norm(nearest.position - position) <= self.match_distance_m:
                unmatched.remove(nearest)
            else:
                nearest = _Entry(
                    self._next_id, candidate.kind, candidate.colours, candidate.top_colour, position, stamp
                )
                self._entries.append(nearest)
                self._next_id += 1
            nearest.see(candidate, position, rotation, stamp)
        self._entries = [e for e in self._entries if stamp - e.seen_at <= self.forget_after_s]
        self.last_update = stamp

    def snapshot(self, now: float) -> tuple[SceneObject, ...]:
        """The objects as of ``now``, with their sides and ages."""
        if not self._entries:
            return ()
        sides = sides_of([e.position for e in self._entries], self.person_facing, self.middle_band_m)
        out = []
        for entry, side in zip(self._entries, sides, strict=True):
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
                    bbox_px=entry.bbox,
                    height=entry.height,
                    long_axis=None if entry.long_axis is None else entry.long_axis.copy(),
                    width=entry.width,
                    length=entry.length,
                )
            )
        return tuple(out)

    def get(self, object_id: int, now: float) -> SceneObject | None:
        """The object with ``object_id`` (a tap on the dashboard), if the table still has it."""
        return next((o for o in self.snapshot(now) if o.id == object_id), None)

    def clear(self) -> None:
        self._entries.clear()
        self.last_update = None


def sides_of(
    positions: Sequence[FloatArray], person_facing: Sequence[float], middle_band_m: float
) -> list[Side]:
    """Each position's side as the person sees it, relative to the lateral centre of them all."""
    if not positions:
        return []
    lateral = np.array([np.asarray(p, dtype=float) for p in positions]) @ person_right(person_facing)
    centre = float(lateral.mean())
    return [
        "middle" if abs(offset - centre) <= middle_band_m else ("right" if offset > centre else "left")
        for offset in lateral
    ]


def from_spoken(
    objects: Sequence[SpokenObject], person_facing: Sequence[float], middle_band_m: float = 0.05
) -> tuple[SceneObject, ...]:
    """A scene given in words (a phone app's list, a test's) as table objects seen just now, so one
    resolver serves both. The name's last word is the noun ("medicine jar" -> "jar"); ``id`` is the
    index in ``objects``."""
    sides = sides_of([np.asarray(o.position, dtype=float) for o in objects], person_facing, middle_band_m)
    return tuple(
        SceneObject(
            id=i,
            name=o.words[-1] if o.words else o.name,
            category=o.kind,
            colours=(o.colour,) if o.colour else (),
            top_colour=o.colour,
            position=np.asarray(o.position, dtype=float),
            side=side,
            age=0.0,
        )
        for i, (o, side) in enumerate(zip(objects, sides, strict=True))
    )


# The words the workspace camera can name (its classes and the colours of feedd.vision.objects), as
# a scene for the recogniser's grammar: what a person may ask for must be hearable before the camera
# has looked (it is off until a command needs it). "medicine jar" is how the speech paper says it.
_HEARABLE: tuple[tuple[str, Category], ...] = (
    ("jar", "object"), ("medicine jar", "object"), ("bottle", "object"), ("thermometer", "object"),
    ("apple", "object"), ("bread", "object"), ("apple", "food"), ("bread", "food"), ("peas", "food"),
)  # fmt: skip
VOCABULARY: tuple[SpokenObject, ...] = tuple(
    SpokenObject(name, colour, (0.0, 0.0, 0.0), category)
    for name, category in _HEARABLE
    for colour in COLOUR_NAMES
)
