"""The active profile's settings, and named profiles (create, list, switch, delete), persisted."""

from __future__ import annotations

import asyncio
from typing import Annotated, Any

from fastapi import APIRouter, Body, Path, Response

from api.context import ApiContext, Context, Operator, Viewer
from api.errors import error_responses
from api.models import ProfileBody, ProfileOut, ProfilesOut, SettingsOut
from api.settings import CHANGE_SCHEMA
from feedd.store import Profile

router = APIRouter(tags=["settings"], responses=error_responses(401, 403, 422))

ProfileName = Annotated[
    str, Path(min_length=1, max_length=64, description="1 to 64 characters, no surrounding spaces.")
]


def _settings_out(ctx: ApiContext) -> dict[str, Any]:
    return {
        "profile": ctx.settings.active,
        "locked": bool(ctx.daemon.controller.moving),
        "settings": ctx.settings.current,
    }


def _profile_out(ctx: ApiContext, profile: Profile) -> ProfileOut:
    return ProfileOut(**profile.as_dict(), active=profile.name == ctx.settings.active)


@router.get("/settings", response_model=SettingsOut, summary="The settings in force and the active profile")
async def get_settings(ctx: Context, _role: Viewer) -> dict[str, Any]:
    return _settings_out(ctx)


@router.patch(
    "/settings",
    response_model=SettingsOut,
    responses=error_responses(409),
    summary="Change settings (only while the robot is not moving)",
    description="A partial object; each field has its unit and bounds in the schema. Saved to the active "
    "profile, if any. 409 robot_moving while the arm moves; 422 config_invalid names the field.",
    openapi_extra={
        "requestBody": {"required": True, "content": {"application/json": {"schema": CHANGE_SCHEMA}}}
    },
)
async def patch_settings(
    ctx: Context, _role: Operator, change: Annotated[dict[str, Any], Body()]
) -> dict[str, Any]:
    await ctx.settings.change(change)
    return _settings_out(ctx)


@router.get("/profiles", response_model=ProfilesOut, summary="Named profiles and which one is active")
async def list_profiles(ctx: Context, _role: Viewer) -> dict[str, Any]:
    profiles = await asyncio.to_thread(ctx.daemon.store.list_profiles)
    return {"active": ctx.settings.active, "items": [_profile_out(ctx, p) for p in profiles]}


@router.get(
    "/profiles/{name}", response_model=ProfileOut, responses=error_responses(404), summary="One profile"
)
async def get_profile(name: ProfileName, ctx: Context, _role: Viewer) -> ProfileOut:
    profile = await asyncio.to_thread(ctx.daemon.store.load_profile, name)
    return _profile_out(ctx, profile)


@router.put(
    "/profiles/{name}",
    response_model=ProfileOut,
    responses=error_responses(409),
    summary="Create or replace a profile",
    description="Stores the current settings with the given changes. Replacing the active profile applies "
    "it, so it is refused with 409 while the robot moves.",
)
async def put_profile(
    name: ProfileName, ctx: Context, _role: Operator, body: Annotated[ProfileBody | None, Body()] = None
) -> ProfileOut:
    profile = await ctx.settings.save_profile(name, body.settings if body is not None else None)
    return _profile_out(ctx, profile)


@router.post(
    "/profiles/{name}/activate",
    response_model=SettingsOut,
    responses=error_responses(404, 409),
    summary="Switch to a profile (only while the robot is not moving)",
)
async def activate_profile(name: ProfileName, ctx: Context, _role: Operator) -> dict[str, Any]:
    await ctx.settings.activate(name)
    return _settings_out(ctx)


@router.delete(
    "/profiles/{name}",
    status_code=204,
    response_class=Response,
    responses=error_responses(404),
    summary="Delete a profile (the settings in force stay)",
)
async def delete_profile(name: ProfileName, ctx: Context, _role: Operator) -> Response:
    await ctx.settings.delete(name)
    return Response(status_code=204)
