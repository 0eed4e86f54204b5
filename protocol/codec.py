"""Frame codecs over the DBC (``protocol/econav.dbc``, the one declaration of every frame).

* :class:`FrameEncoder` encodes a frame's physical signal values, filling in the E2E alive
  counter and CRC of protected frames; :class:`WheelCommandEncoder` also signs the wheel command
  (SecOC freshness and MAC).
* :func:`decode` turns bytes back into signal values, raising :class:`DecodeError` (never
  anything else) for an unknown id or a malformed payload.
* :class:`FrameChecker` runs the E2E check per received frame id; :class:`WheelCommandReceiver`
  is the motor driver's gate: E2E, then SecOC, counting every kind of rejection.
"""

from __future__ import annotations

import enum
from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import cache, lru_cache
from importlib import resources
from typing import Any, Final

import cantools
import cantools.database

from econav.errors import DecodeError
from econav.protocol.e2e import COUNTER_MODULO, USABLE, E2EReceiver, E2EStatus, e2e_crc, protect
from econav.protocol.secoc import AuthStatus, FreshnessVerifier, compute_mac

DBC = resources.files(__package__) / "econav.dbc"
"""The DBC file, read as package data."""


class FrameId(enum.IntEnum):
    """CAN ids (11 bit) of every frame on the bus, as in the DBC."""

    NMT_COMMAND = 0x000
    SYNC = 0x080
    WHEEL_COMMAND = 0x100
    MOTOR_STATUS = 0x190
    DRIVER_STATE = 0x290
    DRIVER_DIAG = 0x390
    GPS_POSITION = 0x1A0
    GPS_ALTITUDE = 0x2A0
    COMPASS = 0x1A1
    RANGE = 0x1A2
    HEARTBEAT_CONTROLLER = 0x701
    HEARTBEAT_SIM = 0x705
    HEARTBEAT_DRIVER = 0x710
    HEARTBEAT_GPS = 0x720
    HEARTBEAT_COMPASS = 0x721
    HEARTBEAT_RANGE = 0x722


class NodeId(enum.IntEnum):
    """CANopen node ids; a node's heartbeat is 0x700 + its id."""

    CONTROLLER = 0x01
    SIM = 0x05
    DRIVER = 0x10
    GPS = 0x20
    COMPASS = 0x21
    RANGE = 0x22


class NmtState(enum.IntEnum):
    """CANopen NMT states as sent in heartbeats."""

    BOOT_UP = 0
    STOPPED = 4
    OPERATIONAL = 5
    PRE_OPERATIONAL = 127


class NmtCommand(enum.IntEnum):
    START = 1
    STOP = 2
    PRE_OPERATIONAL = 128
    RESET_NODE = 129
    RESET_COMMUNICATION = 130


class DriveMode(enum.IntEnum):
    """WHEEL_COMMAND.Mode."""

    DISABLE = 0
    ENABLE = 1
    STOP = 2
    FAULT_RESET = 3


class DriverState(enum.IntEnum):
    """DRIVER_STATE.State (CiA 402-like)."""

    BOOT = 0
    PRE_OPERATIONAL = 1
    DISABLED = 2
    ENABLED = 3
    STOPPED = 4
    FAULT = 5


PROTECTED: frozenset[int] = frozenset(
    {
        FrameId.WHEEL_COMMAND,
        FrameId.MOTOR_STATUS,
        FrameId.DRIVER_STATE,
        FrameId.GPS_POSITION,
        FrameId.GPS_ALTITUDE,
        FrameId.COMPASS,
        FrameId.RANGE,
    }
)
"""Safety-relevant frames: E2E CRC in byte 0, alive counter in the low nibble of byte 1."""


def heartbeat_id(node: NodeId) -> int:
    """CAN id of a node's heartbeat (0x700 + node id)."""
    return 0x700 + int(node)


@lru_cache(maxsize=1)
def database() -> cantools.database.can.Database:
    """The DBC, loaded once."""
    db = cantools.database.load_string(DBC.read_text(), database_format="dbc")
    assert isinstance(db, cantools.database.can.Database)
    return db


def frame_length(frame_id: int) -> int:
    """DLC of a known frame [bytes]. Raises DecodeError for an unknown id."""
    try:
        return int(database().get_message_by_frame_id(frame_id).length)
    except KeyError:
        raise DecodeError(f"unknown frame id 0x{frame_id:03X}", "unknown_id") from None


def _enum_signals() -> dict[tuple[int, str], type[enum.IntEnum]]:
    out: dict[tuple[int, str], type[enum.IntEnum]] = {
        (FrameId.NMT_COMMAND, "NmtCommand"): NmtCommand,
        (FrameId.WHEEL_COMMAND, "Mode"): DriveMode,
        (FrameId.DRIVER_STATE, "State"): DriverState,
    }
    for node in NodeId:
        out[(heartbeat_id(node), "NmtState")] = NmtState
    return out


