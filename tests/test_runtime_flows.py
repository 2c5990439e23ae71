"""The runtime's contract with a flow, shown on a toy flow declared here (two states, one motion):
the runtime takes it without an edit, shows its states in the status, sends cancel where the flow
declares, and an e-stop from its moving state latches with nothing of the flow left running.

Runs on the kinematic fake (tests/fakes.py): the contract is in the runtime, not in the physics.
"""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator
from enum import StrEnum
from pathlib import Path

import numpy as np
import pytest

from feedd.commands import Command, CommandKind, CommandSource
from feedd.events import EventBus, EventKind
from feedd.motion.motion import fixed_goal
from feedd.motion.rotations import matrix_to_quat
from feedd.runtime.context import Flow, FlowContext, Step
from feedd.runtime.machine import Core, StateSpec, Transition, transition
from feedd.runtime.runtime import Runtime
from tests.fakes import fake_driver, make_config


class Toy(StrEnum):
    REACHING = "reaching"
    HOLDING_OUT = "holding_out"


class ToyFlow(Flow):
    """Reach 5 cm forward (one motion), then hold there until go; cancel while reaching holds out
    where the arm is, cancel while holding out goes straight to idle."""

    name = "toy"
    states = (
        StateSpec(Toy.REACHING, "reaching forward", moving=True, cancel_to=Toy.HOLDING_OUT),
        StateSpec(Toy.HOLDING_OUT, "holding out", waits_for="go to finish", cancel_to=Core.IDLE),
    )
    commands = frozenset({CommandKind.START_MEAL})
    hold_cancel_to = Core.IDLE
    options = frozenset({"reach_m"})

    def __init__(self, ctx: FlowContext, *, reach_m: float = 0.05) -> None:
        super().__init__(ctx)
        self.reach_m = reach_m
        self.reached = 0

    def transitions(self) -> list[Transition]:
        return [
            transition("start_meal", Core.IDLE, Toy.REACHING),
            transition("reached", Toy.REACHING, Toy.HOLDING_OUT),
            transition("go", Toy.HOLDING_OUT, Core.IDLE),
        ]

    def step(self, state: StrEnum) -> Step | None:
        return self._reach if state is Toy.REACHING else None

    async def _reach(self) -> None:
        home = self.ctx.kin.tool_pose(self.ctx.home_q)
        target = home[:3, 3] + np.array([self.reach_m, 0.0, 0.0])
        await self.ctx.go_checked("reach", fixed_goal(target, matrix_to_quat(home[:3, :3])))
        self.reached += 1
        await self.ctx.fire("reached")


async def _until(runtime: Runtime, state: StrEnum, ticks: int = 20_000) -> None:
    for _ in range(ticks):
        if runtime.state is state:
            return
        assert runtime.state is not Core.FAULT, runtime.fault_message
        await runtime.timers.next_tick()
    raise AssertionError(f"never reached {state}; in {runtime.state}")


@pytest.fixture
async def toy() -> AsyncIterator[tuple[Runtime, list[dict[str, object]]]]:
    config = make_config(autonomy="bite")
    driver, _world = fake_driver(config)
    bus = EventBus(driver.clock.now)
    states: list[dict[str, object]] = []
    bus.listen(lambda e: states.append(e.data) if e.kind is EventKind.STATE else None)
    runtime = Runtime(driver, config, bus, lockstep=True, flows=(ToyFlow,), reach_m=0.08)
    await runtime.start()
    yield runtime, states
    await runtime.stop()


def _submit(runtime: Runtime, kind: CommandKind) -> asyncio.Future[object]:
    return asyncio.ensure_future(runtime.submit(Command(kind, CommandSource.HTTP)))


