"""The drink flow's machine on the kinematic fake (tests/fakes.py), with the sim's tool frames and a
fake cup and mouth (the drink's perception is replaced through its ``drink_sensing`` option): every
sub-task waits for go in step autonomy, each go tilts one step and a go at the maximum is refused,
less tilts back and ends the sip, a drink without a cup is refused, bite autonomy runs to the lips on
one command, a stale mouth moves nothing toward the face, cancel puts the cup back."""

from __future__ import annotations

import asyncio
import math
from collections.abc import AsyncIterator
from dataclasses import replace
from enum import StrEnum
from typing import Any

import numpy as np
import pytest

from feedd.commands import Command, CommandKind, CommandResult, CommandSource
from feedd.drivers.protocol import Driver, GripperState, GripResult, ToolName
from feedd.events import EventBus, EventKind
from feedd.flows import drink
from feedd.flows.drink import DrinkFlow, DrinkState
from feedd.motion.tools import turned_half, with_tool
from feedd.runtime.context import FlowContext
from feedd.runtime.machine import Core
from feedd.runtime.runtime import Runtime
from feedd.vision.cup import CupSighting
from feedd.vision.face import FaceBox
from feedd.vision.occluded_mouth import PlaneMouth
from sim.kinematics import shared_kinematics
from sim.tools import tool_frames
from tests.fakes import FakeArm, fake_driver, make_config

S = DrinkState
CUP_TOP = np.array([0.24, -0.44, 0.22])  # the rim's centre, as the sim's cup on its stand
MOUTH = np.array([0.72, 0.10, 0.40])
FACE_NORMAL = np.array([-math.cos(math.radians(26)), -math.sin(math.radians(26)), 0.0])


class CupArm(FakeArm):
    """The fake arm, and a cup: closing with the fingers round it (the rim pivot within 1.5 cm of the
    grasp's) holds it; opening lets it go where it is (on the stand only when the rim is there)."""

    def __init__(self, arm: FakeArm) -> None:
        self.__dict__.update(arm.__dict__)
        # The sim's Panda model, whose tool frames these are (the fake's own model has no cup frames).
        self._kin = shared_kinematics()  # type: ignore[assignment]
        self.cup_at_grasp: np.ndarray | None = None
        self.cup_held = False
        self.cup_dropped_in_air = False
        # Widths the next grasps close to (m): a cup caught off its axis reads narrower than its 76 mm
        self.askew_widths: list[float] = []
        self.grasps = 0
        self.rim_frame = tool_frames()[ToolName.CUP_RIM]

    def rim(self) -> np.ndarray:
        # the rim pivot as the flow holds the cup (drink.hand_turned: the driver's frame turned)
        kin = with_tool(self.kinematics, self.rim_frame)
        return kin.tool_pose(self.q)[:3, 3]

    async def grasp(self, width: float = 0.0, force: float = 20.0) -> GripperState:
        free = self.cup_at_grasp is not None and not self.cup_held and self._gripper.holding is None
        if free and float(np.linalg.norm(self.rim() - self.cup_at_grasp)) < 0.015:
            self.cup_held = True
            self.grasps += 1
            width = self.askew_widths.pop(0) if self.askew_widths else 0.076
            self._gripper = GripperState(GripResult.HOLDING, width)
            await asyncio.sleep(0)
            return self._gripper
        return await super().grasp(width, force)

    async def release(self, width: float = 0.08) -> GripperState:
        if self.cup_held:
            self.cup_held = False
            if self.cup_at_grasp is None or float(np.linalg.norm(self.rim() - self.cup_at_grasp)) > 0.01:
                self.cup_dropped_in_air = True
        return await super().release(width)


