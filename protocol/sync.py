"""SYNC, the bus's clock: the time master signs each cycle, and a receiver accepts a cycle only
in order and only as fast as time passes.

The cycle index k that SYNC carries is the freshness value of every command that answers it
(:mod:`econav.protocol.secoc`), so a node that could move it could make the controller sign
commands for cycles of its choosing. SYNC therefore carries a MAC over its first five bytes and
k, made with the bus key by the time master (the simulator's clock here):

    MAC = HMAC-SHA256(key, 0x80 0x00 | payload[0:5] | k as 4 bytes LE)[:3]   in payload[5:8]

:class:`SyncVerifier` accepts SYNC(k) when the MAC verifies and, after the first, when
``last < k <= last + 1 + floor(elapsed / period) + slack``: a repeat, a cycle before the last
one and a jump further ahead than the elapsed time allows are refused and counted. A time master
that really jumped (it restarted, or the receiver did) is followed again after ``resync_after``
consecutive SYNCs that each follow the previous refused one by one cycle, forward only.
"""

from __future__ import annotations

import enum
import hmac
import math
from dataclasses import dataclass, field

from econav.errors import DecodeError
from econav.protocol.codec import FrameEncoder, FrameId, decode
from econav.protocol.secoc import compute_mac
from econav.protocol.timing import CONTROL_DT

SYNC_SLACK_CYCLES = 2
"""Cycles a SYNC may run ahead of the elapsed time (transport jitter, a frame lost before it)."""
SYNC_RESYNC_AFTER = 3
"""Consecutive in-order SYNCs after a refused jump that make the receiver follow the new count."""


def encode_sync(key: bytes, cycle: int) -> bytes:
    """The signed SYNC payload of ``cycle``."""
    if not 0 <= cycle < 1 << 32:
        raise ValueError(f"cycle must be a 32-bit index, got {cycle}")
    payload = bytearray(FrameEncoder().encode(FrameId.SYNC, {"SyncCounter": cycle % 256, "Cycle": cycle}))
    payload[5:8] = compute_mac(key, FrameId.SYNC, payload[0:5], cycle)
    return bytes(payload)


class SyncStatus(enum.Enum):
    """What a receiver made of one SYNC frame."""

    OK = "ok"
    RESYNC = "resync"
    """Accepted after a refused jump, the count having gone on in order (see the module docstring)."""
    MALFORMED = "malformed"
    BAD_MAC = "bad_mac"
    REPEAT = "repeat"
    """The last accepted cycle again."""
    OLD = "old"
    """A cycle before the last accepted one: a replay."""
    JUMP = "jump"
    """Further ahead than the time since the last accepted SYNC allows."""


ACCEPTED = frozenset({SyncStatus.OK, SyncStatus.RESYNC})


@dataclass
class SyncVerifier:
    """A receiver's view of the clock: the last accepted cycle and the time it came [s]."""

    key: bytes
    period_s: float = CONTROL_DT
    """Nominal SYNC period [s]."""
    slack: int = SYNC_SLACK_CYCLES
    resync_after: int = SYNC_RESYNC_AFTER
    last: int | None = None
    """Last accepted cycle (None: none yet)."""
    last_t: float | None = None
    """Receive time of the last accepted SYNC [s], on the caller's clock."""
    counts: dict[str, int] = field(default_factory=lambda: {s.value: 0 for s in SyncStatus})
    _ahead: tuple[int, float, int] | None = None
    """(cycle, time, run length) of the last refused jump, while the count goes on from it."""

    def verify(self, data: bytes | bytearray, t: float) -> tuple[SyncStatus, int | None]:
        """Check a SYNC payload received at time ``t`` [s]; returns the status and, if accepted,
        the cycle."""
        status, cycle = self._verify(bytes(data), t)
        self.counts[status.value] += 1
        if status in ACCEPTED:
            self.last, self.last_t, self._ahead = cycle, t, None
            return status, cycle
        return status, None

    def _allowed(self, since: int, since_t: float, t: float) -> int:
        """The furthest cycle after ``since`` (received at ``since_t``) that may come at ``t``."""
        elapsed = max(t - since_t, 0.0)
        return since + 1 + math.floor(elapsed / self.period_s + 1e-9) + self.slack

    def _verify(self, data: bytes, t: float) -> tuple[SyncStatus, int]:
        try:
            cycle = int(decode(FrameId.SYNC, data)["Cycle"])
        except DecodeError:
            return SyncStatus.MALFORMED, -1
        if not hmac.compare_digest(compute_mac(self.key, FrameId.SYNC, data[0:5], cycle), data[5:8]):
            return SyncStatus.BAD_MAC, cycle
        if self.last is None or self.last_t is None:
            return SyncStatus.OK, cycle
        if cycle == self.last:
            return SyncStatus.REPEAT, cycle
        if cycle < self.last:
            return SyncStatus.OLD, cycle
        if cycle <= self._allowed(self.last, self.last_t, t):
            return SyncStatus.OK, cycle
        ahead = self._ahead
        if ahead is not None and ahead[0] < cycle <= self._allowed(ahead[0], ahead[1], t):
            run = ahead[2] + 1
            if run >= self.resync_after:
                return SyncStatus.RESYNC, cycle
            self._ahead = (cycle, t, run)
        else:
            self._ahead = (cycle, t, 1)
        return SyncStatus.JUMP, cycle
