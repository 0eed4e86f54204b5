"""Authentication of the wheel command after AUTOSAR SecOC.

    MAC = HMAC-SHA256(key, id_lo | id_hi | payload[1:5] | freshness as 4 bytes LE)[:3]

The freshness value is a 32-bit message counter kept by the sender and the receiver; only its
four least significant bits travel in the frame (FreshnessLsb). The receiver rebuilds the full
value as the smallest value above the last accepted one with those bits, trying up to
``resync_window`` later candidates (frames lost), and accepts the first whose MAC verifies. A
frame whose MAC verifies only with an older freshness value (at or below the last accepted) is
a replay; one that verifies with none is forged or corrupted. The key comes from configuration
(:func:`key_from_env`); :data:`DEVELOPMENT_KEY` is public and for simulation only.
"""

from __future__ import annotations

import enum
import hashlib
import hmac
import os
from dataclasses import dataclass, field

MAC_BYTES = 3
FRESHNESS_LSB_BITS = 4
FRESHNESS_MODULO = 1 << 32
KEY_ENV = "ECONAV_CAN_KEY"
"""Environment variable with the SecOC key as hex (16 to 64 bytes)."""
DEVELOPMENT_KEY = bytes.fromhex("65636f6e61762d73696d2d6b65792d30")
"""b"econav-sim-key-0": the public key of the simulator. Never use it on a real vehicle."""
DEFAULT_RESYNC_WINDOW = 64
"""Freshness candidates tried after the last accepted value (64 frames = 1.3 s at 50 Hz)."""


def key_from_env(environ: dict[str, str] | None = None) -> bytes:
    """The SecOC key from ``ECONAV_CAN_KEY`` (hex), else the development key.

    Raises:
        ValueError: the variable is set but is not 16..64 bytes of hex.
    """
    env = os.environ if environ is None else environ
    text = env.get(KEY_ENV)
    if text is None:
        return DEVELOPMENT_KEY
    try:
        key = bytes.fromhex(text.strip())
    except ValueError:
        raise ValueError(f"{KEY_ENV} must be hex, got {text[:8]!r}...") from None
    if not 16 <= len(key) <= 64:
        raise ValueError(f"{KEY_ENV} must be 16 to 64 bytes, got {len(key)}")
    return key


def compute_mac(key: bytes, frame_id: int, authentic: bytes | bytearray, freshness: int) -> bytes:
    """The truncated 24-bit MAC over the frame id, the authentic bytes and the freshness value."""
    msg = (
        bytes((frame_id & 0xFF, (frame_id >> 8) & 0xFF))
        + bytes(authentic)
        + (freshness % FRESHNESS_MODULO).to_bytes(4, "little")
    )
    return hmac.new(key, msg, hashlib.sha256).digest()[:MAC_BYTES]


class AuthStatus(enum.Enum):
    OK = "ok"
    BAD_MAC = "bad_mac"
    REPLAY = "replay"


@dataclass
class FreshnessSender:
    """The sender's freshness counter."""

    value: int = 0

    def next(self) -> int:
        self.value = (self.value + 1) % FRESHNESS_MODULO
        return self.value


@dataclass
class FreshnessVerifier:
    """The receiver's freshness state and MAC check, with counts per outcome."""

    key: bytes
    last: int = 0
    resync_window: int = DEFAULT_RESYNC_WINDOW
    counts: dict[str, int] = field(default_factory=lambda: {s.value: 0 for s in AuthStatus})

    def verify(self, frame_id: int, authentic: bytes | bytearray, lsb: int, mac: bytes) -> AuthStatus:
        status = self._verify(frame_id, authentic, lsb, mac)
        self.counts[status.value] += 1
        return status

    def _verify(self, frame_id: int, authentic: bytes | bytearray, lsb: int, mac: bytes) -> AuthStatus:
        step = 1 << FRESHNESS_LSB_BITS
        mask = step - 1
        candidate = (self.last & ~mask) | (lsb & mask)
        if candidate <= self.last:
            candidate += step
        while candidate - self.last <= self.resync_window:
            if hmac.compare_digest(compute_mac(self.key, frame_id, authentic, candidate), mac):
                self.last = candidate % FRESHNESS_MODULO
                return AuthStatus.OK
            candidate += step
        # not fresh: does it verify with an older value, i.e. is it a recorded frame?
        older = candidate - step
        while older > self.last:
            older -= step
        for _ in range(self.resync_window // step + 1):
            if older < 0:
                break
            if hmac.compare_digest(compute_mac(self.key, frame_id, authentic, older), mac):
                return AuthStatus.REPLAY
            older -= step
        return AuthStatus.BAD_MAC
