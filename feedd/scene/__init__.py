"""The object table and the resolution of a description against it (DESIGN.md, "Flows on one runtime").

``SceneTable`` is fed segmentation results (feedd.vision.objects) with the camera's pose in the base
frame (feedd.vision.calibration); ``resolve`` picks the one object a description means, at the
moment the command is taken, or refuses with a reason.
"""

from feedd.scene.resolve import Refusal, RefusalCode, resolve
from feedd.scene.table import SceneObject, SceneTable, Side

__all__ = ["Refusal", "RefusalCode", "SceneObject", "SceneTable", "Side", "resolve"]
