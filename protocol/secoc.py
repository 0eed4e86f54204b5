"""Authentication of the wheel command after AUTOSAR SecOC, with a cycle-based freshness value.

    MAC = HMAC-SHA256(key, id_lo | id_hi | payload[1:5] | freshness as 4 bytes LE)[:3]

The freshness value is the index k of the controller cycle the command answers: the clock
node's SYNC carries k in full (32 bits), so the sender and the receiver agree on it without a
stored counter, a restarted controller is fresh at once, and no loss can desynchronise them.
Only the four least significant bits travel in the frame (FreshnessLsb). The receiver, at its
own cycle ``now``, rebuilds candidate values ``c <= now`` with those bits and accepts a frame
whose MAC verifies with a ``c`` that is at most ``max_age`` cycles old and newer than the last
accepted one. A MAC that verifies only with an older value, or with the last accepted value
again, is a replay or a stale frame; one that verifies with none is forged or corrupted. The key
comes from configuration (:func:`key_from_env`); :data:`DEVELOPMENT_KEY` is public and for
simulation only.
"""

from __future__ import annotations

import enum
import hashlib
import hmac
import os
from dataclasses import dataclass, field
from functools import lru_cache

MAC_BYTES = 3
FRESHNESS_LSB_BITS = 4
FRESHNESS_MODULO = 1 << 32
KEY_ENV = "ECONAV_CAN_KEY"
"""Environment variable with the SecOC key as hex (16 to 64 bytes)."""
DEVELOPMENT_KEY = bytes.fromhex("65636f6e61762d73696d2d6b65792d30")
"""b"econav-sim-key-0": the public key of the simulator. Never use it on a real vehicle."""
REPLAY_LOOKBACK = 64
"""How many cycles back a frame that failed is tried, to tell a replay from a forgery."""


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


@lru_cache(maxsize=16)
def _keyed(key: bytes) -> hmac.HMAC:
    """HMAC-SHA256 with ``key`` and no message yet: the key schedule (the inner and outer padded
    key hashed), done once per key; each MAC starts from a copy of it."""
    return hmac.new(key, digestmod=hashlib.sha256)


def compute_mac(key: bytes, frame_id: int, authentic: bytes | bytearray, freshness: int) -> bytes:
    """The truncated 24-bit MAC over the frame id, the authentic bytes and the freshness value."""
    mac = _keyed(bytes(key)).copy()
    mac.update(
        bytes((frame_id & 0xFF, (frame_id >> 8) & 0xFF))
        + bytes(authentic)
        + (freshness % FRESHNESS_MODULO).to_bytes(4, "little")
    )
    return mac.digest()[:MAC_BYTES]


class AuthStatus(enum.Enum):
    OK = "ok"
    BAD_MAC = "bad_mac"
    """Verifies with no recent freshness value: forged, or signed with another key."""
    REPLAY = "replay"
    """Verifies with a value already accepted (a repeat) or with one older than that."""
    STALE = "stale"
    """Verifies with a value newer than the last accepted but more than ``max_age`` cycles old."""


@dataclass
class FreshnessVerifier:
    """The receiver's freshness state and MAC check, with counts per outcome."""

    key: bytes
    last: int = -1
    """Freshness value (cycle) of the last accepted frame; -1 = none yet."""
    counts: dict[str, int] = field(default_factory=lambda: {s.value: 0 for s in AuthStatus})

    def verify(
        self, frame_id: int, authentic: bytes | bytearray, lsb: int, mac: bytes, now: int, max_age: int = 0
    ) -> AuthStatus:
        """Check a frame received at cycle ``now``; ``max_age`` = 0 accepts only the current cycle."""
        status = self._verify(frame_id, authentic, lsb, mac, now, max_age)
        self.counts[status.value] += 1
        return status

    def _verify(
        self, frame_id: int, authentic: bytes | bytearray, lsb: int, mac: bytes, now: int, max_age: int
    ) -> AuthStatus:
        step = 1 << FRESHNESS_LSB_BITS
        newest = now - ((now - lsb) % step)  # the largest value <= now with these low bits
        candidate = newest
        while candidate >= max(0, now - max(max_age, REPLAY_LOOKBACK)):
            if hmac.compare_digest(compute_mac(self.key, frame_id, authentic, candidate), mac):
                if candidate <= self.last:
                    return AuthStatus.REPLAY
                if candidate < now - max_age:
                    return AuthStatus.STALE
                self.last = candidate
                return AuthStatus.OK
            candidate -= step
        return AuthStatus.BAD_MAC
