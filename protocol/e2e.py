"""End-to-end protection after AUTOSAR E2E profile 1: CRC-8 SAE J1850 and a 4-bit alive counter.

Layout (every protected frame): byte 0 = CRC, the low nibble of byte 1 = counter 0..14.

    CRC = CRC8_SAE_J1850(data_id_lo, data_id_hi, payload[1:])   (poly 0x1D, init 0xFF, xorout 0xFF)

The data id is the frame's CAN id, so a payload copied into another frame's id fails the CRC.
The receiver accepts a counter that advanced by 1..max_delta (mod 15); a repeated counter or a
jump beyond max_delta is an error of its own, and each kind is counted.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

COUNTER_MODULO = 15
"""Counter values 0..14 (profile 1; 15 is reserved)."""
DEFAULT_MAX_DELTA = 3
"""Largest accepted counter advance (2 frames lost in a row)."""


def _crc8_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


_TABLE = _crc8_table()


def crc8_sae_j1850(data: bytes | bytearray, init: int = 0xFF) -> int:
    """CRC-8 SAE J1850: poly 0x1D, init 0xFF, final xor 0xFF ("123456789" -> 0x4B)."""
    crc = init
    for b in data:
        crc = _TABLE[crc ^ b]
    return crc ^ 0xFF


def e2e_crc(data_id: int, payload: bytes | bytearray) -> int:
    """The profile-1 style CRC of a frame: over the data id (LE) and payload bytes 1..end
    (:func:`crc8_sae_j1850` of those bytes, without joining them first)."""
    table = _TABLE
    crc = table[table[0xFF ^ (data_id & 0xFF)] ^ ((data_id >> 8) & 0xFF)]
    for b in payload[1:]:
        crc = table[crc ^ b]
    return crc ^ 0xFF


def protect(data_id: int, payload: bytearray, counter: int) -> bytearray:
    """Write ``counter`` into the low nibble of byte 1 and the CRC into byte 0, in place."""
    if not 0 <= counter < COUNTER_MODULO:
        raise ValueError(f"E2E counter must be in 0..14, got {counter}")
    payload[1] = (payload[1] & 0xF0) | counter
    payload[0] = e2e_crc(data_id, payload)
    return payload


class E2EStatus(enum.Enum):
    """Outcome of an E2E check."""

    OK = "ok"
    OK_SOME_LOST = "ok_some_lost"
    """Accepted, but 1 .. max_delta - 1 frames were lost before it."""
    INITIAL = "initial"
    """First frame seen: accepted, no sequence to compare with."""
    BAD_CRC = "bad_crc"
    REPEATED = "repeated"
    WRONG_SEQUENCE = "wrong_sequence"
    """The counter jumped beyond max_delta."""
    BAD_LENGTH = "bad_length"


USABLE = frozenset({E2EStatus.OK, E2EStatus.OK_SOME_LOST, E2EStatus.INITIAL})
"""Statuses whose frame may be used."""


@dataclass
class E2EReceiver:
    """Per-frame receive state of the E2E check, with a count for every status."""

    data_id: int
    length: int
    max_delta: int = DEFAULT_MAX_DELTA
    last_counter: int | None = None
    counts: dict[str, int] = field(default_factory=lambda: {s.value: 0 for s in E2EStatus})

    def check(self, payload: bytes | bytearray) -> E2EStatus:
        """Check one received frame; it is usable when the status is in :data:`USABLE`.

        After a WRONG_SEQUENCE the receiver re-synchronises on that frame's counter, so one
        burst of loss costs one rejected frame, not all later ones.
        """
        status = self._classify(payload)
        self.counts[status.value] += 1
        return status

    def integrity(self, payload: bytes | bytearray) -> E2EStatus | None:
        """The stateless part of the check: BAD_LENGTH or BAD_CRC, or None when the frame is intact.
        Counts nothing and moves no state, so a receiver can look at the values of an intact frame
        before it lets the frame advance the alive counter."""
        if len(payload) != self.length:
            return E2EStatus.BAD_LENGTH
        if payload[0] != e2e_crc(self.data_id, payload) or payload[1] & 0x0F >= COUNTER_MODULO:
            return E2EStatus.BAD_CRC
        return None

    def sequence(self, payload: bytes | bytearray) -> E2EStatus:
        """The stateful part of the check, for a frame :meth:`integrity` found intact: the alive
        counter against the last one (which it then becomes). Counted like :meth:`check`."""
        status = self._sequence(payload)
        self.counts[status.value] += 1
        return status

    def behind(self, payload: bytes | bytearray) -> bool:
        """Whether an intact frame's counter lies up to ``max_delta`` steps *behind* the last
        one. Loss only moves a counter forward and frames of one id keep their order on the bus,
        so a step back means a second sender of this id: one jumped ahead and the genuine sender
        follows. Stateless, like :meth:`integrity`."""
        if self.last_counter is None:
            return False
        back = (self.last_counter - (payload[1] & 0x0F)) % COUNTER_MODULO
        return 0 < back <= self.max_delta

    def _classify(self, payload: bytes | bytearray) -> E2EStatus:
        broken = self.integrity(payload)
        return broken if broken is not None else self._sequence(payload)

    def _sequence(self, payload: bytes | bytearray) -> E2EStatus:
        counter = payload[1] & 0x0F
        last, self.last_counter = self.last_counter, counter
        if last is None:
            return E2EStatus.INITIAL
        delta = (counter - last) % COUNTER_MODULO
        if delta == 0:
            return E2EStatus.REPEATED
        if delta > self.max_delta:
            return E2EStatus.WRONG_SEQUENCE
        return E2EStatus.OK if delta == 1 else E2EStatus.OK_SOME_LOST
