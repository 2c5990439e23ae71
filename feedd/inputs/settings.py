"""Configuration of the input adapters: the ``[inputs]`` table of the daemon config.

Every duration is in seconds of the daemon's clock, every length in metres. Defaults are chosen for a
person using the robot alone: a false "go" moves an arm towards their face, so each guard errs towards
refusing and asking again rather than guessing.
"""

from __future__ import annotations

import ipaddress
import math
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, SecretStr, field_validator, model_validator

from feedd.commands import CommandKind
from feedd.config_problems import is_loopback_host, raise_problems

# allow_inf_nan=False: an infinite or NaN duration or bound disables the check it sets.
_STRICT = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False)
# Commands that no network input may carry: reset clears a latched e-stop, so it is a caregiver's act
# at the dashboard or API, never one datagram or marker (estop stays allowed: stopping is always safe).
NETWORK_FORBIDDEN_COMMANDS = frozenset({CommandKind.RESET})


def _network_command_problems(kinds: list[tuple[str, str]]) -> list[tuple[str, str]]:
    return [
        (path, f"{kind!r} may not come from a network input: only a caregiver clears an e-stop")
        for path, kind in kinds
        if kind in NETWORK_FORBIDDEN_COMMANDS
    ]


SwitchRole = Literal["main", "choose", "deliver"]


def _default_switch_keys() -> dict[str, SwitchRole]:
    return {"KEY_SPACE": "main", "KEY_ENTER": "deliver", "KEY_1": "choose"}


class GoGuardConfig(BaseModel):
    """feedd's own guard against false positive go signals from a decoder (EEG, LSL)."""

    model_config = _STRICT

    refractory_s: float = Field(
        default=3.0,
        ge=0.0,
        le=60.0,
        description=(
            "s. A go arriving this soon after an accepted go is refused. 3 s is the time the EEG decoder "
            "of the drinking paper integrates before it sends a bit, so a second bit sooner than that is "
            "a stuck or repeating decoder (or a duplicated datagram), not a second intention."
        ),
    )
    confirm_count: int = Field(
        default=1,
        ge=1,
        le=20,
        description=(
            "packets. A go counts only when this many go packets arrive within confirm_window_s. "
            "1 (off) because the paper's decoder already demands 3 s of consistent decoding; raise it "
            "for a decoder that streams a go per classifier window."
        ),
    )
    confirm_window_s: float = Field(
        default=1.0,
        gt=0.0,
        le=30.0,
        description="s. The window in which confirm_count go packets must arrive; 1 s suits a decoder "
        "that sends a few packets a second while it detects the imagined movement.",
    )


