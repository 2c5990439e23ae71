"""What the robot is doing and what it waits for, for the API, the dashboard and the state events.

Descriptions, moving and busy come from the states' declarations; what the person may do comes from
the active flow when it knows better (an idle meal waits for go), else from the state's declaration.
"""

from __future__ import annotations

from enum import StrEnum
from typing import TYPE_CHECKING, Any

from feedd.events import EventKind
from feedd.runtime.machine import Core

if TYPE_CHECKING:
    from feedd.runtime.runtime import Runtime


def waiting_for(rt: Runtime) -> str:
    state = rt.state
    active = rt.supervisor.active
    told = active.waiting_for(state)
    if told is None and state is Core.IDLE:
        # At rest after a drink or a give, that flow has nothing to ask: another may (one still
        # holding something first, then the first flow, the one the runtime starts in: the feed
        # flow's "start a meal"). Without this the dashboard said "Nothing: it is working" at rest.
        others = sorted((f for f in rt.flows if f is not active), key=lambda f: f is rt.flows[0])
        told = next((t for f in others if (t := f.waiting_for(state)) is not None), None)
    if told is not None:
        return told
    pending = rt.supervisor.pending
    if state is Core.AWAITING_GO:
        return f"go: next, {rt.table.descriptions[pending]}" if pending is not None else ""
    if state is Core.FAULT:
        return f"reset ({rt.fault_message})"
    return rt.table.spec(state.value).waits_for


def publish_state(rt: Runtime, state: StrEnum, trigger: str, previous: StrEnum | None = None) -> None:
    pending = rt.supervisor.pending
    rt.bus.publish(
        EventKind.STATE,
        state=state.value,
        previous=(previous or state).value,
        description=rt.table.descriptions[state],
        moving=state in rt.table.moving,
        busy=state in rt.table.busy,
        waiting_for=waiting_for(rt),
        trigger=trigger,
        meal_id=rt.supervisor.active.run_id(),
        pending=pending.value if pending else None,
    )


def status(rt: Runtime) -> dict[str, Any]:
    state = rt.state
    est, age = rt.perception.mouth_estimate()
    pending = rt.supervisor.pending
    return {
        "state": state.value,
        "flow": rt.supervisor.active.name,  # the flow whose state was entered last
        "description": rt.table.descriptions[state],
        "moving": state in rt.table.moving,
        "busy": state in rt.table.busy,
        "waiting_for": waiting_for(rt),
        "pending": pending.value if pending else None,
        "autonomy": rt.settings.autonomy.value,
        "estopped": state is Core.ESTOPPED,
        "fault": rt.fault_message or None,
        "clock": rt.clock.now(),
        "displaced": rt.displaced,
        "displaced_notice": rt.displaced_notice,
        **rt.supervisor.active.status_fields(),
        "mouth": None
        if est is None
        else {
            "position": [round(float(v), 4) for v in est.position],
            "age_s": round(age, 3),
            "method": est.method,
        },
        "objects": rt.perception.objects_status(),
        "health": {
            "arm": rt.driver.arm.health().status.value,
            "cameras": {name: cam.health().status.value for name, cam in rt.driver.cameras.items()},
            "scene_camera_frozen": rt.perception.scene_frozen,
            "loop": {**rt.loop.loop_health(), "watchdog_recoveries_at_rest": rt.at_rest_recoveries},
        },
        "ticks": rt.loop.tick_count,
    }
