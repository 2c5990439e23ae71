"""The give flow against the real PyBullet sim (DIRECT, lockstep): a hand-over of the red jar, refusals
(two red jars, nothing on the table) that move nothing, and a cancel and an e-stop injected in every
sub-task, each ending safe: the object still held unless "open" was said, the arm still.

Fast settings (the arm at its top speed, few grains, no mouth tracker) keep each run to seconds; the
flow, the segmentation and the grasp are the ones a user gets.
"""

from __future__ import annotations

from collections.abc import AsyncIterator, Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from feedd.commands import Command, CommandKind, CommandResult, CommandSource
from feedd.config import Config, load_config, parse_config
from feedd.daemon import Daemon
from feedd.drivers.protocol import GripResult
from feedd.flows import MealController, State
from feedd.flows.give import GiveFlow, GiveState
from feedd.runtime.machine import Core
from sim.objects import BOTTLE

pytestmark = pytest.mark.sim

TICKS = 60 * 120  # a safety net of 120 s of sim time per wait, not a timing assertion
STILL_RAD_S = 0.02  # joint speed below which the arm is still


def give_config(
    data_dir: Path, *, objects: str = "default", autonomy: str = "bite", cup: bool = False
) -> Config:
    data = load_config(environ={}).model_dump(mode="json")
    data["driver"].update(realtime=False, seed=2)
    data["driver"]["settings"].update({"objects": objects, "grain_count": 40, "cup": cup})
    data["meal"].update({"autonomy": autonomy, "speed_far_mps": 0.25, "speed_near_mps": 0.15})
    data["vision"]["scene_rate_hz"] = 0.0  # the give flow does not track the mouth
    data["store"]["data_dir"] = str(data_dir)
    data["inputs"]["udp"]["enabled"] = False
    data["control"]["watchdog_s"] = 0.5  # as in test_meal_sim: lockstep on a loaded CI machine
    return parse_config(data)


async def started(config: Config) -> Daemon:
    d = Daemon(config)
    await d.start()
    return d


@pytest.fixture
async def daemon(tmp_path: Path) -> AsyncIterator[Daemon]:
    d = await started(give_config(tmp_path))
    yield d
    await d.stop()


def give(d: Daemon) -> GiveFlow:
    return next(f for f in d.controller.flows if isinstance(f, GiveFlow))


async def say(d: Daemon, kind: CommandKind, **args: Any) -> CommandResult:
    return await d.submit(Command(kind, CommandSource.HTTP, args))


async def wait_until(c: MealController, done: Callable[[], bool], what: str) -> None:
    for _ in range(TICKS):
        if done():
            return
        if c.state is State.FAULT:
            raise AssertionError(f"fault while waiting for {what}: {c.fault_message}")
        await c.timers.next_tick()
    raise AssertionError(f"never {what}; stuck in {c.state}")


def holding_object(d: Daemon) -> bool:
    state = d.driver.arm.gripper()
    return state.result is GripResult.HOLDING and state.holding is None


async def arm_still(c: MealController) -> bool:
    for _ in range(30):  # half a second to come to rest (an e-stop brakes)
        await c.timers.next_tick()
    return float(np.max(np.abs(c.driver.arm.joint_state().velocities))) < STILL_RAD_S


async def test_the_red_jar_on_the_left_is_handed_over(daemon: Daemon) -> None:
    c = daemon.controller
    result = await say(daemon, CommandKind.GIVE, description="the red jar on the left")
    assert result.accepted, result.reason
    await wait_until(c, lambda: c.state is GiveState.WAITING_OPEN, "at the person")
    assert holding_object(daemon)
    status = c.status()
    assert status["give"]["object"] == "red jar" and status["give"]["holding"] is True
    assert any(o["name"] == "red jar" and o["bbox_px"] for o in status["objects"])
    # What the truth says: the jar is in the fingers, in front of the person's chest.
    jar = next(o for o in daemon.driver.truth.objects() if o.name == "red jar")  # type: ignore[attr-defined]
    assert jar.centre[2] > 0.05 and np.linalg.norm(jar.centre[:2] - [0.47, 0.10]) < 0.08
    assert (await say(daemon, CommandKind.OPEN)).accepted
    await wait_until(c, lambda: c.state is Core.IDLE, "home again")
    assert not holding_object(daemon)
    done = give(daemon).last
    assert done is not None and done.handed_over and done.result == "handed_over"
    assert done.truth["true_object"] == "red jar" and done.truth["position_error_m"] < 0.02