class UdpGoBitConfig(BaseModel):
    """The EEG go-bit over UDP (drinking paper, section VI)."""

    model_config = _STRICT

    enabled: bool = Field(default=True, description="Listen for go-bits; on loopback only by default.")
    bind_address: str = Field(
        default="127.0.0.1",
        description="IP address to bind. Loopback by default: a decoder on another machine is an explicit "
        "choice of the caregiver (bind 0.0.0.0 and add its address to allowed_sources).",
    )
    port: int = Field(
        default=9750,
        ge=0,
        le=65535,
        description="UDP port. 9750 is unassigned; 0 picks a free port (tests).",
    )
    allowed_sources: list[str] = Field(
        default_factory=lambda: ["127.0.0.1", "::1"],
        description="Source addresses or networks (CIDR) whose packets are read; every other packet is "
        "refused as source_not_allowed. Loopback by default, matching bind_address.",
    )
    max_packet_bytes: int = Field(
        default=256,
        ge=1,
        le=65507,
        description="bytes. Larger datagrams are refused unread; the largest valid packet (signed JSON) is "
        "about 120 bytes.",
    )
    shared_key: SecretStr | None = Field(
        default=None,
        description="When set, only signed JSON packets are accepted: mac = hex HMAC-SHA256(key, "
        "'<cmd>|<seq>'), seq strictly increasing (replays refused). Needed whenever the decoder talks "
        "over a network others can send to (the paper used a campus wireless network).",
    )
    commands: list[str] = Field(
        default_factory=lambda: ["go", "cancel", "pause", "resume", "skip"],
        description="Command kinds a packet may carry. reset is refused (one datagram must not clear an "
        "e-stop); estop may be added (stopping is always safe), off by default as a spoofed stop still "
        "interrupts the meal.",
    )
    guard: GoGuardConfig = Field(
        default_factory=GoGuardConfig, description="Refractory time and k-of-n confirmation of go."
    )
    queue_size: int = Field(
        default=8,
        ge=1,
        le=1024,
        description="commands. Commands waiting for the router; more are refused as busy so that a flood "
        "of valid packets cannot build a backlog of stale commands.",
    )
    event_interval_s: float = Field(
        default=1.0,
        ge=0.0,
        description="s. At most one refused-packet event and log line per reason in this interval (the "
        "counts still count every packet), so a flood cannot flood the bus or the log.",
    )
    receive_buffer_bytes: int = Field(
        default=4 * 1024 * 1024,
        ge=4096,
        le=256 * 1024 * 1024,
        description="bytes. Kernel receive buffer asked for the socket, so a burst waits there instead of "
        "being dropped (a real go-bit among them). Linux grants at most net.core.rmem_max unless feedd "
        "may force it (root); health shows what was granted and the kernel's drop count.",
    )

    @field_validator("allowed_sources")
    @classmethod
    def _networks_parse(cls, value: list[str]) -> list[str]:
        for entry in value:
            ipaddress.ip_network(entry, strict=False)
        return value

    @field_validator("bind_address")
    @classmethod
    def _address_parses(cls, value: str) -> str:
        ipaddress.ip_address(value)
        return value

    @field_validator("commands")
    @classmethod
    def _commands_known(cls, value: list[str]) -> list[str]:
        for kind in value:
            CommandKind(kind)
        return value

    @field_validator("shared_key")
    @classmethod
    def _key_long_enough(cls, value: SecretStr | None) -> SecretStr | None:
        if value is not None and len(value.get_secret_value()) < 16:
            raise ValueError("shared_key must be at least 16 characters")
        return value

    @model_validator(mode="after")
    def _safe_exposure(self) -> UdpGoBitConfig:
        problems = _network_command_problems([(f"commands[{i}]", c) for i, c in enumerate(self.commands)])
        if self.enabled and self.shared_key is None and not is_loopback_host(self.bind_address):
            problems.append(
                (
                    "shared_key",
                    f"required when bind_address ({self.bind_address}) is off loopback: anyone on the "
                    "network could send go (the API refuses the same exposure without tokens)",
                )
            )
        raise_problems(problems)
        return self


