"""`feedd drivers` lists what is installed; `feedd check-driver NAME` runs the conformance suite."""

from __future__ import annotations

import pytest

from feedd.cli import main


def test_drivers_lists_the_installed_ones(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["drivers"]) == 0
    out = capsys.readouterr().out
    assert "pybullet" in out and "sim.driver:create_driver" in out


def test_check_driver_with_an_unknown_name_says_what_is_installed(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["check-driver", "no-such-robot"]) == 2
    err = capsys.readouterr().err
    assert "no-such-robot" in err and "pybullet" in err


@pytest.mark.sim
def test_check_driver_runs_every_check_against_the_sim(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["check-driver", "pybullet"]) == 0
    lines = capsys.readouterr().out.splitlines()
    names = [line.split()[0] for line in lines]
    assert "check_halt" in names and "check_gripper" in names and "check_watchdog" in names
    assert all(line.split()[-1] == "ok" for line in lines)