ENUM_SIGNALS: Final[dict[tuple[int, str], type[enum.IntEnum]]] = _enum_signals()
"""(frame id, signal) -> the enum its values must belong to: decode refuses any other value."""


@cache
def _limits(frame_id: int) -> tuple[tuple[str, float, float], ...]:
    """(signal, lowest, highest) physical value the DBC allows, widened by half a scale step."""
    msg = database().get_message_by_frame_id(frame_id)
    out = []
    for sig in msg.signals:
        if sig.minimum is None or sig.maximum is None:
            continue
        half = abs(float(sig.scale)) / 2
        out.append((sig.name, float(sig.minimum) - half, float(sig.maximum) + half))
    return tuple(out)


@cache
def _enums(frame_id: int) -> tuple[tuple[str, type[enum.IntEnum]], ...]:
    return tuple((name, kind) for (fid, name), kind in ENUM_SIGNALS.items() if fid == frame_id)


def decode(frame_id: int, data: bytes | bytearray) -> dict[str, float]:
    """Physical signal values of a frame (E2E and MAC fields included as raw integers), each
    checked against its DBC range and, for a state or command, its enum (:data:`ENUM_SIGNALS`).

    Raises:
        DecodeError: unknown id, a length other than the DBC's, undecodable bytes, a value
        outside its range or enum; ``reason`` names which.
    """
    length = frame_length(frame_id)
    if len(data) != length:
        raise DecodeError(f"frame 0x{frame_id:03X} must be {length} bytes, got {len(data)}", "length")
    try:
        values = database().decode_message(frame_id, bytes(data), decode_choices=False, scaling=True)
    except Exception as e:  # cantools raises several types for bad payloads
        raise DecodeError(f"frame 0x{frame_id:03X}: {e}") from e
    if not isinstance(values, dict):  # a multiplexed container; the DBC declares none
        raise DecodeError(f"frame 0x{frame_id:03X} decodes to no signal values")
    out = {k: float(v) for k, v in values.items()}  # type: ignore[arg-type]  # numbers: decode_choices=False
    for name, low, high in _limits(frame_id):
        if not low <= out[name] <= high:
            raise DecodeError(
                f"frame 0x{frame_id:03X} {name} {out[name]:g} outside [{low:g}, {high:g}]", "range"
            )
    for (fid, name), kind in ENUM_SIGNALS.items():
        if fid == frame_id and int(out[name]) not in kind._value2member_map_:
            raise DecodeError(f"frame 0x{frame_id:03X} {name} {out[name]:g} is no {kind.__name__}", "enum")
    return out


def _encode_raw(frame_id: int, signals: Mapping[str, Any]) -> bytearray:
    msg = database().get_message_by_frame_id(frame_id)
    values = dict(signals)
    if frame_id in PROTECTED:
        values.setdefault("E2E_CRC", 0)
        values.setdefault("E2E_Counter", 0)
    for name in ("FreshnessLsb", "Mac"):
        if any(s.name == name for s in msg.signals):
            values.setdefault(name, 0)
    return bytearray(msg.encode(values, scaling=True, strict=True))


@dataclass
class FrameEncoder:
    """Encodes frames, keeping one E2E alive counter per protected frame id."""

    counters: dict[int, int] = field(default_factory=dict)

    def encode(self, frame_id: int, signals: Mapping[str, Any]) -> bytes:
        """Payload of ``frame_id`` with ``signals`` (physical values); protected frames get counter and CRC.

        Raises:
            ValueError: a signal is missing or outside its DBC range.
        """
        try:
            payload = _encode_raw(frame_id, signals)
        except KeyError:
            raise ValueError(f"unknown frame id 0x{frame_id:03X}") from None
        except Exception as e:
            raise ValueError(f"frame 0x{frame_id:03X}: {e}") from e
        if frame_id in PROTECTED:
            protect(frame_id, payload, self._next_counter(frame_id))
        return bytes(payload)

    def _next_counter(self, frame_id: int) -> int:
        c = self.counters.get(frame_id, -1)
        c = (c + 1) % COUNTER_MODULO
        self.counters[frame_id] = c
        return c