class SpeechConfig(BaseModel):
    """Spoken commands: a transcript parser and offline recognition with pocketsphinx."""

    model_config = _STRICT

    enabled: bool = Field(default=True, description="Take transcripts (from the API or the recogniser).")
    audio_source: Literal["none", "microphone", "stdin"] = Field(
        default="none",
        description="Where live audio comes from: none (transcripts and WAV files only), microphone "
        "(needs sounddevice and PortAudio), stdin (raw 16 kHz mono 16-bit little-endian PCM).",
    )
    wake_word: str = Field(
        default="robot",
        description="Recognised speech counts only when it starts with this word ('robot go'); empty for "
        "none. Transcripts from the API are free text and need none. A grammar fits talk that is not "
        "meant for the robot into commands; a word people seldom say in passing makes that less likely. "
        "bench/bench_speech.py prints the figures with and without it.",
    )
    person_facing: list[float] = Field(
        default_factory=lambda: [-1.0, 0.0, 0.0],
        min_length=3,
        max_length=3,
        description="unit vector, robot base frame. The direction the person looks in; their right is "
        "person_facing × z. Left and right in a request are the person's own. Default: the person sits "
        "across the table from the robot base looking back at it (-x), so their right is +y.",
    )
    min_lateral_separation_m: float = Field(
        default=0.03,
        ge=0.0,
        description="m. Two matching objects closer than this along the person's left-right axis cannot "
        "be told apart by 'left'/'right'; the request is refused as ambiguous (about half a cup's width).",
    )
    max_unexplained_speech: float = Field(
        default=0.3,
        ge=0.0,
        le=1.0,
        description="fraction. A recognition is refused when more than this share of the speech frames "
        "fell outside the recognised words. A grammar forces every sound into some command; speech that "
        "the grammar cannot explain (e.g. 'hello there' decoded as 'go') leaves loud frames in silence. "
        "With espeak-ng voices, commands heard right left at most 0.19 unexplained; 'do not go' heard "
        "as 'go' left 0.48. Lower refuses more real commands, higher lets more talk through.",
    )
    max_utterance_s: float = Field(
        default=8.0,
        gt=0.0,
        le=60.0,
        description="s. Longer audio is refused without decoding: a command is a few seconds, and it "
        "bounds the time one utterance can hold the recogniser.",
    )
    max_wake_cost: float = Field(
        default=2.5,
        ge=0.0,
        description="per-frame acoustic cost of the wake word above a free phone loop on the same frames. "
        "Above it, the wake word was not said (talk forced into 'robot'). Fitted on the fit voices only by "
        "bench/bench_speech.py --fit; lower refuses more real commands, higher lets more talk through.",
    )
    max_word_cost: float = Field(
        default=5.0,
        ge=0.0,
        description="per-frame cost (as max_wake_cost) of the worst recognised word. Above it the "
        "recognition is refused as unsure. Fitted by bench/bench_speech.py --fit.",
    )
    max_mean_cost: float = Field(
        default=2.5,
        ge=0.0,
        description="per-frame cost (as max_wake_cost) of the words after the wake word, averaged over "
        "their frames. Talk forced into a command has several poor words, a command heard right one at "
        "most. Fitted by bench/bench_speech.py --fit.",
    )
    stop_margin: float = Field(
        default=0.0,
        ge=0.0,
        description="per-frame cost. A motion command heard is decoded again against only the stop words; "
        "if that reading costs less than this much more, the recogniser hesitated and the stop wins.",
    )
    motion_margin: float = Field(
        default=1.0,
        ge=0.0,
        description="per-frame cost. A motion command whose stop reading costs less than this much more "
        "(but not so little that the stop wins) is refused as unsure: it moves only when it clearly beats "
        "every stop word. Fitted by bench/bench_speech.py --fit.",
    )
    no_margin: float = Field(
        default=0.1,
        ge=0.0,
        description="per-frame cost. As motion_margin, for a reading of the audio as 'no' ('robot no' "
        "sounds like 'robot go'). Fitted by bench/bench_speech.py --fit.",
    )
    max_unexplained_phones: float = Field(
        default=0.2,
        ge=0.0,
        le=1.0,
        description="fraction. As max_unexplained_speech, with speech found by the phone loop (any frame "
        "it does not hear as silence) in place of loudness, which finds no speech in babble noise.",
    )
    noisy_below_db: float = Field(
        default=30.0,
        ge=0.0,
        le=99.0,
        description="dB. Audio whose loud frames are less than this above its quiet ones (95th minus 10th "
        "percentile of frame energy) is noisy, and the noisy_* gates apply in place of the others when "
        "stricter: noise gives the grammar sound to fit words into. Fitted by bench/bench_speech.py --fit.",
    )
    noisy_max_mean_cost: float = Field(
        default=2.5, ge=0.0, description="max_mean_cost in noisy audio (noisy_below_db)."
    )
    noisy_max_word_cost: float = Field(
        default=3.0, ge=0.0, description="max_word_cost in noisy audio (noisy_below_db)."
    )
    noisy_motion_margin: float = Field(
        default=1.5, ge=0.0, description="motion_margin in noisy audio (noisy_below_db)."
    )
    bare_stop_max_mean_cost: float = Field(
        default=2.0,
        ge=0.0,
        description="per-frame cost (as max_mean_cost). A stop said without the wake word ('stop', 'hold "
        "on') is taken when its words cost at most this on average (and pass the other gates): someone "
        "alarmed does not say 'robot' first. Talk forced into a stop costs more. 0: a stop needs the "
        "wake word too. Fitted by bench/bench_speech.py --fit.",
    )
    wake_kws_threshold: float = Field(
        default=0.0,
        ge=0.0,
        lt=1.0,
        description="pocketsphinx keyword spotting for the wake word: above 0, the first "
        "1.2 s of speech is also searched for the wake word alone at this detection threshold (1e-30: "
        "looser, 1e-10: stricter), and a command needs it found there besides passing max_wake_cost. "
        "0: off. Fitted by bench/bench_speech.py --fit (docs/inputs.md gives the measurement).",
    )
    min_word_prob: float = Field(
        default=0.0,
        ge=0.0,
        le=1.0,
        description="the decoder's own per-word probability (pocketsphinx segment prob) that every "
        "word carrying the command must reach, besides the costs; 0: off. Fitted by "
        "bench/bench_speech.py --fit.",
    )
    confirm_motion: bool = Field(
        default=True,
        description="A spoken command that starts a motion (go, feed, give, drink, open, resume) is read "
        "back and taken only after a 'yes' (spoken, within confirm_window_s) or a confirm from the "
        "dashboard. Off only where a caregiver watches and the wrong motion is harmless (docs/inputs.md).",
    )
    confirm_window_s: float = Field(
        default=6.0,
        gt=0.0,
        le=60.0,
        description="s. How long a read-back waits for its yes; then it is dropped and nothing moves.",
    )
    read_back_voice: str = Field(
        default="",
        max_length=64,
        pattern=r"^[A-Za-z0-9_+-]*$",
        description="espeak-ng voice (e.g. 'en-us') that speaks the read-back on the speaker; empty: "
        "shown on the dashboard only. Needs espeak-ng.",
    )
    history: int = Field(
        default=20, ge=1, le=500, description="How many recognition results the status keeps."
    )

    @field_validator("person_facing")
    @classmethod
    def _horizontal_direction(cls, value: list[float]) -> list[float]:
        horizontal = math.hypot(value[0], value[1])
        if horizontal < 1e-6:
            raise ValueError("person_facing must have a horizontal component (it defines left and right)")
        return [value[0] / horizontal, value[1] / horizontal, 0.0]


