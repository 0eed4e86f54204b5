"""Authenticated node management: NMT commands signed like the wheel command.

An NMT command changes what a node does (start, stop, reset), so a node acts on it only when
its MAC verifies, with the cycle of the SYNC it is sent in as the freshness value:

    MAC = HMAC-SHA256(key, 0x00 0x00 | payload[0:3] | k as 4 bytes LE)[:3]   in payload[5:8]

Payload: NmtCommand, NmtNodeId, FreshnessLsb (low nibble of byte 2), bytes 3-4 reserved (0).
The receiver keeps its own freshness state (:class:`econav.protocol.secoc.FreshnessVerifier`),
apart from the wheel command's, so a command is accepted once and only in its cycle.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

from econav.errors import DecodeError
from econav.protocol.codec import FrameEncoder, FrameId, NmtCommand, decode
from econav.protocol.secoc import AuthStatus, FreshnessVerifier, compute_mac


def encode_nmt(key: bytes, command: NmtCommand, node_id: int, cycle: int) -> bytes:
    """The signed NMT_COMMAND payload for ``node_id`` (0: every node) in cycle ``cycle``."""
    if not 0 <= cycle < 1 << 32:
        raise ValueError(f"cycle must be a 32-bit index, got {cycle}")
    signals = {"NmtCommand": int(command), "NmtNodeId": node_id, "FreshnessLsb": cycle & 0xF}
    payload = bytearray(FrameEncoder().encode(FrameId.NMT_COMMAND, signals))
    payload[5:8] = compute_mac(key, FrameId.NMT_COMMAND, payload[0:3], cycle)
    return bytes(payload)


Target = tuple[NmtCommand, int]
"""An accepted command and the node id it addresses (0: every node)."""


class NmtVerdict(enum.Enum):
    """Why a node acted on an NMT command or refused it."""

    ACCEPTED = "accepted"
    MALFORMED = "malformed"
    """Wrong length, reserved bytes set, or a value no command has."""
    BAD_MAC = "mac"
    REPLAY = "replay"
    """Verifies only with a cycle already used or too old."""


@dataclass
class NmtReceiver:
    """A node's gate for NMT commands; counts verdicts."""

    key: bytes
    counts: dict[str, int] = field(default_factory=lambda: {v.value: 0 for v in NmtVerdict})

    def __post_init__(self) -> None:
        self.auth = FreshnessVerifier(self.key)

    def receive(
        self, data: bytes | bytearray, now: int, max_age: int = 0
    ) -> tuple[NmtVerdict, Target | None]:
        """Check an NMT_COMMAND payload at cycle ``now``; returns the verdict and, if accepted,
        (command, target node id)."""
        verdict, command = self._receive(bytes(data), now, max_age)
        self.counts[verdict.value] += 1
        return verdict, command

    def _receive(
        self, data: bytes, now: int, max_age: int
    ) -> tuple[NmtVerdict, tuple[NmtCommand, int] | None]:
        try:
            signals = decode(FrameId.NMT_COMMAND, data)
        except DecodeError:
            return NmtVerdict.MALFORMED, None
        if data[2] >> 4 or data[3] or data[4]:
            return NmtVerdict.MALFORMED, None
        status = self.auth.verify(FrameId.NMT_COMMAND, data[0:3], data[2] & 0xF, data[5:8], now, max_age)
        if status is AuthStatus.BAD_MAC:
            return NmtVerdict.BAD_MAC, None
        if status is not AuthStatus.OK:
            return NmtVerdict.REPLAY, None
        return NmtVerdict.ACCEPTED, (NmtCommand(int(signals["NmtCommand"])), int(signals["NmtNodeId"]))
