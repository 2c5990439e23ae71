"""Tools on the real sim: the tool frames, the grasp model, and the spoon put down in its holder and
taken back through the flows' tool-change steps (feedd/flows/tools.py)."""

from __future__ import annotations

import asyncio
import math
from collections.abc import AsyncIterator

import numpy as np
import pytest

from feedd.config import load_config, parse_config
from feedd.drivers.protocol import Driver, DriverOptions, GripperState, GripResult, ToolName
from feedd.events import EventBus, EventKind
from feedd.flows import feed
from feedd.flows.tools import holding, put_spoon_away, take_spoon
from feedd.motion.tools import with_tool
from feedd.runtime.context import FlowContext
from feedd.runtime.runtime import Runtime
from sim import operations, world
from sim.driver import create_driver, sim_handle
from sim.ik import solve_pose_from
from sim.objects import MEDICINE_JAR
from sim.scoop_demo import move_joints
from sim.spoon import SPOON_GRIP_WIDTH

pytestmark = pytest.mark.sim

CAMERAS_OFF = {
    "scene_camera": {"rate_hz": 0},
    "spoon_camera": {"rate_hz": 0},
    "workspace_camera": {"rate_hz": 0},
}
TICK = 0.02


@pytest.fixture
async def driver() -> AsyncIterator[Driver]:
    sim = await create_driver(DriverOptions(seed=2, settings={**CAMERAS_OFF, "grain_count": 10}))
    await sim.arm.enable()
    try:
        yield sim
    finally:
        await sim.close()


async def _ticking(
    driver: Driver, call: asyncio.Future[GripperState] | asyncio.Task[GripperState]
) -> GripperState:
    """Hold the arm where it is and let clock time pass until the gripper call returns."""
    hold = driver.arm.joint_state().positions.copy()
    for _ in range(round(5.0 / TICK)):
        if call.done():
            break
        if not driver.arm.halted:
            driver.arm.command_joints(hold)
        await driver.clock.advance(TICK)
    return call.result()


async def _gripper(driver: Driver, kind: str, *args: float) -> GripperState:
    method = driver.arm.grasp if kind == "grasp" else driver.arm.release
    return await _ticking(driver, asyncio.ensure_future(method(*args)))


async def _move_grasp_point(driver: Driver, position: np.ndarray, duration: float = 2.0) -> None:
    """The GRASP frame to ``position``, hand pointing down (grasp frame z up), by IK and a joint move."""
    grasp = with_tool(driver.arm.kinematics, driver.info.tools[ToolName.GRASP])
    target = np.eye(4)
    target[:3, 3] = position
    q = solve_pose_from(grasp, target, [driver.arm.joint_state().positions, world.IK_SEED])
    await move_joints(driver, q, duration)


async def test_the_grasp_frame_is_between_the_fingertips_in_the_world(driver: Driver) -> None:
    engine = sim_handle(driver).engine
    q = driver.arm.joint_state().positions
    modelled = with_tool(driver.arm.kinematics, driver.info.tools[ToolName.GRASP]).tool_pose(q)

    midpoint, lowest, franka_target = await engine.run(operations.fingertips)
    # At home the hand points straight down: the fingers' boxes are mirror images about its axis.
    assert np.linalg.norm(modelled[:2, 3] - midpoint[:2]) < 1e-3
    # On Franka's own grasp target, 7 mm up from the fingertips, on the pads.
    assert np.linalg.norm(modelled[:3, 3] - franka_target) < 1e-4
    assert 0.004 < modelled[2, 3] - lowest < 0.012
    assert modelled[2, 2] > 0.999, "the grasp frame's z is up with the hand pointing down"


