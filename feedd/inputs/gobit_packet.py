"""The go-bit wire format: what a UDP packet may say, and how a signed one is checked.

Accepted without a key:
  - the single byte 0x01 (go), as the drinking paper's decoder sends it;
  - ASCII ``go``, ``1`` or the name of another allowed command (``cancel``, ``pause``...), any case,
    surrounding whitespace ignored;
  - JSON ``{"cmd": "go", "seq": 12}`` (seq optional, a non-negative integer).
With a shared key only signed JSON is accepted: ``{"cmd": "go", "seq": 12, "mac": "<hex>"}`` where
mac = HMAC-SHA256(key, "go|12"), and seq must be larger than every seq accepted before (replays refused).

The mac is compared as bytes: JSON escapes can put any character in a string (``"\u00e9"``), and
hmac.compare_digest refuses a str with non-ASCII characters by raising, so such a mac is bad_mac here.
"""

from __future__ import annotations

import hashlib
import hmac
import json
from dataclasses import dataclass

from feedd.commands import CommandKind


@dataclass(frozen=True)
class GoBitPacket:
    kind: CommandKind
    form: str  # "bit" | "ascii" | "json"
    seq: int | None = None


@dataclass(frozen=True)
class PacketRefusal:
    reason: str  # stable code: malformed, unknown_command, unauthenticated, bad_mac, replayed
    detail: str


def sign(key: bytes, cmd: str, seq: int) -> str:
    """The mac of a signed packet (what a sender computes)."""
    return hmac.new(key, f"{cmd}|{seq}".encode(), hashlib.sha256).hexdigest()


def signed_packet(key: bytes, cmd: str, seq: int) -> bytes:
    return json.dumps({"cmd": cmd, "seq": seq, "mac": sign(key, cmd, seq)}).encode()


class GoBitDecoder:
    """Turns a payload into a packet or a refusal. Holds the replay floor of signed packets."""

    def __init__(self, allowed: frozenset[CommandKind], key: bytes | None = None) -> None:
        self._allowed = allowed
        self._key = key
        self.last_seq: int | None = None

    def decode(self, payload: bytes) -> GoBitPacket | PacketRefusal:
        if self._key is not None:
            return self._decode_signed(payload)
        if payload == b"\x01":
            return GoBitPacket(CommandKind.GO, "bit")
        text = _ascii(payload)
        if text is None:
            return PacketRefusal("malformed", f"not ASCII: {payload[:16]!r}")
        if text.startswith("{"):
            fields = _json_object(text)
            if isinstance(fields, PacketRefusal):
                return fields
            return self._from_fields(fields, signed=False)
        word = text.strip().lower()
        if word == "1":
            word = CommandKind.GO.value
        kind = self._kind(word)
        if kind is None:
            return PacketRefusal("unknown_command", f"{word[:32]!r}")
        return GoBitPacket(kind, "ascii")

    def _decode_signed(self, payload: bytes) -> GoBitPacket | PacketRefusal:
        text = _ascii(payload)
        if text is None or not text.startswith("{"):
            return PacketRefusal("unauthenticated", "a shared key is set: only signed JSON is accepted")
        fields = _json_object(text)
        if isinstance(fields, PacketRefusal):
            return fields
        packet = self._from_fields(fields, signed=True)
        if isinstance(packet, PacketRefusal):
            return packet
        assert self._key is not None and packet.seq is not None
        mac = fields.get("mac")
        if not isinstance(mac, str):
            return PacketRefusal("unauthenticated", "no mac")
        try:
            mac_bytes = mac.lower().encode("ascii")
        except UnicodeEncodeError:
            return PacketRefusal("bad_mac", f"seq {packet.seq}: mac is not ASCII hex")
        expected = sign(self._key, str(fields["cmd"]), packet.seq).encode("ascii")
        if not hmac.compare_digest(mac_bytes, expected):
            return PacketRefusal("bad_mac", f"seq {packet.seq}")
        # Checked after the mac so that a forged packet cannot raise the floor and lock the sender out.
        if self.last_seq is not None and packet.seq <= self.last_seq:
            return PacketRefusal("replayed", f"seq {packet.seq} <= {self.last_seq}")
        self.last_seq = packet.seq
        return packet

    def _from_fields(self, fields: dict[str, object], *, signed: bool) -> GoBitPacket | PacketRefusal:
        cmd = fields.get("cmd")
        if not isinstance(cmd, str):
            return PacketRefusal("malformed", "cmd missing or not a string")
        seq = fields.get("seq")
        if seq is not None and (isinstance(seq, bool) or not isinstance(seq, int) or seq < 0):
            return PacketRefusal("malformed", "seq is not a non-negative integer")
        if signed and seq is None:
            return PacketRefusal("unauthenticated", "signed packets need seq")
        kind = self._kind(cmd.lower())
        if kind is None:
            return PacketRefusal("unknown_command", f"{cmd[:32]!r}")
        return GoBitPacket(kind, "json", seq)

    def _kind(self, word: str) -> CommandKind | None:
        try:
            kind = CommandKind(word)
        except ValueError:
            return None
        return kind if kind in self._allowed else None


def _ascii(payload: bytes) -> str | None:
    try:
        text = payload.decode("ascii")
    except UnicodeDecodeError:
        return None
    if any(not (c.isprintable() or c.isspace()) for c in text):
        return None
    return text.strip()


def _json_object(text: str) -> dict[str, object] | PacketRefusal:
    try:
        fields = json.loads(text)
    except json.JSONDecodeError as exc:
        return PacketRefusal("malformed", f"bad JSON: {exc.msg}")
    except RecursionError:
        return PacketRefusal("malformed", "JSON nested too deeply")
    except ValueError as exc:  # e.g. an integer of more digits than Python converts
        return PacketRefusal("malformed", f"bad JSON: {str(exc)[:64]}")
    if not isinstance(fields, dict):
        return PacketRefusal("malformed", "JSON is not an object")
    return fields
