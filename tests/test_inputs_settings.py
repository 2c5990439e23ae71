"""The [inputs] config: strict, with every default valid and every bad value named."""

from __future__ import annotations

from typing import Any

import pytest
from pydantic import ValidationError

from feedd.commands import CommandKind
from feedd.inputs.go_guard import GoGuard, GoVerdict
from feedd.inputs.gobit_packet import GoBitDecoder, GoBitPacket, PacketRefusal, signed_packet
from feedd.inputs.settings import GoGuardConfig, InputsConfig


def test_defaults_are_valid_and_safe() -> None:
    config = InputsConfig()
    assert config.udp.bind_address == "127.0.0.1"
    assert config.udp.allowed_sources == ["127.0.0.1", "::1"]
    assert "estop" not in config.udp.commands
    assert config.lsl.enabled is False
    assert config.switch.debounce_s < config.switch.short_press_max_s <= config.switch.long_press_s
    assert InputsConfig.model_validate(config.model_dump()) == config
    for model in (config.udp, config.speech, config.switch, config.lsl, config.udp.guard):
        for name, field in type(model).model_fields.items():
            if name != "enabled" and field.annotation not in (dict, list):
                assert field.description, f"{type(model).__name__}.{name} has no description"


@pytest.mark.parametrize(
    ("raw", "where"),
    [
        ({"udp": {"prot": 9750}}, ("udp", "prot")),
        ({"udp": {"port": "9750"}}, ("udp", "port")),  # strict: a string is not a port
        ({"udp": {"port": 70000}}, ("udp", "port")),
        ({"udp": {"allowed_sources": ["10.0.0.300"]}}, ("udp", "allowed_sources")),
        ({"udp": {"bind_address": "localhost"}}, ("udp", "bind_address")),
        ({"udp": {"shared_key": "short"}}, ("udp", "shared_key")),
        ({"udp": {"commands": ["go", "fly"]}}, ("udp", "commands")),
        ({"udp": {"guard": {"refractory_s": -1}}}, ("udp", "guard", "refractory_s")),
        ({"switch": {"short_press_max_s": 3.0, "long_press_s": 2.0}}, ("switch",)),
        ({"switch": {"mode": "triple"}}, ("switch", "mode")),
        ({"switch": {"evdev_keys": {"KEY_A": "fire"}}}, ("switch", "evdev_keys", "KEY_A")),
        ({"speech": {"person_facing": [0.0, 0.0, 1.0]}}, ("speech", "person_facing")),
        ({"speech": {"person_facing": [1.0, 0.0]}}, ("speech", "person_facing")),
        ({"lsl": {"markers": {"go": "jump"}}}, ("lsl", "markers")),
        ({"lsl": {"markers": {"clear": "reset"}}}, ("lsl", "markers")),
        ({"udp": {"commands": ["go", "reset"]}}, ("udp",)),
        ({"udp": {"bind_address": "0.0.0.0"}}, ("udp",)),  # off loopback without a shared key
        ({"udp": {"guard": {"confirm_window_s": float("inf")}}}, ("udp", "guard", "confirm_window_s")),
        ({"udp": {"receive_buffer_bytes": 100}}, ("udp", "receive_buffer_bytes")),
        ({"switch": {"long_press_s": float("nan")}}, ("switch", "long_press_s")),
        ({"bluetooth": {}}, ("bluetooth",)),
    ],
)
def test_bad_values_are_refused_with_their_path(raw: dict[str, Any], where: tuple[str, ...]) -> None:
    with pytest.raises(ValidationError) as info:
        InputsConfig.model_validate(raw)
    locations = [tuple(str(p) for p in error["loc"]) for error in info.value.errors()]
    assert any(loc[: len(where)] == where for loc in locations), locations


def test_person_facing_is_made_a_horizontal_unit_vector() -> None:
    config = InputsConfig.model_validate({"speech": {"person_facing": [0.0, -2.0, 0.5]}})
    assert config.speech.person_facing == [0.0, -1.0, 0.0]


def test_the_shared_key_is_not_shown() -> None:
    config = InputsConfig.model_validate({"udp": {"shared_key": "0123456789abcdef-secret"}})
    assert "secret" not in repr(config) and "secret" not in str(config.model_dump())


# -- the go guard and the packet decoder, without sockets ---------------------------------------------


def test_the_guard_counts_k_of_n_then_holds_off_for_the_refractory_time() -> None:
    now = [0.0]
    guard = GoGuard(GoGuardConfig(refractory_s=2.0, confirm_count=2, confirm_window_s=0.5), lambda: now[0])
    verdicts = []
    for t in (0.0, 0.6, 0.8, 1.0, 2.7, 2.9, 3.0):
        now[0] = t
        verdicts.append(guard.offer_go())
    # 0.0 alone; 0.6 + 0.8 -> go; refractory until 2.8; 2.9 pending; 3.0 completes the pair.
    assert verdicts == [
        GoVerdict.PENDING,
        GoVerdict.PENDING,
        GoVerdict.GO,
        GoVerdict.REFRACTORY,
        GoVerdict.REFRACTORY,
        GoVerdict.PENDING,
        GoVerdict.GO,
    ]


def test_the_decoder_reads_every_accepted_form() -> None:
    decoder = GoBitDecoder(frozenset({CommandKind.GO, CommandKind.CANCEL}))
    assert decoder.decode(b"\x01") == GoBitPacket(CommandKind.GO, "bit")
    assert decoder.decode(b" Go \r\n") == GoBitPacket(CommandKind.GO, "ascii")
    assert decoder.decode(b"1") == GoBitPacket(CommandKind.GO, "ascii")
    assert decoder.decode(b'{"cmd": "cancel", "seq": 9}') == GoBitPacket(CommandKind.CANCEL, "json", 9)
    assert decoder.decode(b"pause") == PacketRefusal("unknown_command", "'pause'")
    assert isinstance(decoder.decode(b"[" * 200), PacketRefusal)


def test_signed_packets_check_the_mac_over_command_and_seq() -> None:
    key = b"0123456789abcdef"
    decoder = GoBitDecoder(frozenset({CommandKind.GO}), key)
    assert decoder.decode(signed_packet(key, "go", 5)) == GoBitPacket(CommandKind.GO, "json", 5)
    assert decoder.decode(signed_packet(key, "go", 5)) == PacketRefusal("replayed", "seq 5 <= 5")
    refusal = decoder.decode(signed_packet(b"another key 12345", "go", 6))
    assert isinstance(refusal, PacketRefusal) and refusal.reason == "bad_mac"
    assert decoder.last_seq == 5
    assert decoder.decode(signed_packet(key, "go", 6)).seq == 6  # type: ignore[union-attr]
