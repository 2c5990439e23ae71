"""The flows the robot runs, as a static tuple: a new flow is one new file and one line in FLOWS.

Also the tables derived from all of them (every state, which move, their descriptions, refusal
reasons), for the code outside the runtime that needs to name states: the CLI, tests, the API's fake.
"""

from __future__ import annotations

from collections.abc import Mapping
from enum import StrEnum
from typing import Any

from feedd.commands import CommandKind
from feedd.config import Config
from feedd.drivers.protocol import Driver
from feedd.events import EventBus
from feedd.flows import feed
from feedd.flows.feed import MealRun
from feedd.runtime import machine
from feedd.runtime.context import Flow
from feedd.runtime.runtime import Runtime
from feedd.store.records import ResumableMeal
from feedd.vision.spoon import SpoonCalibration

FLOWS: tuple[type[Flow], ...] = (feed.FLOW,)

# Commands of flows that are not built yet: refused in every state, with this reason.
NOT_YET: Mapping[CommandKind, str] = {
    CommandKind.DRINK: "the drinking flow is not available yet",
    CommandKind.GIVE: "the give-an-object flow is not available yet",
    CommandKind.OPEN: "there is nothing in the gripper to release (the give flow is not available yet)",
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