async def test_a_table_object_is_grasped_lifted_and_put_back(driver: Driver) -> None:
    engine = sim_handle(driver).engine
    dropped = await _gripper(driver, "release")
    assert dropped.result is GripResult.EMPTY and dropped.holding is None
    nothing = await _gripper(driver, "grasp")
    assert nothing.result is GripResult.EMPTY and nothing.width < 0.002, "closing on nothing"
    await _gripper(driver, "release")

    start = await engine.run(operations.object_pose, MEDICINE_JAR.name)
    above = start[:3, 3].copy()
    above[2] = 0.16
    grip = above.copy()
    grip[2] = 0.045  # on the jar's body, below its cover, the palm clear of the cover's top
    await _move_grasp_point(driver, above)
    await _move_grasp_point(driver, grip, 1.5)
    held = await _gripper(driver, "grasp")
    assert held.result is GripResult.HOLDING and held.holding is None
    assert abs(held.width - 2 * MEDICINE_JAR.parts[0].size[0]) < 0.003, held.width

    await _move_grasp_point(driver, above, 1.5)
    lifted = await engine.run(operations.object_pose, MEDICINE_JAR.name)
    assert lifted[2, 3] - start[2, 3] > 0.10, "the jar came along"
    assert lifted[:3, 2] @ np.array([0.0, 0.0, 1.0]) > math.cos(math.radians(5)), "upright in the grasp"

    await _move_grasp_point(driver, grip + np.array([0.0, 0.0, 0.002]), 1.5)
    let_go = await _gripper(driver, "release")
    assert let_go.result is GripResult.EMPTY and let_go.holding is None
    await _move_grasp_point(driver, above, 1.5)
    back = await engine.run(operations.object_pose, MEDICINE_JAR.name)
    assert np.linalg.norm(back[:3, 3] - start[:3, 3]) < 0.01, "on the table where it was"
    assert back[:3, 2] @ np.array([0.0, 0.0, 1.0]) > math.cos(math.radians(5))


async def test_a_halt_during_the_grasp_reports_failed_and_keeps_what_is_held(driver: Driver) -> None:
    await _gripper(driver, "release")
    call = asyncio.ensure_future(driver.arm.grasp())
    await asyncio.sleep(0)  # the call is made: a gripper command takes effect from the next advance
    await driver.clock.advance(0.05)  # the fingers are on their way
    driver.arm.halt()
    state = await _ticking(driver, call)
    assert state.result is GripResult.FAILED
    assert 0.01 < state.width < 0.079, "stopped where the halt found them"
    still = await _gripper(driver, "grasp")
    assert still.result is GripResult.FAILED, "a halted arm's gripper does not move"
    await driver.arm.enable()
    assert (await _gripper(driver, "grasp")).result is GripResult.EMPTY


@pytest.fixture
async def runtime() -> AsyncIterator[Runtime]:
    data = load_config(environ={}).model_dump(mode="json")
    data["driver"]["realtime"] = False
    data["control"]["watchdog_s"] = 0.5
    config = parse_config(data)
    sim = await create_driver(DriverOptions(seed=4, settings={**CAMERAS_OFF, "grain_count": 10}))
    bus = EventBus(sim.clock.now)
    rt = Runtime(sim, config, bus, lockstep=True, flows=(feed.FLOW,))  # idle: the steps run on their own
    rt.perception.set_camera = lambda name, hz: None  # type: ignore[method-assign]  # no renders needed
    await rt.start()
    try:
        yield rt
    finally:
        await rt.stop()
        await sim.close()


async def test_the_spoon_goes_into_its_holder_and_comes_back_into_the_same_grasp(runtime: Runtime) -> None:
    ctx = FlowContext(runtime)
    engine = sim_handle(runtime.driver).engine
    events: list[dict[str, object]] = []
    runtime.bus.listen(lambda e: events.append(e.data) if e.kind is EventKind.TOOL else None)

    before = await engine.run(operations.spoon_in_hand)
    await put_spoon_away(ctx)
    assert holding(ctx).holding is None and holding(ctx).result is GripResult.EMPTY
    holder = runtime.driver.info.spoon_holder
    assert holder is not None
    resting = await engine.run(operations.spoon_pose)
    assert np.linalg.norm(resting[:3, 3] - holder[:3, 3]) < 0.002, "the spoon sits in its holder"
    tip_clear = (await engine.run(operations.tool_pose))[2, 3]
    assert tip_clear > holder[2, 3] + 0.05, "the hand went back up"

    await take_spoon(ctx)
    state = holding(ctx)
    assert state.result is GripResult.HOLDING and state.holding is ToolName.SPOON
    assert abs(state.width - SPOON_GRIP_WIDTH) < 0.003
    caught = await engine.run(operations.last_grasp_error)
    after = await engine.run(operations.spoon_in_hand)
    error = np.linalg.inv(before) @ after
    angle = math.degrees(math.acos(min(1.0, (np.trace(error[:3, :3]) - 1) / 2)))
    assert np.linalg.norm(error[:3, 3]) < 0.002 and angle < 2.0, (error, angle)
    # Where the fingers caught it, before the grip's key seated it: the arm's own accuracy.
    assert np.linalg.norm(caught[:3, 3]) < 0.003
    assert [(e["tool"], e["action"], e["result"]) for e in events] == [
        ("spoon", "put_away", "empty"),
        ("spoon", "take", "holding"),
    ]
