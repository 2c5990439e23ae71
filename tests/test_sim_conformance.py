"""The driver conformance suite, run on the real PyBullet sim (DIRECT mode)."""

from __future__ import annotations

from collections.abc import AsyncIterator

import numpy as np
import pytest

from feedd.drivers import conformance
from feedd.drivers.protocol import Driver, DriverOptions, GripperState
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


async def test_the_suite_catches_a_gripper_that_lets_go_while_halted(driver: Driver) -> None:
    """A gripper that opens although the arm is halted (dropping the spoon) is caught."""

    class ArmThatIgnoresHalt:
        def __getattr__(self, name: str) -> object:
            return getattr(driver.arm, name)

        async def release(self, width: float = 0.08) -> GripperState:
            was_halted = driver.arm.halted
            if was_halted:
                await driver.arm.enable()  # the bug: it moves the fingers anyway
            state = await driver.arm.release(width)
            if was_halted:
                driver.arm.halt()
            return state

    broken = Driver(name="broken", arm=ArmThatIgnoresHalt(), cameras={}, clock=driver.clock)  # type: ignore[arg-type]
    await driver.arm.enable()
    with pytest.raises(AssertionError, match="release\\(\\) while halted reported empty"):
        await conformance.check_gripper(broken)
