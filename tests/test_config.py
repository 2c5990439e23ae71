"""Config: strict, commented defaults, FEEDD_* overrides, and `feedd check-config`."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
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


# -- refused as an attacker (or a tired caregiver) would write them ----------------------------------


@pytest.mark.parametrize(
    ("toml", "key", "why"),
    [
        ("[safety]\nworkspace_max = [0.95, 0.60, inf]\n", "safety.workspace_max[2]", "finite"),
        ("[safety]\nworkspace_min = [-inf, -0.6, 0.005]\n", "safety.workspace_min[0]", "finite"),
        ("[safety]\nworkspace_min = [nan, -0.6, 0.005]\n", "safety.workspace_min[0]", "finite"),
        ("[poses]\ndelivery_fallback = [0.72, nan, 0.40]\n", "poses.delivery_fallback[1]", "finite"),
        ("[meal]\nauto_continue_s = nan\n", "meal.auto_continue_s", "finite"),
        ("[inputs.udp.guard]\nrefractory_s = nan\n", "inputs.udp.guard.refractory_s", "finite"),
        (
            "[safety]\nworkspace_min = [-0.1, -0.6, 0.9]\n",
            "safety.workspace_min[2]",
            "below workspace_max[2]",
        ),
        (
            "[safety]\nworkspace_min = [0.95, -0.6, 0.0]\n",
            "safety.workspace_min[0]",
            "below workspace_max[0]",
        ),
        ("[poses]\nhome_joints = [0.1, 0.2]\n", "poses.home_joints", "has 7 joints"),
        # the slowing band must start beyond the 5 cm where the speed is speed_near (else every motion fails)
        ("[meal]\nnear_face_m = 0.05\n", "meal.near_face_m", "greater than 0.05"),
        (
            "[poses]\ndelivery_fallback = [1.20, 0.10, 0.40]\n",
            "poses.delivery_fallback",
            "outside the workspace",
        ),
        # Behind the face: the person looks along -x, so a mouth taught beside the robot base makes the
        # spoon come at it from behind the head.
        ("[poses]\ndelivery_fallback = [-0.05, 0.50, 0.40]\n", "poses.delivery_fallback", "behind the face"),
        ("[poses]\ndelivery_fallback = [0.30, 0.55, 0.40]\n", "poses.delivery_fallback", "beside the face"),
        # The mouth is in the box but the stand-off pose toward the robot is in the base keep-away.
        ("[poses]\ndelivery_fallback = [0.30, 0.0, 0.40]\n", "poses.delivery_fallback", "base_keep_away_m"),
        ("[poses]\nabove_bowl = [0.45, -0.20, 1.50]\n", "poses.above_bowl", "outside the workspace"),
        ("[poses]\nabove_bowl_quaternion = [0.0, 0.0, 0.0, 2.0]\n", "poses.above_bowl_quaternion", "unit"),
        ("[poses]\nscoop_rectangle_m = [0.06, -0.03]\n", "poses.scoop_rectangle_m[1]", "positive"),
        ("[driver.settings]\nhead_motoin = 'still'\n", "driver.settings.head_motoin", "unknown key"),
        ("[driver.settings]\nbite_reach = inf\n", "driver.settings.bite_reach", "finite"),
        ("[driver.settings.scene_camera]\nwidth = '320'\n", "driver.settings.scene_camera.width", "integer"),
        ("[driver]\nname = 'kinova'\n", "driver.name", "no driver called 'kinova'"),
        ("[api]\nhost = '0.0.0.0'\noperator_tokens = ['x']\n", "api.operator_tokens[0]", "at least 16"),
        (
            "[api]\nhost = 'robot.local'\nviewer_tokens = ['0123456789abcdef', 'short']\n",
            "api.viewer_tokens[1]",
            "16",
        ),
        (
            "[inputs.udp]\ncommands = ['go', 'cancel', 'reset', 'estop']\n",
            "inputs.udp.commands[2]",
            "'reset' may not come from a network input",
        ),
        ("[inputs.lsl]\nmarkers = { go = 'go', clear = 'reset' }\n", "inputs.lsl.markers.clear", "'reset'"),
        (
            "[inputs.udp]\nbind_address = '0.0.0.0'\nallowed_sources = ['0.0.0.0/0']\n",
            "inputs.udp.shared_key",
            "required when bind_address (0.0.0.0) is off loopback",
        ),
        ("[inputs.udp]\nbind_address = '::'\n", "inputs.udp.shared_key", "off loopback"),
    ],
)
def test_unsafe_configs_are_refused_naming_the_key(tmp_path: Path, toml: str, key: str, why: str) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text(toml)
    with pytest.raises(ConfigError) as err:
        load_config(bad, environ={})
    lines = [line.strip() for line in err.value.message.splitlines()[1:]]
    assert any(line.startswith(f"{key}: ") and why in line for line in lines), err.value.message


def test_what_stays_allowed(tmp_path: Path) -> None:
    """estop from a network input is allowed (stopping is always safe); short tokens on loopback too."""
    ok = tmp_path / "ok.toml"
    ok.write_text(
        "[api]\nhost = '127.0.0.1'\noperator_tokens = ['op']\n"
        "[inputs.udp]\ncommands = ['go', 'estop']\nbind_address = '0.0.0.0'\n"
        "allowed_sources = ['192.168.1.20']\nshared_key = 'a key of the decoder'\n"
        "[inputs.lsl]\nmarkers = { stop = 'estop' }\n"
    )
    config = load_config(ok, environ={})
    assert config.inputs.udp.commands == ["go", "estop"]
    assert config.inputs.udp.shared_key is not None


def test_every_error_is_reported_at_once_with_the_override_that_caused_it(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("[poses]\nhome_joints = [0.0]\n[driver.settings]\nfood = 'soup'\n")
    with pytest.raises(ConfigError) as err:
        load_config(bad, environ={"FEEDD_SAFETY__WORKSPACE_MAX": "[0.95, 0.6, nan]"})
    message = err.value.message
    assert "poses.home_joints: 1 joint angles" in message
    assert "driver.settings.food" in message
    assert (
        "safety.workspace_max[2]: Input should be a finite number (from FEEDD_SAFETY__WORKSPACE_MAX)"
        in message
    )


def test_the_cli_own_variables_are_not_config_keys() -> None:
    config = load_config(
        DEFAULT_CONFIG_PATH,
        environ={"FEEDD_LOG_LEVEL": "INFO", "FEEDD_CONFIG": str(DEFAULT_CONFIG_PATH), "FEEDD_SKIP_APT": "1"},
    )
    assert config == load_config(DEFAULT_CONFIG_PATH, environ={})
    with pytest.raises(ConfigError, match=r"log_levle: unknown key \(from FEEDD_LOG_LEVLE\)"):
        load_config(DEFAULT_CONFIG_PATH, environ={"FEEDD_LOG_LEVLE": "INFO"})


def test_command_line_overrides_go_through_the_same_validation(monkeypatch: pytest.MonkeyPatch) -> None:
    """The flags are raw overrides validated once: a shared key survives (a re-validated dump would be
    '**********'), and a bad flag is refused naming the key and the command line."""
    from feedd.cli import _config_from_args, build_parser

    key = "a shared key of 24 chars"
    monkeypatch.setenv("FEEDD_INPUTS__UDP__SHARED_KEY", f'"{key}"')
    monkeypatch.setenv("FEEDD_LOG_LEVEL", "INFO")
    args = build_parser().parse_args(["run", "--port", "8123", "--host", "127.0.0.1"])
    config = _config_from_args(args, {"api": {"port": args.port, "host": args.host}})
    assert config.api.port == 8123
    assert config.inputs.udp.shared_key is not None
    assert config.inputs.udp.shared_key.get_secret_value() == key
    with pytest.raises(ConfigError, match=r"api\.port: .*\(from the command line\)"):
        _config_from_args(args, {"api": {"port": 70000}})


CLI = [sys.executable, "-m", "feedd.cli"]


@pytest.mark.parametrize("kind", ["binary", "directory", "missing", "invalid_toml", "huge"])
def test_check_config_refuses_what_is_not_a_config_file_in_one_line(tmp_path: Path, kind: str) -> None:
    target = tmp_path / "config.toml"
    if kind == "binary":
        target.write_bytes(bytes(range(256)) * 4)
    elif kind == "directory":
        target.mkdir()
    elif kind == "invalid_toml":
        target.write_text("[safety\nworkspace_max = \n")
    elif kind == "huge":
        target.write_text("# " + "x" * (2 << 20) + "\n")
    done = subprocess.run([*CLI, "check-config", str(target)], capture_output=True, text=True, check=False)
    assert done.returncode == 2
    assert "Traceback" not in done.stderr
    assert len(done.stderr.strip().splitlines()) == 1, done.stderr
    assert str(target) in done.stderr


def test_check_config_names_the_key_and_exits_2(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("[inputs.udp]\ncommands = ['go', 'reset']\n[safety]\nworkspace_max = [0.95, 0.6, inf]\n")
    done = subprocess.run([*CLI, "check-config", str(bad)], capture_output=True, text=True, check=False)
    assert done.returncode == 2 and "Traceback" not in done.stderr
    assert "inputs.udp.commands[1]" in done.stderr
    assert "safety.workspace_max[2]" in done.stderr
    env = {**os.environ, "FEEDD_LOG_LEVEL": "INFO", "FEEDD_MEAL__AUTONOMY": '"auto"'}
    ok = subprocess.run(
        [*CLI, "check-config", "--env", str(DEFAULT_CONFIG_PATH)],
        capture_output=True,
        text=True,
        check=False,
        env=env,
    )
    assert ok.returncode == 0, ok.stderr
    assert "autonomy auto" in ok.stdout


@pytest.mark.sim
def test_feedd_run_with_a_port_flag_and_a_shared_key_starts(tmp_path: Path) -> None:
    """The reported failure: `feedd run --port` re-validated a masked key and exited."""
    env = {
        **os.environ,
        "FEEDD_INPUTS__UDP__SHARED_KEY": '"a key of twenty chars"',
        "FEEDD_INPUTS__UDP__PORT": "0",
        "FEEDD_DRIVER__REALTIME": "false",
        "FEEDD_LOG_LEVEL": "WARNING",
    }
    run = subprocess.Popen(
        [*CLI, "run", "--port", "0", "--data-dir", str(tmp_path)],
        env=env,
        stderr=subprocess.PIPE,
        text=True,
    )
    assert run.stderr is not None
    seen = []
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            line = run.stderr.readline()
            if not line:
                break
            seen.append(line)
            if "feedd API on http://127.0.0.1:" in line:
                break
        assert any("feedd API on" in line for line in seen), "".join(seen)
    finally:
        run.send_signal(signal.SIGINT)
        rest = run.communicate(timeout=60)[1]
    assert run.returncode == 0, "".join(seen) + rest
    assert "shared_key" not in "".join(seen) + rest
