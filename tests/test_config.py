"""Config: strict, commented defaults, FEEDD_* overrides, and `feedd check-config`."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from feedd.config import DEFAULT_CONFIG_PATH, Autonomy, Config, load_config
from feedd.errors import ConfigError


def test_default_file_loads_and_matches_model_defaults() -> None:
    """The commented file and the models say the same (an installed wheel has only the models)."""
    config = load_config(DEFAULT_CONFIG_PATH, environ={})
    defaults = Config()
    for section in ("control", "meal", "safety", "poses", "vision", "store", "api", "inputs"):
        assert getattr(config, section) == getattr(defaults, section), section
    assert config.meal.autonomy is Autonomy.BITE
    assert config.driver.name == "pybullet"


def test_unknown_key_is_refused_with_its_path(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("[meal]\nmax_rescoop = 2\n")
    with pytest.raises(ConfigError) as err:
        load_config(bad, environ={})
    assert "meal.max_rescoop: unknown key" in err.value.message


def test_wrong_type_and_out_of_bounds_are_refused(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text('[meal]\nmax_rescoops = "3"\ndistance_to_mouth_m = 0.5\n')
    with pytest.raises(ConfigError) as err:
        load_config(bad, environ={})
    assert "meal.max_rescoops" in err.value.message
    assert "meal.distance_to_mouth_m" in err.value.message


def test_near_speed_may_not_exceed_far_speed(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("[meal]\nspeed_near_mps = 0.12\nspeed_far_mps = 0.08\n")
    with pytest.raises(ConfigError, match="speed_near_mps"):
        load_config(bad, environ={})


def test_environment_overrides_nested_keys() -> None:
    config = load_config(
        DEFAULT_CONFIG_PATH,
        environ={
            "FEEDD_MEAL__AUTONOMY": "auto",
            "FEEDD_CONTROL__TICK_HZ": "120.0",
            "FEEDD_DRIVER__REALTIME": "false",
        },
    )
    assert config.meal.autonomy is Autonomy.AUTO
    assert config.control.tick_hz == 120.0
    assert config.driver.realtime is False


def test_bad_environment_override_names_the_key() -> None:
    with pytest.raises(ConfigError, match=r"meal\.autonomy"):
        load_config(DEFAULT_CONFIG_PATH, environ={"FEEDD_MEAL__AUTONOMY": "sometimes"})


def test_invalid_toml_is_refused(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("[meal\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(bad, environ={})


def test_check_config_command(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("[safety]\nbase_keep_away = 0.3\n")
    run = [sys.executable, "-m", "feedd.cli", "check-config"]
    ok = subprocess.run([*run, str(DEFAULT_CONFIG_PATH)], capture_output=True, text=True, check=False)
    assert ok.returncode == 0, ok.stderr
    refused = subprocess.run([*run, str(bad)], capture_output=True, text=True, check=False)
    assert refused.returncode == 2
    assert "safety.base_keep_away: unknown key" in refused.stderr
