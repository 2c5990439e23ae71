"""franky-sim in a subprocess on a loopback address of its own: the robot the plugin's tests drive."""

from __future__ import annotations

import random
import subprocess
import sys
import time
from collections.abc import AsyncIterator, Iterator
from pathlib import Path

import pytest
from feedd.drivers.protocol import Driver, DriverOptions

_SERVER = Path(__file__).with_name("franky_sim_server.py")


@pytest.fixture(scope="session")
def franky_sim_host() -> Iterator[str]:
    try:
        import franky  # noqa: F401
        import franky_sim  # noqa: F401
    except ImportError as err:
        pytest.skip(
            f"franky-control and franky-sim are needed (pip install -e 'plugins/feedd-franka[test]'): {err}"
        )
    # libfranka's ports are fixed (1337, 1338): a random 127.x.y.z keeps parallel runs apart.
    host = f"127.{random.randint(1, 254)}.{random.randint(1, 254)}.{random.randint(1, 254)}"
    process = subprocess.Popen(
        [sys.executable, str(_SERVER), host], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )
    assert process.stdout is not None
    deadline = time.monotonic() + 60
    line = ""
    while time.monotonic() < deadline:
        line = process.stdout.readline()
        if line.startswith("READY") or process.poll() is not None:
            break
    if not line.startswith("READY"):
        process.kill()
        pytest.skip(f"franky-sim did not start on {host}: {line or process.stdout.read()[-500:]}")
    try:
        yield host
    finally:
        process.terminate()
        try:
            process.wait(timeout=5)
        except subprocess.TimeoutExpired:
            process.kill()


@pytest.fixture
async def franka(franky_sim_host: str) -> AsyncIterator[Driver]:
    from feedd_franka.driver import create_driver

    driver = await create_driver(DriverOptions(settings={"host": franky_sim_host}))
    try:
        yield driver
    finally:
        driver.arm.halt()
        await driver.close()