@dataclass
class WheelCommandEncoder(FrameEncoder):
    """The controller's wheel command sender: E2E counter, SecOC freshness and MAC, CRC."""

    key: bytes = b""

    def encode_command(self, mode: DriveMode, left: float, right: float, cycle: int) -> bytes:
        """A signed WHEEL_COMMAND answering SYNC ``cycle``; wheel speeds ``left``, ``right`` [rad/s]."""
        if not self.key:
            raise ValueError("a SecOC key is required to sign wheel commands")
        if not 0 <= cycle < 1 << 32:
            raise ValueError(f"cycle must be a 32-bit index, got {cycle}")
        payload = _encode_raw(
            FrameId.WHEEL_COMMAND,
            {"Mode": int(mode), "LeftSpeed": left, "RightSpeed": right, "FreshnessLsb": cycle & 0xF},
        )
        payload[1] = (payload[1] & 0xF0) | self._next_counter(FrameId.WHEEL_COMMAND)
        payload[5:8] = compute_mac(self.key, FrameId.WHEEL_COMMAND, payload[1:5], cycle)
        protect(FrameId.WHEEL_COMMAND, payload, payload[1] & 0x0F)
        return bytes(payload)


@dataclass
class FrameChecker:
    """E2E receive state for every protected frame id (the controller's view of sensor frames)."""

    receivers: dict[int, E2EReceiver] = field(default_factory=dict)

    def check(self, frame_id: int, data: bytes | bytearray) -> E2EStatus:
        """The full E2E check of a received frame (integrity, then the alive counter)."""
        return self._receiver(frame_id).check(data)

    def integrity(self, frame_id: int, data: bytes | bytearray) -> E2EStatus | None:
        """BAD_LENGTH or BAD_CRC, or None for an intact frame; no state moves (see E2EReceiver)."""
        return self._receiver(frame_id).integrity(data)

    def sequence(self, frame_id: int, data: bytes | bytearray) -> E2EStatus:
        """The alive-counter check of a frame :meth:`integrity` found intact."""
        return self._receiver(frame_id).sequence(data)

    def behind(self, frame_id: int, data: bytes | bytearray) -> bool:
        """Whether an intact frame's counter steps back (E2EReceiver.behind); no state moves."""
        return self._receiver(frame_id).behind(data)

    def _receiver(self, frame_id: int) -> E2EReceiver:
        if frame_id not in PROTECTED:
            raise ValueError(f"frame 0x{frame_id:03X} is not E2E protected")
        rx = self.receivers.get(frame_id)
        if rx is None:
            rx = self.receivers[frame_id] = E2EReceiver(frame_id, frame_length(frame_id))
        return rx


class CommandVerdict(enum.Enum):
    """Why the motor driver accepted or rejected a wheel command."""

    ACCEPTED = "accepted"
    BAD_CRC = "crc"
    BAD_COUNTER = "counter"
    BAD_MAC = "mac"
    REPLAY = "replay"
    """Replayed, repeated, or answering an older cycle than the receiver accepts."""
    MALFORMED = "malformed"


@dataclass
class WheelCommandReceiver:
    """The motor driver's gate for wheel commands: length, CRC, SecOC, alive counter; counts verdicts."""

    key: bytes
    e2e: E2EReceiver = field(default_factory=lambda: E2EReceiver(FrameId.WHEEL_COMMAND, 8))
    counts: dict[str, int] = field(default_factory=lambda: {v.value: 0 for v in CommandVerdict})

    def __post_init__(self) -> None:
        self.auth = FreshnessVerifier(self.key)

    def receive(
        self, data: bytes | bytearray, now: int, max_age: int = 0
    ) -> tuple[CommandVerdict, dict[str, float] | None]:
        """Check a WHEEL_COMMAND payload at cycle ``now``; returns the verdict and, if accepted, its signals.

        ``max_age``: how many cycles old the command's freshness (its SYNC cycle) may be; 0 in
        lockstep (only the current cycle's command), a few cycles in real time.
        """
        verdict, signals = self._receive(bytes(data), now, max_age)
        self.counts[verdict.value] += 1
        return verdict, signals

    def _receive(self, data: bytes, now: int, max_age: int) -> tuple[CommandVerdict, dict[str, float] | None]:
        # Stateless checks first, then the MAC, and only then the alive counter: a forged or
        # replayed frame must not move the sequence state that genuine frames are judged by.
        if len(data) != 8:
            return CommandVerdict.MALFORMED, None
        if data[0] != e2e_crc(FrameId.WHEEL_COMMAND, data):
            return CommandVerdict.BAD_CRC, None
        auth = self.auth.verify(FrameId.WHEEL_COMMAND, data[1:5], data[1] >> 4, data[5:8], now, max_age)
        if auth in (AuthStatus.REPLAY, AuthStatus.STALE):
            return CommandVerdict.REPLAY, None
        if auth is AuthStatus.BAD_MAC:
            return CommandVerdict.BAD_MAC, None
        if self.e2e.check(data) not in USABLE:
            return CommandVerdict.BAD_COUNTER, None
        return CommandVerdict.ACCEPTED, decode(FrameId.WHEEL_COMMAND, data)
