"""The calibrations in their PyBullet scene against its ground truth, and `feedd calibrate` storing
them in the setup's file that the composite driver reads.

Seeds 200-201 are neither the ones the scene was designed on (0-4) nor the bench's (100-119). The
bounds are a few times the bench's worst figures: a calibration this far off would put the spoon a
centimetre from where the camera saw the mouth.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from feedd.cli import main
from feedd.config import parse_config
from feedd.errors import ConfigError
from feedd.vision.calibration import Mount, extrinsics_from_dict

pytestmark = pytest.mark.sim


@pytest.mark.parametrize("seed", [200, 201])
def test_the_ball_calibration_finds_the_scene_camera(seed: int) -> None:
    from sim.calibration_scene import run_ball

    run = run_ball(seed, poses=8)
    assert run.truth_error is not None
    assert run.truth_error.translation_m < 0.003 and run.truth_error.rotation_deg < 0.5
    assert run.extrinsics.mount is Mount.TABLE and run.extrinsics.poses >= 6
    assert run.extrinsics.rms_m < 0.002


def test_the_hand_eye_calibration_finds_the_wrist_camera() -> None:
    from sim.calibration_scene import run_hand_eye

    run = run_hand_eye(200, poses=8)
    assert run.truth_error is not None
    assert run.truth_error.translation_m < 0.005 and run.truth_error.rotation_deg < 1.0
    assert run.extrinsics.mount is Mount.WRIST and run.camera == "spoon"


def test_three_points_find_the_scene_camera() -> None:
    from sim.calibration_scene import run_three_point

    run = run_three_point(201)
    assert run.truth_error is not None
    assert run.truth_error.translation_m < 0.005 and run.truth_error.rotation_deg < 1.0
    assert run.extrinsics.poses == 3


def test_feedd_calibrate_stores_each_camera_for_the_composite(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    setup = tmp_path / "setup.json"
    assert (
        main(
            [
                "calibrate",
                "ball",
                "--driver",
                "pybullet",
                "--poses",
                "6",
                "--seed",
                "202",
                "--out",
                str(setup),
            ]
        )
        == 0
    )
    printed = capsys.readouterr().out
    assert "against the simulator's truth:" in printed and " mm, " in printed and "degrees" in printed
    assert (
        main(
            [
                "calibrate",
                "hand-eye",
                "--driver",
                "pybullet",
                "--poses",
                "6",
                "--seed",
                "202",
                "--out",
                str(setup),
            ]
        )
        == 0
    )
    stored = extrinsics_from_dict(json.loads(setup.read_text()))
    assert stored["scene"].mount is Mount.TABLE and stored["spoon"].mount is Mount.WRIST
    assert np.allclose(stored["scene"].pose[3], [0, 0, 0, 1])

    # The composite's config check reads it: both mounts have their extrinsics.
    pytest.importorskip("feedd_realsense")
    settings = {
        "arm": "pybullet",
        "cameras": "realsense",
        "camera_settings": {"cameras": {"scene": {"serial": "1"}, "spoon": {"serial": "2"}}},
        "mounts": {"scene": "table", "spoon": "wrist"},
        "calibration": str(setup),
    }
    assert parse_config({"driver": {"name": "composite", "settings": settings}}).driver.name == "composite"
    with pytest.raises(ConfigError, match=r"mounts\.workspace: camera 'workspace' has no extrinsics"):
        parse_config(
            {"driver": {"name": "composite", "settings": {**settings, "mounts": {"workspace": "table"}}}}
        )


def test_feedd_calibrate_refuses_to_overwrite_what_is_not_a_calibration(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    precious = tmp_path / "notes.json"
    precious.write_text('{"shopping": ["rice"]}')
    assert main(["calibrate", "three-point", "--driver", "pybullet", "--out", str(precious)]) == 2
    assert "not a calibration file, not overwritten" in capsys.readouterr().err
    assert precious.read_text() == '{"shopping": ["rice"]}'
    # A robot's calibration needs its settings (a config) and the taught poses.
    assert main(["calibrate", "ball", "--driver", "franka"]) == 2
    assert "driver.settings.host: Field required" in capsys.readouterr().err
