"""Ground truth for the meal log and the evaluation, from a simulator's GroundTruth.

The controller hands these fields to the events it publishes (true grams, the spoon's distance from the
true mouth) but never reads them to decide anything: a real robot has no such probe.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from feedd.drivers.protocol import Arm, FloatArray, GroundTruth


class TruthProbe:
    def __init__(self, truth: GroundTruth, arm: Arm) -> None:
        self.truth = truth
        self.arm = arm
        self._eaten_at_bite_start = truth.grams_eaten()

    def _spoon_to_mouth(self) -> float:
        tool = self.arm.kinematics.tool_pose(self.arm.joint_state().positions)[:3, 3]
        return float(np.linalg.norm(tool - self.truth.mouth_position()))

    def bite_started(self) -> None:
        self._eaten_at_bite_start = self.truth.grams_eaten()

    def scoop_fields(self) -> dict[str, Any]:
        return {"true_grams": round(self.truth.grams_on_spoon(), 3)}

    def at_mouth_fields(self, mouth_estimate: FloatArray | None) -> dict[str, Any]:
        """At the spoon's arrival at the mouth, where the bite happens: its distance from the true mouth
        (which includes the distance-to-mouth setting) and the mouth estimate's own error."""
        fields: dict[str, Any] = {"mouth_error_m": round(self._spoon_to_mouth(), 4)}
        if mouth_estimate is not None:
            error = float(np.linalg.norm(np.asarray(mouth_estimate) - self.truth.mouth_position()))
            fields["estimate_error_m"] = round(error, 4)
        return fields

    def bite_fields(self) -> dict[str, Any]:
        """When the spoon check saw the bite: the true grams eaten, and how far the mouth then was (the
        person may have moved away after biting)."""
        eaten = self.truth.grams_eaten() - self._eaten_at_bite_start
        return {"true_grams": round(eaten, 3), "spoon_to_mouth_after_m": round(self._spoon_to_mouth(), 4)}
