"""The flows the robot runs, as a static tuple: a new flow is one new file and one line in FLOWS.

Also the tables derived from all of them (every state, which move, their descriptions, refusal
reasons), for the code outside the runtime that needs to name states: the CLI, tests, the API's fake.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from enum import StrEnum
from typing import Any

from feedd.commands import CommandKind
from feedd.config import Config
from feedd.drivers.protocol import Driver
from feedd.events import EventBus
from feedd.flows import drink, feed, give
from feedd.flows.feed import MealRun
from feedd.runtime import machine
from feedd.runtime.context import Flow
from feedd.runtime.runtime import Runtime
from feedd.store.records import ResumableMeal
from feedd.vision.mouth import MouthEstimate
from feedd.vision.spoon import SpoonCalibration, SpoonCheck

FLOWS: tuple[type[Flow], ...] = (feed.FLOW, give.FLOW, drink.FLOW)

# Commands of flows that are not built yet: refused in every state, with this reason.
NOT_YET: Mapping[CommandKind, str] = {
    CommandKind.SELECT: "there is only one bowl on this table",
}

# Every state of the runtime with these flows: State.IDLE, State("retreating"), list(State).
State = machine.StateTable(flow.states for flow in FLOWS)
MOVING = State.moving
BUSY = State.busy
DESCRIPTIONS = State.descriptions
_REASONS = {key: reason for flow in FLOWS for key, reason in flow.refusals.items()}


def refusal_reason(kind: CommandKind, state: StrEnum) -> str:
    """Why ``kind`` is not taken in ``state`` by a runtime with FLOWS (the router's own words)."""
    return machine.refusal_reason(kind, state, State, _REASONS, NOT_YET)


class MealController(Runtime):
    """The runtime with the shipped flows, and the feed flow's meal on the surface the API and the
    tests read (``meal``, ``spoon_cal``, ``resumable``). Kept while the API moves to flow-neutral
    overlays."""

    def __init__(
        self, driver: Driver, config: Config, bus: EventBus, *, lockstep: bool, **flow_options: Any
    ) -> None:
        super().__init__(driver, config, bus, lockstep=lockstep, flows=FLOWS, not_yet=NOT_YET, **flow_options)
        found = [flow for flow in self.flows if isinstance(flow, feed.FeedFlow)]
        self.feed: feed.FeedFlow = found[0]

    @property
    def meal(self) -> MealRun | None:
        return self.feed.meal

    @meal.setter
    def meal(self, meal: MealRun | None) -> None:
        self.feed.meal = meal

    @property
    def spoon_cal(self) -> SpoonCalibration | None:
        return self.feed.spoon_cal

    @property
    def resumable(self) -> ResumableMeal | None:
        return self.feed.resumable

    def camera_overlays(self) -> CameraOverlays:
        """What the dashboard draws on the camera images, as a snapshot taken on the event loop (the
        flows are not thread-safe; the drawing runs in a thread). The API's only way to the perception."""
        mouth, age = self.mouth_estimate()
        meal = self.feed.meal
        return CameraOverlays(
            mouth=mouth,
            mouth_age_s=age,
            spoon_cal=self.feed.spoon_cal,
            spoon_check=meal.last_check if meal is not None else None,
        )


@dataclass(frozen=True)
class CameraOverlays:
    """The inputs of the camera overlays: the mouth estimate and its age, the spoon's calibration and
    its last check."""

    mouth: MouthEstimate | None = None
    mouth_age_s: float | None = None
    spoon_cal: SpoonCalibration | None = None
    spoon_check: SpoonCheck | None = None