@pytest.mark.parametrize(
    ("objects", "description", "code"),
    [("two_red_jars", "the red jar", "ambiguous"), ("none", "the red jar", "no_objects")],
)
async def test_a_give_that_cannot_be_resolved_is_refused_and_nothing_moves(
    tmp_path: Path, objects: str, description: str, code: str
) -> None:
    d = await started(give_config(tmp_path, objects=objects))
    try:
        c = d.controller
        q0 = c.driver.arm.joint_state().positions.copy()
        assert (await say(d, CommandKind.GIVE, description=description)).accepted
        await wait_until(c, lambda: give(d).last is not None, "refused")
        await wait_until(c, lambda: c.state is Core.IDLE, "idle")
        done = give(d).last
        assert done is not None and done.result == "refused" and done.code == code
        if code == "ambiguous":
            assert done.reason == "two red jars: left or right?"
        else:
            assert "nothing on the table" in done.reason
        assert np.max(np.abs(c.driver.arm.joint_state().positions - q0)) < 1e-3
        assert c.status()["give"]["handed_over"] is False
    finally:
        await d.stop()


SUB_TASKS = [
    GiveState.FINDING_OBJECT,
    GiveState.GIVE_STOWING_SPOON,
    GiveState.PICKING_OBJECT,
    GiveState.CARRYING_OBJECT,
    GiveState.WAITING_OPEN,
]


@pytest.mark.parametrize("stop", ["cancel", "estop"])
@pytest.mark.parametrize("sub_task", SUB_TASKS, ids=[s.value for s in SUB_TASKS])
async def test_a_cancel_or_estop_in_any_sub_task_ends_safe(
    tmp_path: Path, sub_task: GiveState, stop: str
) -> None:
    d = await started(give_config(tmp_path))
    try:
        c = d.controller
        assert (await say(d, CommandKind.GIVE, description="the bottle")).accepted
        # Into the sub-task, and some way into its motion (after the grasp, for the pick-up).
        await wait_until(c, lambda: c.state is sub_task, f"in {sub_task}")
        if sub_task is GiveState.PICKING_OBJECT:
            await wait_until(c, lambda: holding_object(d), "holding the bottle")
        elif sub_task is not GiveState.FINDING_OBJECT:
            for _ in range(40):
                await c.timers.next_tick()
        held = holding_object(d)
        if stop == "estop":
            assert (await say(d, CommandKind.ESTOP)).accepted
            assert c.state is Core.ESTOPPED
            assert await arm_still(c)
            assert holding_object(d) == held  # never let go by an e-stop
            done = give(d).run
            assert done is not None and done.result == "estopped"
            if held:
                # After the reset the person (or the caregiver) says "open": it lets go, the arm goes home.
                assert (await say(d, CommandKind.RESET)).accepted
                refused = await say(d, CommandKind.GIVE, description="the apple")
                assert not refused.accepted and "open" in refused.reason
                assert (await say(d, CommandKind.OPEN)).accepted
                await wait_until(c, lambda: c.state is Core.IDLE and not c.displaced, "home after open")
                assert not holding_object(d) and await arm_still(c)
            return
        assert (await say(d, CommandKind.CANCEL)).accepted
        if held:
            # Carried back over its place and lowered onto the table, still held, waiting for open.
            await wait_until(c, lambda: c.state is GiveState.WAITING_OPEN, "put back")
            assert holding_object(d) and await arm_still(c)
            bottle = next(o for o in d.driver.truth.objects() if o.name == "bottle")  # type: ignore[attr-defined]
            assert np.linalg.norm(bottle.centre[:2] - BOTTLE.xy) < 0.03 and bottle.centre[2] < 0.09
            assert (await say(d, CommandKind.OPEN)).accepted
        await wait_until(c, lambda: c.state is Core.IDLE, "idle")
        assert not holding_object(d) and await arm_still(c)
        done = give(d).last
        assert done is not None and done.result in ("cancelled", "put_back") and not done.handed_over
    finally:
        await d.stop()