class FakeSensing:
    """The cup where it stands and a mouth stamped now (or, with ``mouth_fresh`` False, never again; with
    ``seeing`` False the last estimate stays and ages: the face hidden)."""

    def __init__(self) -> None:
        self.cup: CupSighting | None = CupSighting(
            CUP_TOP.copy(), 3000, (30, 110, 86, 80), (70.0, 150.0), 0.0
        )
        self.mouth_fresh = True
        self.seeing = True
        self.calibrated = 0
        self._now = 0.0

    async def find_cup(self, ctx: FlowContext) -> CupSighting | None:
        self._now = ctx.now()
        return None if self.cup is None else replace(self.cup, stamp=ctx.now())

    async def calibrate_mouth(self, ctx: FlowContext) -> None:
        self.calibrated += 1

    async def track_mouth(self, ctx: FlowContext) -> None:
        while True:
            if self.mouth_fresh and self.seeing:
                self._now = ctx.now()
            await ctx.timers.next_tick()

    def mouth(self, now: float, max_age: float) -> PlaneMouth | None:
        if not self.mouth_fresh or now - self._now > max_age:
            return None
        return PlaneMouth(MOUTH.copy(), FACE_NORMAL.copy(), self._now, FaceBox(100, 60, 80, 80), True)


def _driver(config: Any) -> tuple[Driver, CupArm]:
    driver, _world = fake_driver(config)
    arm = CupArm(driver.arm)  # type: ignore[arg-type]
    _world.arm = arm
    info = replace(driver.info, tools=tool_frames())
    return replace(driver, arm=arm, info=info), arm


@pytest.fixture
async def drinking(
    request: pytest.FixtureRequest,
) -> AsyncIterator[tuple[Runtime, CupArm, FakeSensing, list[Any]]]:
    meal = dict(getattr(request, "param", {"autonomy": "step"}))
    grasp = {key: meal.pop(key) for key in ("hand_turned", "rim_azimuth_deg") if key in meal}
    # A long watchdog: logic on a shared machine (the gradient planner steps are the CPU here).
    config = make_config(drink_tilt_step_deg=30.0, drink_tilt_max_deg=60.0, **meal)
    config = config.model_copy(update={"drink": config.drink.model_copy(update=grasp)})
    driver, arm = _driver(config)
    bus = EventBus(driver.clock.now)
    events: list[Any] = []
    bus.listen(events.append)
    sensing = FakeSensing()
    runtime = Runtime(driver, config, bus, lockstep=True, flows=(DrinkFlow,), drink_sensing=sensing)
    flow = runtime.flows[0]
    assert isinstance(flow, DrinkFlow)
    # The cup's grasp, from the flow's own geometry (the fake has no cup to find).
    offset = (
        drink.TURNED_GRASP_HEADING_OFFSET_DEG if config.drink.hand_turned else drink.GRASP_HEADING_OFFSET_DEG
    )
    heading = math.atan2(CUP_TOP[1], CUP_TOP[0]) + math.radians(offset)
    arm.rim_frame = flow.rim_frame
    radius, _ = flow._rim_from_axis()
    approach = np.array([math.cos(heading), math.sin(heading), 0.0])
    upright = drink.upright_toward(approach)
    arm.cup_at_grasp, _ = flow.rim_pose_from_held(CUP_TOP + radius * approach, upright)
    await runtime.start()
    yield runtime, arm, sensing, events
    await runtime.stop()


async def _until(runtime: Runtime, *states: StrEnum, ticks: int = 60_000) -> StrEnum:
    for _ in range(ticks):
        if runtime.state in states:
            return runtime.state
        assert runtime.state is not Core.FAULT, runtime.fault_message
        await runtime.timers.next_tick()
    raise AssertionError(f"never reached {states}; in {runtime.state}")


async def _submit(runtime: Runtime, kind: CommandKind) -> CommandResult:
    return await runtime.submit(Command(kind, CommandSource.HTTP))


def _moved(arm: CupArm, before: np.ndarray) -> float:
    return float(np.max(np.abs(arm.q - before)))


