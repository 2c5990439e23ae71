"""Property-based run of schemathesis against the app's own OpenAPI schema, on a real daemon served on
a loopback port: no 500, no undocumented status, no response that breaks its schema."""

from __future__ import annotations

import asyncio
import shutil
import sys
from collections.abc import AsyncIterator
from pathlib import Path

import pytest
import pytest_asyncio

from api.app import create_app
from api.server import ApiServer
from feedd.config import load_config, parse_config
from feedd.daemon import Daemon

pytestmark = [pytest.mark.sim, pytest.mark.asyncio(loop_scope="module")]

CHECKS = "not_a_server_error,status_code_conformance,content_type_conformance,response_schema_conformance"
RUN_WAIT_S = 600.0


@pytest_asyncio.fixture(scope="module", loop_scope="module")
async def served(tmp_path_factory: pytest.TempPathFactory) -> AsyncIterator[ApiServer]:
    data_dir = tmp_path_factory.mktemp("schema-data")
    data = load_config(environ={}).model_dump(mode="json")
    data["driver"]["realtime"] = False
    # The scoop replayed at full speed and a lenient spoon check: a bite in seconds, not minutes.
    data["meal"].update(spoon_threshold=0.99, scoop_speed_factor=1.0, speed_far_mps=0.25, speed_near_mps=0.15)
    data["store"]["data_dir"] = str(data_dir)
    daemon = Daemon(parse_config(data, origin="test"), data_dir=data_dir)
    await daemon.start()
    await _one_workspace_frame(daemon)
    server = ApiServer(create_app(daemon), "127.0.0.1", 0)
    await server.start()
    try:
        yield server
    finally:
        await server.stop()
        await daemon.stop()


async def _one_workspace_frame(daemon: Daemon) -> None:
    """The workspace camera renders only while a flow looks at the table, and answers 503 no_frame
    before its first frame (documented, tested in test_api_flows): give it one, as a look would."""
    camera = daemon.driver.cameras.get("workspace")
    if camera is None:
        return
    camera.set_rate(5.0)
    try:
        for _ in range(400):  # a safety net of 20 s wall, not a timing assertion
            if camera.latest() is not None:
                break
            await asyncio.sleep(0.05)
    finally:
        camera.set_rate(0.0)


async def test_schemathesis_finds_no_server_error_and_no_schema_break(
    served: ApiServer, tmp_path: Path
) -> None:
    st = shutil.which("st", path=str(Path(sys.executable).parent))
    if st is None:
        pytest.skip("schemathesis is not installed")
    argv = [
        st, "run", f"http://127.0.0.1:{served.port}/openapi.json",
        "--checks", CHECKS,
        "--phases", "examples,coverage,fuzzing",
        "--max-examples", "10",
        "--seed", "1",
        "--workers", "1",
        "--request-timeout", "30",
        # an endless MJPEG stream has no end for a checker to wait for; a WAV body it cannot generate
        # (the audio route's answers to bad bodies are tested in test_api_live); the camera calibration
        # answers 503 not_available until the daemon has the routine (test_api_flows checks that)
        "--exclude-path-regex", "/stream$|/speech/audio$|/calibration/camera$",
        "--no-color",
        "--report-dir", str(tmp_path),
    ]  # fmt: skip
    # in tmp_path: schemathesis keeps a crash cache in its working directory
    proc = await asyncio.create_subprocess_exec(
        *argv, cwd=tmp_path, stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.STDOUT
    )
    out, _ = await asyncio.wait_for(proc.communicate(), RUN_WAIT_S)
    text = out.decode(errors="replace")
    print(text[-3000:])
    assert proc.returncode == 0, text[-6000:]
