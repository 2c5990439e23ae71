"""The driver conformance suite, run on the real PyBullet sim (DIRECT mode)."""

from __future__ import annotations

from collections.abc import AsyncIterator

import numpy as np
import pytest

from feedd.drivers import conformance
from feedd.drivers.protocol import Driver, DriverOptions
from sim.driver import create_driver

pytestmark = pytest.mark.sim


@pytest.fixture
async def driver() -> AsyncIterator[Driver]:
    sim = await create_driver(DriverOptions(seed=1))
    try:
        yield sim
    finally:
        await sim.close()


async def test_sim_passes_the_conformance_suite(driver: Driver) -> None:
    passed = await conformance.run_conformance(driver)
    assert passed == [check.__name__ for check in conformance.CHECKS]


async def test_the_suite_catches_a_wrong_jacobian(driver: Driver) -> None:
    """The suite must be able to fail: a Jacobian with a flipped column is caught."""
    real = driver.arm.kinematics

    class FlippedColumn:
        dof = real.dof
        limits = real.limits

        def tool_pose(self, q: np.ndarray) -> np.ndarray:
            return real.tool_pose(q)

        def jacobian(self, q: np.ndarray) -> np.ndarray:
            jac = real.jacobian(q).copy()
            jac[:, 2] *= -1
            return jac

    class ArmWithBadModel:
        def __getattr__(self, name: str) -> object:
            return getattr(driver.arm, name)

        @property
        def kinematics(self) -> FlippedColumn:
            return FlippedColumn()

    broken = Driver(name="broken", arm=ArmWithBadModel(), cameras={}, clock=driver.clock)  # type: ignore[arg-type]
    with pytest.raises(AssertionError, match="jacobian disagrees"):
        await conformance.check_jacobian(broken)