async def test_step_autonomy_gates_every_sub_task_and_tilts_in_steps(
    drinking: tuple[Runtime, CupArm, FakeSensing, list[Any]],
) -> None:
    runtime, arm, sensing, events = drinking
    assert (await _submit(runtime, CommandKind.DRINK)).accepted
    gated = []
    for expected in (S.CHANGING_TOOL, S.GRASPING, S.CARRYING, S.TO_LIPS):
        await _until(runtime, Core.AWAITING_GO)
        gated.append(runtime.pending)
        before = arm.q.copy()
        for _ in range(30):
            await runtime.timers.next_tick()
        assert _moved(arm, before) < 1e-6, f"nothing moves before the go for {expected}"
        assert (await _submit(runtime, CommandKind.GO)).accepted
    assert gated == [S.CHANGING_TOOL, S.GRASPING, S.CARRYING, S.TO_LIPS], "the spoon away first"
    assert arm.cup_held and sensing.calibrated == 1
    await _until(runtime, S.AT_LIPS)
    assert "go to tilt" in runtime.status()["waiting_for"]
    for step in (1, 2):
        assert (await _submit(runtime, CommandKind.GO)).accepted
        await _until(runtime, S.AT_LIPS)
        assert runtime.status()["drink"]["tilt_deg"] == pytest.approx(30.0 * step, abs=2.5)
    before = arm.q.copy()
    refused = await _submit(runtime, CommandKind.GO)
    assert not refused.accepted and refused.code == "tilt_max" and "maximum tilt" in refused.reason
    for _ in range(30):
        await runtime.timers.next_tick()
    assert _moved(arm, before) < 1e-6 and runtime.state is S.AT_LIPS, "a refused go moves nothing"
    logged = [e.data for e in events if e.kind is EventKind.COMMAND and not e.data["accepted"]]
    assert logged and logged[-1]["code"] == "tilt_max", "the refusal is in the log"
    assert (await _submit(runtime, CommandKind.LESS)).accepted
    await _until(runtime, Core.AWAITING_GO)
    sips = [e.data for e in events if e.kind is EventKind.SIP]
    assert len(sips) == 1 and sips[0]["result"] == "sipped" and sips[0]["tilts"] == 2
    assert sips[0]["tilt_deg"] == pytest.approx(60.0, abs=2.5) and sips[0]["source"] == "http"
    assert runtime.status()["drink"]["tilt_deg"] == pytest.approx(0.0, abs=1.0)
    assert runtime.pending is S.MOVING_AWAY
    assert (await _submit(runtime, CommandKind.GO)).accepted
    await _until(runtime, Core.AWAITING_GO)
    assert runtime.pending is S.RETURNING
    assert (await _submit(runtime, CommandKind.GO)).accepted
    await _until(runtime, Core.IDLE)
    assert not arm.cup_held and not arm.cup_dropped_in_air, "put back on its stand, then let go"


async def test_a_drink_with_no_cup_in_view_is_refused_and_nothing_moves(
    drinking: tuple[Runtime, CupArm, FakeSensing, list[Any]],
) -> None:
    runtime, arm, sensing, events = drinking
    sensing.cup = None
    before = arm.q.copy()
    await _submit(runtime, CommandKind.DRINK)
    await _until(runtime, Core.IDLE)
    for _ in range(20):
        await runtime.timers.next_tick()
    assert _moved(arm, before) < 1e-6
    refusals = [e.data for e in events if e.kind is EventKind.COMMAND and not e.data["accepted"]]
    assert refusals and refusals[-1]["code"] == "no_cup" and "no cup" in refusals[-1]["reason"]


