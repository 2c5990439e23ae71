"""The cameras: the latest frame as JPEG and an MJPEG stream, with the perception drawn when asked."""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import AsyncIterator
from typing import Annotated, Literal

from fastapi import APIRouter, Query, Response
from fastapi.responses import StreamingResponse

from api.context import ApiContext, Context, Viewer
from api.errors import ApiError, error_responses
from api.frames import frame_jpeg
from feedd.drivers.protocol import Camera, Frame

router = APIRouter(tags=["cameras"], responses=error_responses(401, 403, 404, 422))

# scene: the person (mouth overlay); spoon: the spoon (mask and fill overlay); workspace: the table seen
# from above (the object table's boxes are drawn by the dashboard, from status "objects").
CameraName = Literal["scene", "spoon", "workspace"]
BOUNDARY = "feedd-frame"
# The stream polls for a new frame at most this often; the sim renders the scene at 5 Hz.
STREAM_POLL_S = 0.05
Overlay = Annotated[
    bool, Query(description="Draw the mouth estimate (scene) or the spoon mask and fill (spoon).")
]


def _camera(ctx: ApiContext, name: str) -> Camera:
    camera = ctx.daemon.driver.cameras.get(name)
    if camera is None:
        raise ApiError("not_found", f"this robot has no {name} camera", status=404)
    return camera


async def _jpeg(ctx: ApiContext, name: str, frame: Frame, overlay: bool) -> bytes:
    inputs = ctx.daemon.controller.camera_overlays() if overlay else None
    return await asyncio.to_thread(frame_jpeg, name, frame, inputs)


@router.get(
    "/cameras/{name}/latest.jpg",
    response_class=Response,
    responses={
        200: {"content": {"image/jpeg": {}}, "description": "The newest frame"},
        **error_responses(503),
    },
    summary="The newest frame of a camera as JPEG",
)
async def latest_jpeg(name: CameraName, ctx: Context, _role: Viewer, overlay: Overlay = False) -> Response:
    frame = _camera(ctx, name).latest()
    if frame is None:
        raise ApiError("no_frame", f"the {name} camera has not produced a frame yet", status=503)
    body = await _jpeg(ctx, name, frame, overlay)
    headers = {"Cache-Control": "no-store", "X-Frame-Stamp": f"{frame.stamp:.3f}"}
    return Response(body, media_type="image/jpeg", headers=headers)


@router.get(
    "/cameras/{name}/stream",
    response_class=StreamingResponse,
    responses={
        200: {"content": {f"multipart/x-mixed-replace; boundary={BOUNDARY}": {}}, "description": "MJPEG"}
    },
    summary="MJPEG stream of a camera (for an <img> tag)",
)
async def stream(
    name: CameraName, ctx: Context, _role: Viewer, overlay: Overlay = False
) -> StreamingResponse:
    camera = _camera(ctx, name)
    return StreamingResponse(
        _mjpeg(ctx, name, camera, overlay),
        media_type=f"multipart/x-mixed-replace; boundary={BOUNDARY}",
        headers={"Cache-Control": "no-store"},
    )


async def _mjpeg(ctx: ApiContext, name: str, camera: Camera, overlay: bool) -> AsyncIterator[bytes]:
    """Each new frame once; ends when the API shuts down (so shutdown does not wait on a viewer).

    A part is sent with the boundary and the headers of the next part right after it: a browser
    shows a part only once the next one begins, and the spoon camera may send nothing new for long.
    """
    part_head = f"--{BOUNDARY}\r\nContent-Type: image/jpeg\r\n\r\n".encode()
    yield part_head
    last_key: tuple[int, float] | None = None
    while not ctx.stopping.is_set():
        frame = camera.latest()
        key = None if frame is None else (frame.sequence, frame.stamp)
        if frame is not None and key != last_key:
            last_key = key
            yield await _jpeg(ctx, name, frame, overlay) + b"\r\n" + part_head
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(ctx.stopping.wait(), STREAM_POLL_S)
