"""POST /calibration/camera: the workspace camera's three-point calibration to the robot base, run by
the daemon (it moves the arm), answered with its error. 503 not_available until the daemon has one."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter

from api.context import Context, Operator
from api.errors import ApiError, error_responses
from api.models import CalibrationOut
from feedd.errors import FeeddError

router = APIRouter(tags=["calibration"], responses=error_responses(401, 403))


@router.post(
    "/calibration/camera",
    response_model=CalibrationOut,
    responses=error_responses(409, 503),
    summary="Calibrate the workspace camera to the robot (three points)",
    description="Runs the camera-to-robot calibration by three points and answers with what it measured "
    "(residuals and, in the sim, the error against the truth). 503 not_available when this daemon has "
    "no calibration routine; 409 when the robot is busy.",
)
async def calibrate_camera(ctx: Context, _role: Operator) -> dict[str, Any]:
    try:
        return await ctx.daemon.calibrate_camera()
    except FeeddError as err:
        if err.code == "not_available":  # no such routine here (a refused command's 409 would mislead)
            raise ApiError(err.code, err.message, status=503) from None
        raise ApiError.from_feedd(err) from None