@pytest.mark.parametrize("drinking", [{"autonomy": "bite"}], indirect=True)
async def test_a_cup_caught_askew_is_let_go_looked_at_again_and_taken_square(
    drinking: tuple[Runtime, CupArm, FakeSensing, list[Any]],
) -> None:
    runtime, arm, sensing, events = drinking
    arm.askew_widths = [0.064]
    looks = 0
    find = sensing.find_cup

    async def counted(ctx: FlowContext) -> CupSighting | None:
        nonlocal looks
        looks += 1
        return await find(ctx)

    sensing.find_cup = counted  # type: ignore[method-assign]
    assert (await _submit(runtime, CommandKind.DRINK)).accepted
    await _until(runtime, S.AT_LIPS)
    tools_seen = [(e.data["action"], e.data["result"]) for e in events if e.kind is EventKind.TOOL]
    assert ("let_go_askew", "empty") in tools_seen, tools_seen
    assert arm.grasps == 2 and looks == 2, "let go, looked at again, taken again"
    assert arm.cup_held and not arm.cup_dropped_in_air
    assert not [e for e in events if e.kind is EventKind.FAULT], "a second, square grasp is no fault"


@pytest.mark.parametrize("drinking", [{"autonomy": "bite"}], indirect=True)
async def test_an_estop_while_the_open_hand_is_at_an_askew_cup_then_cancel_backs_out_before_home(
    drinking: tuple[Runtime, CupArm, FakeSensing, list[Any]],
) -> None:
    runtime, arm, _sensing, events = drinking
    arm.askew_widths = [0.064]
    assert (await _submit(runtime, CommandKind.DRINK)).accepted
    for _ in range(60_000):
        if any(e.kind is EventKind.TOOL and e.data["action"] == "let_go_askew" for e in events):
            break
        await runtime.timers.next_tick()
    assert (await _submit(runtime, CommandKind.ESTOP)).accepted
    assert not arm.cup_held, "let go: the open fingers are round the cup"
    assert (await _submit(runtime, CommandKind.RESET)).accepted
    await _until(runtime, Core.IDLE)
    mark = len(events)
    assert (await _submit(runtime, CommandKind.CANCEL)).state_after == S.RETURNING.value
    await _until(runtime, Core.IDLE)
    motions = [e.data["motion"] for e in events[mark:] if e.kind is EventKind.MOTION]
    names = list(dict.fromkeys(motions))
    assert names[:2] == ["off_cup", "up_from_cup"] and names[-1] == "home", names
    assert not arm.cup_held and not arm.cup_dropped_in_air


@pytest.mark.parametrize("drinking", [{"autonomy": "bite"}], indirect=True)
async def test_a_cup_caught_askew_twice_is_left_standing_and_the_drink_stops_with_the_reason(
    drinking: tuple[Runtime, CupArm, FakeSensing, list[Any]],
) -> None:
    runtime, arm, _sensing, events = drinking
    arm.askew_widths = [0.064, 0.066]
    assert (await _submit(runtime, CommandKind.DRINK)).accepted
    await _until(runtime, Core.IDLE)
    faults = [e.data for e in events if e.kind is EventKind.FAULT]
    assert [f["code"] for f in faults] == ["cup_grasp_askew"], faults
    assert "66 mm on a 76 mm cup" in faults[0]["message"]
    states = [e.data["state"] for e in events if e.kind is EventKind.STATE]
    assert S.CARRYING.value not in states, "an askew cup is never carried"
    assert arm.grasps == 2 and not arm.cup_held and not arm.cup_dropped_in_air
    done = [e.data for e in events if e.kind is EventKind.TOOL and e.data.get("action") == "drink_done"]
    assert [d["result"] for d in done] == ["grasp_askew"], done


@pytest.mark.parametrize("drinking", [{"autonomy": "bite"}], indirect=True)
async def test_bite_autonomy_runs_to_the_lips_on_one_command_and_the_tilt_waits(
    drinking: tuple[Runtime, CupArm, FakeSensing, list[Any]],
) -> None:
    runtime, arm, _sensing, events = drinking
    assert (await _submit(runtime, CommandKind.DRINK)).accepted
    await _until(runtime, S.AT_LIPS)
    seen = [e.data["state"] for e in events if e.kind is EventKind.STATE]
    assert "awaiting_go" not in seen, seen
    before = arm.q.copy()
    for _ in range(120):
        await runtime.timers.next_tick()
    assert runtime.state is S.AT_LIPS and _moved(arm, before) < 1e-6, "the tilt waits for the person"
    # cancel at the lips, tilted: upright, away, back on the stand, let go; cancel is refused meanwhile
    assert (await _submit(runtime, CommandKind.GO)).accepted
    await _until(runtime, S.AT_LIPS)
    assert (await _submit(runtime, CommandKind.CANCEL)).state_after == S.RETURNING.value
    again = await _submit(runtime, CommandKind.CANCEL)
    assert not again.accepted and "always finishes" in again.reason
    await _until(runtime, Core.IDLE)
    assert not arm.cup_held and not arm.cup_dropped_in_air
    sips = [e.data for e in events if e.kind is EventKind.SIP]
    assert sips and sips[-1]["result"] == "cancelled"


