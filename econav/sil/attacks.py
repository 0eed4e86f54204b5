"""Attacker nodes for SIL scenarios: stock python-can clients of the hub that put hostile frames on
the bus during a drive, paced by the genuine SYNC they hear (per SYNC unless said):

* ``forged_sync``: SYNC for a future cycle signed with the wrong key, the current SYNC again, a
  replay of the one 25 cycles old, an unsigned SYNC far ahead.
* ``nmt_stop``: every 5th cycle, NMT stop, reset and pre-operational for the driver and for all
  nodes: unsigned (the CANopen 2-byte frame and an 8-byte one), signed with the wrong key, and a
  replay of the controller's last NMT frame.
* ``auth_dos``: three wheel commands signed with the wrong key (150 a second).
* ``bad_heartbeat``: the driver's heartbeat with NMT states no node has (``0x710#01``, ...).
* ``bad_driver_state``: DRIVER_STATE with a valid CRC and alive counter but a state outside the
  DBC's range (6..15).
* ``fuzz``: FUZZ_RATE frames of every kind: any id with any length and payload, known ids with
  random payloads, E2E-protected ids with random payloads and a valid CRC, SYNC, wheel and NMT
  commands with random MACs or lengths. The valid-CRC frames carry forged sensor data, and the
  controller soon stops for good ("bus under attack"): the right answer, but the rest of the
  drive goes untested, so
* ``fuzz_drive`` is the same fuzz without deliberately valid CRCs (a random payload has one by
  chance, 1 in 256): the rover drives on under it until such a chance frame, or a heartbeat
  that contradicts the driver's state, gives the controller its evidence.

:func:`attack` records how many frames it sent per CAN id and every wheel command it sent. The
generator is seeded, so an attack repeats.
"""

from __future__ import annotations

import random
import threading
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import partial

from econav.protocol.bus import hub_client
from econav.protocol.codec import (
    PROTECTED,
    DriveMode,
    FrameId,
    NmtCommand,
    NodeId,
    WheelCommandEncoder,
    decode,
    frame_length,
)
from econav.protocol.e2e import protect
from econav.protocol.nmt import encode_nmt
from econav.protocol.sync import encode_sync

WRONG_KEY = b"\x13" * 16
"""The attacker's key: every MAC it makes is wrong for the bus."""
ATTACKS = ("forged_sync", "nmt_stop", "auth_dos", "bad_heartbeat", "bad_driver_state", "fuzz", "fuzz_drive")
FUZZ_RATE = 40
"""Frames the fuzzers send per genuine SYNC by default (2,000 a second at 50 Hz)."""

Frame = tuple[int, bytes]


@dataclass
class Heard:
    """What the attacker has heard on the bus: the last payload of each id, and the genuine SYNC
    of 25 cycles ago (to replay)."""

    last: dict[int, bytes] = field(default_factory=dict)
    old_sync: bytes | None = None


def _forged_sync(k: int, rng: random.Random, heard: Heard) -> list[Frame]:
    frames: list[Frame] = [
        (FrameId.SYNC, encode_sync(WRONG_KEY, k + 1 + rng.randrange(60))),
        (FrameId.SYNC, heard.last[FrameId.SYNC]),
        (FrameId.SYNC, encode_sync(WRONG_KEY, k + 100_000)[:5] + bytes(3)),
    ]
    if heard.old_sync is not None:
        frames.append((FrameId.SYNC, heard.old_sync))
    return frames


def _nmt_stop(k: int, rng: random.Random, heard: Heard) -> list[Frame]:
    if k % 5:
        return []
    frames: list[Frame] = []
    for command in (NmtCommand.STOP, NmtCommand.RESET_NODE, NmtCommand.PRE_OPERATIONAL):
        for node in (int(NodeId.DRIVER), 0):
            frames += [
                (FrameId.NMT_COMMAND, bytes([int(command), node])),
                (FrameId.NMT_COMMAND, bytes([int(command), node, 0, 0, 0, 0, 0, 0])),
                (FrameId.NMT_COMMAND, encode_nmt(WRONG_KEY, command, node, k)),
            ]
    if FrameId.NMT_COMMAND in heard.last:
        frames.append((FrameId.NMT_COMMAND, heard.last[FrameId.NMT_COMMAND]))
    return frames


def _auth_dos(k: int, rng: random.Random, heard: Heard) -> list[Frame]:
    forger = WheelCommandEncoder(key=WRONG_KEY)
    return [(FrameId.WHEEL_COMMAND, forger.encode_command(DriveMode.ENABLE, 6.0, -6.0, k)) for _ in range(3)]


