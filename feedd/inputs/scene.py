"""The objects a spoken request can refer to, and what left and right mean.

Left and right are the person's own, as they sit looking along ``person_facing`` (robot base frame):
their right is person_facing × z (z up). With the default facing (-x, the person across the table
looking back at the robot base) the person's right is +y, which is the robot's left.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from feedd.errors import BadInput

Category = Literal["food", "cup", "object"]
CATEGORIES: tuple[Category, ...] = ("food", "cup", "object")

# What a name is when the scene does not say: feed takes only food, drink only a cup, give only the rest
# (a cup too: it can be handed over). Unknown names are objects, so food is never guessed into a mouth.
FOOD_NOUNS = frozenset(
    {
        "apple", "apples", "bread", "rice", "soup", "yogurt", "yoghurt", "banana", "bananas", "pasta",
        "potato", "potatoes", "carrot", "carrots", "cereal", "porridge", "salad", "cake", "cheese",
        "egg", "eggs", "beans", "peas", "meat", "chicken", "fish", "fruit", "pudding", "noodles", "food",
        "sandwich", "toast", "oatmeal", "grapes", "melon", "pear", "orange slices",
    }
)  # fmt: skip
CUP_NOUNS = frozenset({"cup", "mug", "glass", "beaker", "tumbler"})


def category_of(name: str) -> Category:
    words = name.split()
    if words and words[-1] in CUP_NOUNS:
        return "cup"
    if name in FOOD_NOUNS or (words and words[-1] in FOOD_NOUNS):
        return "food"
    return "object"


@dataclass(frozen=True)
class SceneObject:
    name: str  # "medicine jar", "rice", "cup"
    colour: str  # "red", "blue", "" when unknown
    position: tuple[float, float, float]  # m, robot base frame
    category: Category | None = None  # None: from the name (category_of)

    @property
    def kind(self) -> Category:
        return self.category if self.category is not None else category_of(self.name)

    @classmethod
    def from_mapping(cls, raw: Mapping[str, Any]) -> SceneObject:
        try:
            name = str(raw["name"]).strip().lower()
            colour = str(raw.get("colour") or "").strip().lower()
            x, y, z = (float(v) for v in raw["position"])
            category = str(raw["category"]).strip().lower() if raw.get("category") else None
        except (KeyError, TypeError, ValueError) as exc:
            raise BadInput(f"scene object needs name, colour and position [x, y, z]: {raw!r}") from exc
        if not name:
            raise BadInput("scene object without a name")
        if category is not None and category not in CATEGORIES:
            raise BadInput(f"scene object category must be one of {', '.join(CATEGORIES)}, not {category!r}")
        return cls(name, colour, (x, y, z), category)  # checked above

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