@pytest.mark.parametrize("drinking", [{"autonomy": "bite"}], indirect=True)
async def test_without_a_fresh_mouth_nothing_moves_toward_the_face(
    drinking: tuple[Runtime, CupArm, FakeSensing, list[Any]],
) -> None:
    runtime, arm, sensing, events = drinking
    assert (await _submit(runtime, CommandKind.DRINK)).accepted
    await _until(runtime, S.CARRYING)
    sensing.mouth_fresh = False
    closest = math.inf
    while runtime.state is not Core.IDLE:
        assert runtime.state is not Core.FAULT, runtime.fault_message
        closest = min(closest, float(np.linalg.norm(arm.rim() - MOUTH)))
        await runtime.timers.next_tick()
    assert closest > 0.25, f"the cup came {closest:.2f} m from the mouth without a fresh estimate"
    faults = [e.data["code"] for e in events if e.kind is EventKind.FAULT]
    assert "face_lost" in faults and not arm.cup_held and not arm.cup_dropped_in_air


@pytest.mark.parametrize("drinking", [{"autonomy": "bite"}], indirect=True)
async def test_the_tilted_hand_may_hide_the_face_within_a_sip_but_a_sip_starts_only_on_a_fresh_mouth(
    drinking: tuple[Runtime, CupArm, FakeSensing, list[Any]],
) -> None:
    runtime, _arm, sensing, events = drinking
    assert (await _submit(runtime, CommandKind.DRINK)).accepted
    await _until(runtime, S.AT_LIPS)
    assert (await _submit(runtime, CommandKind.GO)).accepted
    await _until(runtime, S.AT_LIPS)
    # Tilted, the hand hides the whole face (as in the sim): the next step of the same sip still goes.
    sensing.seeing = False
    assert (await _submit(runtime, CommandKind.GO)).accepted
    await _until(runtime, S.AT_LIPS)
    assert runtime.status()["drink"]["tilt_deg"] == pytest.approx(60.0, abs=2.5)
    assert (await _submit(runtime, CommandKind.LESS)).accepted
    await _until(runtime, S.MOVING_AWAY, S.RETURNING, Core.IDLE)
    await _until(runtime, Core.IDLE)
    assert not [e for e in events if e.kind is EventKind.FAULT], "no face_lost within the sip"
    # A new drink with the face still hidden: it never gets to the lips (the carry holds, then gives up).
    events.clear()
    assert (await _submit(runtime, CommandKind.DRINK)).accepted
    await _until(runtime, S.CARRYING)
    await _until(runtime, Core.IDLE)
    assert "face_lost" in [e.data["code"] for e in events if e.kind is EventKind.FAULT]


@pytest.mark.parametrize("drinking", [{"autonomy": "bite"}], indirect=True)
async def test_the_first_tilt_of_a_sip_holds_for_a_fresh_mouth_then_gives_up_without_tilting(
    drinking: tuple[Runtime, CupArm, FakeSensing, list[Any]],
) -> None:
    runtime, arm, sensing, events = drinking
    assert (await _submit(runtime, CommandKind.DRINK)).accepted
    await _until(runtime, S.AT_LIPS)
    sensing.seeing = False
    for _ in range(int(runtime.config.control.tick_hz)):  # a second: the last estimate goes stale
        await runtime.timers.next_tick()
    before = arm.q.copy()
    assert (await _submit(runtime, CommandKind.GO)).accepted
    await _until(runtime, S.RETURNING)
    assert _moved(arm, before) < 1e-9, "no tilt from a stale mouth"
    assert "face_lost" in [e.data["code"] for e in events if e.kind is EventKind.FAULT]
    await _until(runtime, Core.IDLE)
    assert not arm.cup_held and not arm.cup_dropped_in_air


