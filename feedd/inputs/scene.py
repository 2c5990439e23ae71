"""The objects a spoken request can refer to, and what left and right mean.

Left and right are the person's own, as they sit looking along ``person_facing`` (robot base frame):
their right is person_facing × z (z up). With the default facing (-x, the person across the table
looking back at the robot base) the person's right is +y, which is the robot's left.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from feedd.errors import BadInput


@dataclass(frozen=True)
class SceneObject:
    name: str  # "medicine jar", "rice", "cup"
    colour: str  # "red", "blue", "" when unknown
    position: tuple[float, float, float]  # m, robot base frame

    @classmethod
    def from_mapping(cls, raw: Mapping[str, Any]) -> SceneObject:
        try:
            name = str(raw["name"]).strip().lower()
            colour = str(raw.get("colour") or "").strip().lower()
            x, y, z = (float(v) for v in raw["position"])
        except (KeyError, TypeError, ValueError) as exc:
            raise BadInput(f"scene object needs name, colour and position [x, y, z]: {raw!r}") from exc
        if not name:
            raise BadInput("scene object without a name")
        return cls(name, colour, (x, y, z))

    @property
    def words(self) -> tuple[str, ...]:
        return tuple(self.name.split())

    def spoken(self) -> str:
        return f"the {self.colour} {self.name}".replace("  ", " ") if self.colour else f"the {self.name}"


def scene_from(raw: Sequence[Mapping[str, Any] | SceneObject]) -> list[SceneObject]:
    return [o if isinstance(o, SceneObject) else SceneObject.from_mapping(o) for o in raw]


def person_right(person_facing: Sequence[float]) -> npt.NDArray[np.float64]:
    """Unit vector pointing to the person's right, in the robot base frame."""
    facing = np.array([person_facing[0], person_facing[1], 0.0], dtype=np.float64)
    right = np.cross(facing, np.array([0.0, 0.0, 1.0]))
    norm = float(np.linalg.norm(right))
    if norm < 1e-9:
        raise ValueError("person_facing has no horizontal component")
    return right / norm


def lateral_offsets(
    objects: Sequence[SceneObject], person_facing: Sequence[float]
) -> npt.NDArray[np.float64]:
    """m: each object's coordinate along the person's right (larger = further to their right)."""
    if not objects:
        return np.zeros(0)
    positions = np.array([o.position for o in objects], dtype=np.float64)
    return positions @ person_right(person_facing)