class SwitchConfig(BaseModel):
    """Assistive switches: single (short = go, long = cancel), two (choose / deliver) or auto-scan."""

    model_config = _STRICT

    enabled: bool = Field(default=True, description="Take switch presses (dashboard, API, evdev).")
    mode: Literal["single", "two", "scan"] = Field(
        default="single",
        description="single: one switch, short press = go, long press = cancel. two: 'choose' cycles the "
        "choices, 'deliver' = go (as on Obi). scan: the choices are highlighted in turn, a press picks "
        "the highlighted one. In every mode a press while the robot moves = pause.",
    )
    debounce_s: float = Field(
        default=0.05,
        ge=0.0,
        le=1.0,
        description="s. Presses shorter than this are contact bounce or tremor and are ignored; mechanical "
        "switches bounce for 5-20 ms.",
    )
    short_press_max_s: float = Field(
        default=1.0,
        gt=0.0,
        description="s. A press released within this time is a short press (go / choose / pick).",
    )
    long_press_s: float = Field(
        default=2.0,
        gt=0.0,
        description="s. A press held at least this long is a long press (cancel). Presses between "
        "short_press_max_s and this are ignored as ambiguous rather than guessed.",
    )
    scan_interval_s: float = Field(
        default=1.5,
        gt=0.1,
        le=30.0,
        description="s. How long each choice stays highlighted in scan mode; 1-3 s is the usual range "
        "for single-switch scanning.",
    )
    evdev_device: str | None = Field(
        default=None,
        description="Path of a Linux input device (e.g. /dev/input/by-id/...-event-kbd); a USB switch "
        "interface usually appears as a keyboard. Needs the optional evdev package.",
    )
    evdev_keys: dict[str, SwitchRole] = Field(
        default_factory=_default_switch_keys,
        description="Key name → switch role. Common switch interfaces send space/enter or 1/2.",
    )

    @model_validator(mode="after")
    def _durations_ordered(self) -> SwitchConfig:
        if not self.debounce_s < self.short_press_max_s <= self.long_press_s:
            raise ValueError("need debounce_s < short_press_max_s <= long_press_s")
        return self