SUB_TASKS = [
    S.GRASPING,
    S.CARRYING,
    S.TO_LIPS,
    S.TILTING,
    S.AT_LIPS,
    S.TILTING_BACK,
    S.MOVING_AWAY,
    S.RETURNING,
]


async def _drive_to(runtime: Runtime, target: StrEnum) -> None:
    """Bite autonomy: one drink runs to the lips; the tilt states need the person's go and less."""
    assert (await _submit(runtime, CommandKind.DRINK)).accepted
    if target in (S.TILTING, S.AT_LIPS, S.TILTING_BACK, S.MOVING_AWAY, S.RETURNING):
        await _until(runtime, S.AT_LIPS)
        assert (await _submit(runtime, CommandKind.GO)).accepted
        if target is S.TILTING:
            return
        await _until(runtime, S.AT_LIPS)
        if target is S.AT_LIPS:
            return
        assert (await _submit(runtime, CommandKind.LESS)).accepted
    await _until(runtime, target)
    for _ in range(20):  # well into the sub-task's motion
        await runtime.timers.next_tick()


@pytest.mark.parametrize("drinking", [{"autonomy": "bite"}], indirect=True)
async def test_an_estop_in_every_sub_task_holds_the_cup_still_and_a_cancel_then_puts_it_back(
    drinking: tuple[Runtime, CupArm, FakeSensing, list[Any]],
) -> None:
    runtime, arm, _sensing, _events = drinking
    for target in SUB_TASKS:
        await _drive_to(runtime, target)
        held = arm.cup_held
        assert (await _submit(runtime, CommandKind.ESTOP)).accepted
        still = arm.q.copy()
        for _ in range(30):
            await runtime.timers.next_tick()
        assert runtime.state is Core.ESTOPPED and arm.halted and _moved(arm, still) < 1e-9, target
        assert arm.cup_held == held and not arm.cup_dropped_in_air, f"{target}: the cup stays as it was"
        assert (await _submit(runtime, CommandKind.RESET)).accepted
        # After the reset the cup (if held) goes back on cancel; cancel from a drink state does the same.
        drink = runtime.status()["drink"]
        assert drink["under_way"] and drink["holding_cup"] == arm.cup_held, target  # not a "last drink"
        if arm.cup_held:
            assert "cancel to put the cup back" in runtime.status()["waiting_for"], target
            assert (await _submit(runtime, CommandKind.CANCEL)).state_after == S.RETURNING.value
            await _until(runtime, Core.IDLE)
            assert not runtime.status()["drink"]["under_way"], f"{target}: the drink ended with the return"
            assert runtime.status()["waiting_for"], f"{target}: at rest the robot says what it waits for"
        await _until(runtime, Core.IDLE)
        assert not arm.cup_held and not arm.cup_dropped_in_air, f"{target}: back on its stand"
        if target is S.GRASPING:
            # and a plain cancel in the middle of a sub-task, without an e-stop
            await _drive_to(runtime, S.CARRYING)
            assert (await _submit(runtime, CommandKind.CANCEL)).state_after == S.RETURNING.value
            await _until(runtime, Core.IDLE)
            assert not arm.cup_held and not arm.cup_dropped_in_air