def _bad_heartbeat(k: int, rng: random.Random, heard: Heard) -> list[Frame]:
    bad = [v for v in range(256) if v not in (0, 4, 5, 127)]
    return [(0x700 + int(NodeId.DRIVER), bytes([rng.choice(bad)])), (0x710, b"\x01")]


def _bad_driver_state(k: int, rng: random.Random, heard: Heard) -> list[Frame]:
    genuine = heard.last.get(FrameId.DRIVER_STATE)
    if genuine is None:
        return []
    data = bytearray(genuine)
    counter = ((data[1] & 0x0F) + 1) % 15
    data[1] = (rng.randrange(6, 16) << 4) | counter
    protect(FrameId.DRIVER_STATE, data, counter)
    return [(FrameId.DRIVER_STATE, bytes(data))]


def _fuzz(k: int, rng: random.Random, heard: Heard, valid_crc: bool, rate: int) -> list[Frame]:
    known = [int(f) for f in FrameId] + [0x700 + int(n) for n in NodeId]
    frames: list[Frame] = []
    for _ in range(rate):
        kind = rng.randrange(4) if valid_crc else rng.choice((0, 1, 3))
        if kind == 0:  # anything
            fid, data = rng.randrange(0x800), rng.randbytes(rng.randrange(9))
        elif kind == 1:  # a known id, the right length, random content
            fid = rng.choice(known)
            data = rng.randbytes(frame_length(fid))
        elif kind == 2:  # a protected id with a valid CRC and a plausible alive counter
            fid = rng.choice(sorted(PROTECTED))
            buf = bytearray(rng.randbytes(frame_length(fid)))
            protect(fid, buf, rng.randrange(15))
            data = bytes(buf)
        else:  # the authenticated frames with random MACs, or a wrong length
            fid = rng.choice([FrameId.SYNC, FrameId.WHEEL_COMMAND, FrameId.NMT_COMMAND])
            data = rng.randbytes(rng.choice([8, 8, 8, rng.randrange(9)]))
        frames.append((fid, data))
    return frames


MAKERS: dict[str, Callable[[int, random.Random, Heard], list[Frame]]] = {
    "forged_sync": _forged_sync,
    "nmt_stop": _nmt_stop,
    "auth_dos": _auth_dos,
    "bad_heartbeat": _bad_heartbeat,
    "bad_driver_state": _bad_driver_state,
}
"""The attacks that take no setting; the two fuzzers take theirs in :func:`attack`."""


@dataclass
class AttackReport:
    """What an attacker sent."""

    sent: dict[str, int] = field(default_factory=dict)
    """Frames per CAN id ("0x100") and in total ("frames")."""
    wheel_commands: set[bytes] = field(default_factory=set)
    """Every wheel command payload it sent: one the driver accepted would be an accepted forgery."""


def attack(
    kind: str, port: int, stop: threading.Event, report: AttackReport, seed: int = 0, rate: int = FUZZ_RATE
) -> None:
    """Run attack ``kind`` against the hub on ``port`` until ``stop``, filling ``report``; ``rate``:
    frames per SYNC of the fuzzers."""
    import can

    if kind not in ATTACKS:
        raise ValueError(f"unknown attack {kind!r}; one of {', '.join(ATTACKS)}")
    make = MAKERS.get(kind) or partial(_fuzz, valid_crc=kind == "fuzz", rate=rate)
    rng = random.Random(seed)
    sent: Counter[str] = Counter()
    report.sent = sent  # a Counter is a dict: the report stays current while the attack runs
    heard = Heard()
    history: list[bytes] = []
    bus = hub_client(port)
    try:
        while not stop.is_set():
            m = bus.recv(0.05)
            if m is None or m.is_error_frame:
                continue
            fid, data = m.arbitration_id, bytes(m.data)
            heard.last[fid] = data
            if fid != FrameId.SYNC:
                continue
            try:
                k = int(decode(FrameId.SYNC, data)["Cycle"])
            except ValueError:
                continue
            history.append(data)
            if len(history) > 25:
                heard.old_sync = history.pop(0)
            for out_id, out in make(k, rng, heard):
                bus.send(can.Message(arbitration_id=out_id, data=out, is_extended_id=False))
                sent[f"0x{out_id:03X}"] += 1
                sent["frames"] += 1
                if out_id == FrameId.WHEEL_COMMAND:
                    report.wheel_commands.add(out)
    finally:
        bus.shutdown()
