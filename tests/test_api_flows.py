"""The API's flow-neutral surface against the fake daemon of test_api_unit: results of any kind (sips,
hand-overs, tool changes) with their source command, the flows' status passed through, the workspace
camera, and the camera calibration route."""

from __future__ import annotations

import asyncio
from typing import Any

import numpy as np

from feedd.events import EventKind
from tests.test_api_unit import JSON, FakeCamera, Served, served, served_factory  # noqa: F401


async def test_sips_handovers_and_tools_with_their_source_command(served: Served) -> None:  # noqa: F811
    bus = served.daemon.bus
    async with served.client() as http:
        await http.post("/api/v1/commands/start_meal", headers=JSON)
        bus.publish(EventKind.TOOL, tool="spoon", action="put_away", result="empty", width=0.0)
        for index, (ml, spilled) in enumerate([(12.0, 0.5), (9.5, 0.0)]):
            bus.publish(
                EventKind.SIP,
                sip_index=index,
                ml=ml,
                spilled_ml=spilled,
                tilt_deg=15.0 + 5 * index,
                cup={"ml_left": 150.0 - ml},
                source="switch",
                command_id=40 + index,
            )
        bus.publish(
            EventKind.HANDOVER,
            object="red jar",
            handed_over=True,
            position=np.array([0.5, 0.1, 0.05]),
            source="speech",
            command_id=77,
        )
        await asyncio.to_thread(served.daemon.store.flush)
        meal_id = served.daemon.controller.meal_id

        sips = (await http.get("/api/v1/sips")).json()
        assert sips["kind"] == "sip" and sips["next_offset"] is None
        assert [(s["ml"], s["spilled_ml"], s["source"], s["command_id"]) for s in sips["items"]] == [
            (9.5, 0.0, "switch", 41),
            (12.0, 0.5, "switch", 40),
        ]
        assert sips["items"][0]["cup"] == {"ml_left": 140.5} and sips["items"][0]["meal_id"] == meal_id
        first = (await http.get("/api/v1/sips", params={"limit": 1})).json()
        assert len(first["items"]) == 1 and first["next_offset"] == 1

        (handover,) = (await http.get("/api/v1/handovers")).json()["items"]
        assert handover["object"] == "red jar" and handover["handed_over"] is True
        assert handover["source"] == "speech" and handover["command_id"] == 77
        assert handover["position"] == [0.5, 0.1, 0.05]
        (tool,) = (await http.get("/api/v1/tools")).json()["items"]
        assert tool["tool"] == "spoon" and tool["action"] == "put_away"

        meal = (await http.get(f"/api/v1/meals/{meal_id}")).json()
        assert [s["ml"] for s in meal["sips"]] == [12.0, 9.5]  # in the order they happened
        assert [h["object"] for h in meal["handovers"]] == ["red jar"] and len(meal["tools"]) == 1

        generic = (await http.get("/api/v1/results/handover")).json()["items"]
        assert generic == [handover]
        assert (await http.get("/api/v1/results/never_seen")).json()["items"] == []
        bad = await http.get("/api/v1/results/DROP TABLE")
        assert bad.status_code == 422
        assert (await http.get("/api/v1/sips", params={"limit": 0})).status_code == 422


async def test_flow_status_passes_through_and_a_missing_flow_is_null(served: Served) -> None:  # noqa: F811
    controller = served.daemon.controller
    async with served.client() as http:
        idle = (await http.get("/api/v1/status")).json()
        assert idle["drink"] is None and idle["give"] is None and idle["objects"] is None
        controller.flow_status = {
            "flow": "drink",
            "drink": {"sub_task": "tilt", "tilt_deg": 20.0, "tilt_max_deg": 45.0, "sips": [], "cup": {}},
            "objects": [{"name": "red jar", "bbox_px": [10, 20, 30, 40], "side": "left"}],
        }
        status = (await http.get("/api/v1/status")).json()
    assert status["flow"] == "drink" and status["drink"]["tilt_deg"] == 20.0
    assert status["objects"][0]["bbox_px"] == [10, 20, 30, 40]


async def test_workspace_camera_is_served(served_factory: Any) -> None:  # noqa: F811
    app = await served_factory()
    async with app.client() as http:
        assert (await http.get("/api/v1/cameras/workspace/latest.jpg")).status_code == 404
        camera = FakeCamera("workspace")
        app.daemon.driver.cameras = {**app.daemon.driver.cameras, "workspace": camera}
        assert (await http.get("/api/v1/cameras/workspace/latest.jpg")).status_code == 503
        camera.produce(1.0)
        shot = await http.get("/api/v1/cameras/workspace/latest.jpg", params={"overlay": "true"})
        assert shot.status_code == 200 and shot.headers["content-type"] == "image/jpeg"
        assert (await http.get("/api/v1/cameras/elsewhere/latest.jpg")).status_code == 422


async def test_camera_calibration_says_honestly_it_is_not_available(served_factory: Any) -> None:  # noqa: F811
    app = await served_factory(viewer_tokens=["view"], operator_tokens=["op"])
    async with app.client("op") as op, app.client("view") as viewer:
        answer = await op.post("/api/v1/calibration/camera", headers=JSON)
        assert answer.status_code == 503 and answer.json()["code"] == "not_available"
        assert (await viewer.post("/api/v1/calibration/camera", headers=JSON)).status_code == 403