class LslConfig(BaseModel):
    """Lab Streaming Layer marker inlet."""

    model_config = _STRICT

    enabled: bool = Field(
        default=False,
        description="Off by default: LSL discovers streams by multicast on the local network.",
    )
    stream_name: str = Field(default="feedd_markers", min_length=1, description="Name of the marker stream.")
    markers: dict[str, str] = Field(
        default_factory=lambda: {"go": "go", "cancel": "cancel", "pause": "pause"},
        description="Marker string → command kind. Any other marker is refused as unknown_marker.",
    )
    guard: GoGuardConfig = Field(
        default_factory=GoGuardConfig, description="Refractory time and k-of-n confirmation of go."
    )
    resolve_timeout_s: float = Field(
        default=1.0,
        gt=0.0,
        le=30.0,
        description="s (wall time). Each look-up of the stream waits this long before trying again, which "
        "also bounds how long stop() waits.",
    )
    queue_size: int = Field(default=8, ge=1, le=1024, description="commands waiting for the router.")

    @field_validator("markers")
    @classmethod
    def _kinds_known(cls, value: dict[str, str]) -> dict[str, str]:
        for kind in value.values():
            CommandKind(kind)
        raise_problems(_network_command_problems([(marker, kind) for marker, kind in value.items()]))
        return value


class MouthOpenConfig(BaseModel):
    """The mouth held open as a go at the mouth (feedd/inputs/mouth_open.py), for a person with no other
    input: while the spoon waits at the mouth, lips held open for ``hold_s`` are a go there (the spoon
    tilts in when ``meal.spoon_tilt`` is on_go, else it leaves). Needs the optional extra
    ``pip install 'feedd[lips]'`` (dlib's lip landmarks; its model is licensed for non-commercial use)."""

    model_config = _STRICT

    enabled: bool = Field(
        default=False,
        description="Off by default: speaking or yawning at the mouth must not become a go for someone "
        "who did not choose this input.",
    )
    open_ratio: float = Field(
        default=0.27,
        gt=0.0,
        lt=2.0,
        description="The lips' opening (inner-lip gap over the inner mouth width) at or above which the "
        "mouth is open. Chosen on the sim's rendered face (closed about 0.19, open 0.37: "
        "bench/bench_lips.py --separation); check it on the person's face from the dashboard's readings.",
    )
    close_ratio: float = Field(
        default=0.23,
        gt=0.0,
        lt=2.0,
        description="Below this the mouth is closed again; between the two it stays as it was, so a "
        "wobbling reading does not open and close it frame by frame.",
    )
    hold_s: float = Field(
        default=1.0,
        gt=0.0,
        le=30.0,
        description="s the mouth must stay open, with the spoon at the mouth, before it counts as a go "
        "(the sixth open frame of the 5 Hz scene camera); a lost face or a closed frame starts it over.",
    )
    refractory_s: float = Field(
        default=2.0,
        ge=0.0,
        le=300.0,
        description="s after a go in which no other counts; the mouth must also close before the next.",
    )
    max_gap_s: float = Field(
        default=0.5,
        gt=0.0,
        le=10.0,
        description="s between two scene frames beyond which the hold starts over (frames missed or a "
        "camera stalled: the mouth is not known to have stayed open between them).",
    )

    @model_validator(mode="after")
    def _close_below_open(self) -> MouthOpenConfig:
        if not self.close_ratio < self.open_ratio:
            raise ValueError("close_ratio must be below open_ratio (the band between them is the hysteresis)")
        return self


class InputsConfig(BaseModel):
    """The ``[inputs]`` table."""

    model_config = _STRICT

    udp: UdpGoBitConfig = Field(default_factory=UdpGoBitConfig, description="EEG go-bit over UDP.")
    speech: SpeechConfig = Field(default_factory=SpeechConfig, description="Spoken commands.")
    switch: SwitchConfig = Field(default_factory=SwitchConfig, description="Assistive switches.")
    lsl: LslConfig = Field(default_factory=LslConfig, description="Lab Streaming Layer markers.")
    mouth_open: MouthOpenConfig = Field(
        default_factory=MouthOpenConfig, description="The mouth held open as a go at the mouth (lips)."
    )