async def test_a_flow_declared_outside_the_runtime_runs_and_shows_in_status(
    toy: tuple[Runtime, list[dict[str, object]]],
) -> None:
    runtime, states = toy
    toy_flow = runtime.flows[0]
    assert isinstance(toy_flow, ToyFlow) and toy_flow.reach_m == 0.08, "the option reached the flow"
    start = runtime.kin.tool_pose(runtime.driver.arm.joint_state().positions)[:3, 3]
    assert (await runtime.submit(Command(CommandKind.START_MEAL, CommandSource.HTTP))).accepted
    status = runtime.status()
    assert status["state"] == "reaching" and status["description"] == "reaching forward"
    assert status["moving"] and status["busy"] and runtime.moving
    # While it moves, settings are locked and go is refused with the runtime's words.
    refused = await runtime.submit(Command(CommandKind.GO, CommandSource.HTTP))
    assert not refused.accepted and refused.reason == "not while reaching forward: pause or cancel first"
    await _until(runtime, Toy.HOLDING_OUT)
    status = runtime.status()
    assert status["waiting_for"] == "go to finish" and not status["moving"]
    tool = runtime.kin.tool_pose(runtime.driver.arm.joint_state().positions)[:3, 3]
    assert tool[0] - start[0] == pytest.approx(0.08, abs=0.01), "the one motion moved the arm"
    assert (await runtime.submit(Command(CommandKind.GO, CommandSource.HTTP))).accepted
    assert runtime.state is Core.IDLE
    seen = [s["state"] for s in states]
    assert seen == ["idle", "reaching", "holding_out", "idle"], seen
    # Commands no flow here takes are unknown, not silently dropped.
    skip = await runtime.submit(Command(CommandKind.SKIP, CommandSource.HTTP))
    assert not skip.accepted and skip.code == "unknown_command"


async def test_cancel_goes_where_the_flow_declares(toy: tuple[Runtime, list[dict[str, object]]]) -> None:
    runtime, _states = toy
    assert (await runtime.submit(Command(CommandKind.START_MEAL, CommandSource.HTTP))).accepted
    for _ in range(5):
        await runtime.timers.next_tick()
    assert runtime.motion is not None, "the reach is under way"
    cancel = await runtime.submit(Command(CommandKind.CANCEL, CommandSource.HTTP))
    assert cancel.accepted and cancel.state_after == "holding_out"
    await runtime.timers.next_tick()
    assert runtime.motion is None and runtime.flows[0].reached == 0, "the reach was cancelled, not finished"
    cancel = await runtime.submit(Command(CommandKind.CANCEL, CommandSource.HTTP))
    assert cancel.accepted and cancel.state_after == "idle"
    # Paused from the flow's state, resume goes back there and cancel takes the flow's hold target.
    assert (await runtime.submit(Command(CommandKind.START_MEAL, CommandSource.HTTP))).accepted
    assert (await runtime.submit(Command(CommandKind.PAUSE, CommandSource.HTTP))).state_after == "paused"
    assert runtime.status()["waiting_for"] == "resume or cancel"
    assert (await runtime.submit(Command(CommandKind.RESUME, CommandSource.HTTP))).state_after == "reaching"
    assert (await runtime.submit(Command(CommandKind.PAUSE, CommandSource.HTTP))).accepted
    assert (await runtime.submit(Command(CommandKind.CANCEL, CommandSource.HTTP))).state_after == "idle"


async def test_estop_from_the_flows_moving_state_latches(
    toy: tuple[Runtime, list[dict[str, object]]],
) -> None:
    runtime, _states = toy
    arm = runtime.driver.arm
    assert (await runtime.submit(Command(CommandKind.START_MEAL, CommandSource.HTTP))).accepted
    for _ in range(5):
        await runtime.timers.next_tick()
    assert runtime.state is Toy.REACHING and runtime.motion is not None
    estop = await runtime.submit(Command(CommandKind.ESTOP, CommandSource.HTTP))
    assert estop.accepted and runtime.state is Core.ESTOPPED and arm.halted
    steps = [t for t in asyncio.all_tasks() if t.get_name().startswith("feedd-step-") and not t.done()]
    for _ in range(5):
        await runtime.timers.next_tick()
    assert runtime.motion is None and all(t.done() for t in steps)
    for kind in (CommandKind.GO, CommandKind.CANCEL, CommandKind.START_MEAL, CommandKind.RESUME):
        refused = await runtime.submit(Command(kind, CommandSource.HTTP))
        assert not refused.accepted and "reset" in refused.reason, refused
    assert runtime.state is Core.ESTOPPED
    assert (await runtime.submit(Command(CommandKind.RESET, CommandSource.HTTP))).accepted
    assert runtime.state is Core.IDLE and not arm.halted


def test_the_runtime_names_no_flow_state() -> None:
    """The runtime's sources name no state of a flow: its MOVING/BUSY/descriptions come from the
    declarations (checked on the feed flow's state names)."""
    from feedd.flows.feed import FeedState

    runtime_dir = Path(__file__).resolve().parents[1] / "feedd" / "runtime"
    for source in runtime_dir.glob("*.py"):
        text = source.read_text()
        imports_a_flow = "from feedd.flows" in text or "import feedd.flows" in text
        assert not imports_a_flow, f"{source.name} imports a flow"
        for state in FeedState:
            assert f'"{state.value}"' not in text and f".{state.name}" not in text, (source.name, state)