async def _tilt_swing(runtime: Runtime, arm: CupArm) -> np.ndarray:
    """Drink to the lips in bite autonomy, tilt two 30-degree steps: how far each joint moved."""
    assert (await _submit(runtime, CommandKind.DRINK)).accepted
    await _until(runtime, S.AT_LIPS)
    assert arm.cup_held
    at_lips = arm.q.copy()
    for step in (1, 2):
        assert (await _submit(runtime, CommandKind.GO)).accepted
        await _until(runtime, S.AT_LIPS)
        assert runtime.status()["drink"]["tilt_deg"] == pytest.approx(30.0 * step, abs=2.5)
    return np.abs(arm.q - at_lips)


@pytest.mark.parametrize(
    "drinking",
    [
        # The default: the rim point 45 degrees round the cup. With the rim point opposite the palm
        # (drink.rim_azimuth_deg = 0) the side grasp reaches 60 degrees here only by swinging joint 3 by
        # 1.47 rad (checked by setting it to 0 here; at 30 this path is clear to 60 but stalls on the
        # way to 70, at 60 the way to the ready pose stalls).
        {"autonomy": "bite"},
        # The hand turned half a turn about its approach axis (measured with the rim point at 0).
        {"autonomy": "bite", "hand_turned": True, "rim_azimuth_deg": 0.0},
    ],
    ids=["rim_point_45", "turned_hand"],
    indirect=True,
)
async def test_the_tilt_runs_on_the_wrist_with_the_shoulder_and_elbow_still(
    drinking: tuple[Runtime, CupArm, FakeSensing, list[Any]],
) -> None:
    runtime, arm, _sensing, _events = drinking
    swing = await _tilt_swing(runtime, arm)
    assert float(swing[:4].max()) < 0.5, swing
    assert (await _submit(runtime, CommandKind.CANCEL)).accepted
    await _until(runtime, Core.IDLE)
    assert not arm.cup_held and not arm.cup_dropped_in_air


def test_the_turned_rim_frame_is_the_same_cup_half_a_turn_about_the_grasp_axis() -> None:
    frames = tool_frames()
    rim, grasp = frames[ToolName.CUP_RIM], frames[ToolName.GRASP]
    turned = turned_half(rim, grasp)
    assert np.allclose(turned_half(turned, grasp).offset, rim.offset), "two half turns are none"

    def from_grasp(frame: Any) -> np.ndarray:  # the grasp point in the rim frame: the cup's radius, height
        return frame.offset[:3, :3].T @ (frame.offset[:3, 3] - grasp.offset[:3, 3])

    assert np.allclose(from_grasp(turned), from_grasp(rim)), "the same cup, held the same way round it"
    assert float(turned.offset[:3, 2] @ rim.offset[:3, 2]) == pytest.approx(-1.0), "its axis the other way"


@pytest.mark.parametrize("drinking", [{"autonomy": "bite"}], indirect=True)
async def test_the_open_fingers_go_round_the_cup_slowly_and_on_the_line(
    drinking: tuple[Runtime, CupArm, FakeSensing, list[Any]],
) -> None:
    runtime, arm, _sensing, _events = drinking
    flow = runtime.flows[0]
    made: dict[str, Any] = {}
    original = flow.ctx.motion

    def recording(name: str, goal: Any, **kwargs: Any) -> Any:
        motion = original(name, goal, **kwargs)
        made[name] = motion
        return motion

    flow.ctx.motion = recording  # type: ignore[method-assign]
    assert (await _submit(runtime, CommandKind.DRINK)).accepted
    await _until(runtime, S.AT_LIPS)
    for name in ("to_cup", "round_cup"):
        motion = made[name]
        assert motion.tolerance == drink.ON_THE_LINE, name
        assert motion.speed.far_speed <= drink.AT_CUP_SPEED_MPS, name
        assert motion.goal.reach == drink.AT_CUP_SPACING_M, name
    carry = made["to_transit"]
    assert carry.tolerance.position > drink.ON_THE_LINE.position  # the carry keeps the planner's own
    assert (await _submit(runtime, CommandKind.CANCEL)).accepted
    await _until(runtime, Core.IDLE)
    assert not arm.cup_held and not arm.cup_dropped_in_air
