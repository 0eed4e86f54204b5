"""Frame codecs over the DBC (``protocol/econav.dbc``, the one declaration of every frame).

* :class:`FrameEncoder` encodes a frame's physical signal values, filling in the E2E alive
  counter and CRC of protected frames; :class:`WheelCommandEncoder` also signs the wheel command
  (SecOC freshness and MAC).
* :func:`decode` turns bytes back into signal values, raising :class:`DecodeError` (never
  anything else) for an unknown id or a malformed payload.
* Both read and write the bits through a :class:`FrameLayout` per frame (bit positions, sign,
  scale and offset, ranges, enums), derived from cantools' Database at first use, so the DBC
  stays the one declaration: cantools per frame costs several microseconds in the 50 Hz
  cycle, a layout about one. The layouts give exactly cantools' values and bytes
  (tests/test_codec_layout.py); whatever a layout cannot express, or a value it does not
  take (a choice name, out of range, not a number), goes to cantools, errors included.
* :class:`FrameChecker` runs the E2E check per received frame id; :class:`WheelCommandReceiver`
  is the motor driver's gate: E2E, then SecOC, counting every kind of rejection.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Callable, Mapping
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
    return _message_limits(database().get_message_by_frame_id(frame_id))


def _message_limits(msg: Any) -> tuple[tuple[str, float, float], ...]:
    out = []
    for sig in msg.signals:
        if sig.minimum is None or sig.maximum is None:
            continue
        half = abs(float(sig.scale)) / 2
        out.append((sig.name, float(sig.minimum) - half, float(sig.maximum) + half))
    return tuple(out)


# ---- layouts: the DBC's bit positions and conversions, read from cantools once -------------------
@dataclass(frozen=True)
class SignalLayout:
    """Where one signal sits in its frame and how its raw integer maps to the physical value,
    copied from cantools' Signal (so the DBC stays the one declaration)."""

    name: str
    intel: bool
    """Little-endian (Intel) bit order; else big-endian (Motorola)."""
    shift: int
    """Position of the signal's least significant bit in the payload read as one integer
    (``int.from_bytes(data, "little")`` for Intel, ``"big"`` for Motorola)."""
    length: int
    """Bits."""
    signed: bool
    scale: int | float
    offset: int | float
    to_raw: Callable[[float], int | float]
    """cantools' own physical -> raw conversion of the signal (numeric_scaled_to_raw)."""
    limits: tuple[float, float] | None
    """Decode: the DBC range widened by half a scale step (None: the DBC gives none)."""
    encode_limits: tuple[float, float]
    """Encode: the DBC range as cantools' strict encoder checks it (-inf, inf when none)."""
    choices: frozenset[int]
    """Raw values with a name in the DBC: the encoder skips their range check, as cantools does."""

    @property
    def raw_range(self) -> tuple[int, int]:
        """Lowest and highest raw value the bits hold."""
        if self.signed:
            return -(1 << (self.length - 1)), (1 << (self.length - 1)) - 1
        return 0, (1 << self.length) - 1


_Number = int | float
_DecodeStep = tuple[str, bool, int, int, int, float, float, _Number, _Number]
_EncodeStep = tuple[str, bool, int, int, int, int, Callable[[float], _Number], float, float, frozenset[int]]


@dataclass(frozen=True)
class FrameLayout:
    """A frame's signals in DBC order, with what :func:`decode` and the encoders check."""

    frame_id: int
    length: int
    signals: tuple[SignalLayout, ...]
    enums: tuple[tuple[str, type[enum.IntEnum]], ...]
    """(signal, enum) pairs of :data:`ENUM_SIGNALS` for this frame."""
    defaults: tuple[str, ...]
    """Signals the encoders fill with 0 when not given (E2E, freshness and MAC fields)."""
    names: frozenset[str] = field(init=False)
    intel: bool = field(init=False)
    motorola: bool = field(init=False)
    """Whether any signal is in each bit order."""
    decode_steps: tuple[_DecodeStep, ...] = field(init=False, repr=False)
    """Per signal, what decode needs as one flat tuple: name, intel, shift, mask, the raw value
    above which the value is negative (the mask when unsigned), decode limits, scale, offset."""
    encode_steps: tuple[_EncodeStep, ...] = field(init=False, repr=False)
    """Per signal: name, intel, shift, mask, raw range, to_raw, encode limits, choices."""

    def __post_init__(self) -> None:
        put = object.__setattr__  # frozen: the derived fields are set once, here
        put(self, "names", frozenset(s.name for s in self.signals))
        put(self, "intel", any(s.intel for s in self.signals))
        put(self, "motorola", any(not s.intel for s in self.signals))
        decode_steps, encode_steps = [], []
        for s in self.signals:
            mask = (1 << s.length) - 1
            low, high = s.limits if s.limits is not None else (-math.inf, math.inf)
            top = mask >> 1 if s.signed else mask
            decode_steps.append((s.name, s.intel, s.shift, mask, top, low, high, s.scale, s.offset))
            encode_steps.append((s.name, s.intel, s.shift, mask, *s.raw_range, s.to_raw, *s.encode_limits,
                                 s.choices))  # fmt: skip
        put(self, "decode_steps", tuple(decode_steps))
        put(self, "encode_steps", tuple(encode_steps))


def _signal_layout(sig: Any, length: int, limits: dict[str, tuple[float, float]]) -> SignalLayout | None:
    conv = sig.conversion
    if conv.is_float or sig.is_multiplexer or sig.multiplexer_ids:
        return None
    if sig.byte_order == "little_endian":
        intel, shift = True, sig.start
    else:  # start is the MSB in sawtooth numbering; count its network bit from byte 0's MSB
        msb = 8 * (sig.start // 8) + (7 - sig.start % 8)
        intel, shift = False, 8 * length - msb - sig.length
    if shift < 0 or shift + sig.length > 8 * length:
        return None
    slack = abs(conv.scale) * 1e-6  # cantools' tolerance in its strict range check
    return SignalLayout(
        name=sig.name,
        intel=intel,
        shift=shift,
        length=sig.length,
        signed=bool(sig.is_signed),
        scale=conv.scale,
        offset=conv.offset,
        to_raw=conv.numeric_scaled_to_raw,
        limits=limits.get(sig.name),
        encode_limits=(
            -math.inf if sig.minimum is None else sig.minimum - slack,
            math.inf if sig.maximum is None else sig.maximum + slack,
        ),
        choices=frozenset(int(c) for c in (conv.choices or {})),
    )


def frame_layout(msg: Any) -> FrameLayout | None:
    """The layout of a cantools Message; None for what it cannot express (containers,
    multiplexed frames, float signals), which :func:`decode` and the encoders leave to cantools."""
    if msg.is_container or msg.is_multiplexed():
        return None
    fid = int(msg.frame_id)
    limits = {name: (low, high) for name, low, high in _message_limits(msg)}
    signals = []
    for sig in msg.signals:
        layout = _signal_layout(sig, int(msg.length), limits)
        if layout is None:
            return None
        signals.append(layout)
    names = {s.name for s in signals}
    defaults = ("E2E_CRC", "E2E_Counter") if fid in PROTECTED else ()
    return FrameLayout(
        frame_id=fid,
        length=int(msg.length),
        signals=tuple(signals),
        enums=tuple((name, kind) for (f, name), kind in ENUM_SIGNALS.items() if f == fid),
        defaults=defaults + tuple(n for n in ("FreshnessLsb", "Mac") if n in names),
    )


@cache
def frame_layouts() -> dict[int, FrameLayout]:
    """Frame id (11 bit) -> layout, for every frame of the DBC that a layout can express."""
    out = {}
    for msg in database().messages:
        layout = None if msg.is_extended_frame else frame_layout(msg)
        if layout is not None:
            out[layout.frame_id] = layout
    return out


def decode(frame_id: int, data: bytes | bytearray) -> dict[str, float]:
    """Physical signal values of a frame (E2E and MAC fields included as raw integers), each
    checked against its DBC range and, for a state or command, its enum (:data:`ENUM_SIGNALS`).

    The bits are read through the frame's :class:`FrameLayout`, giving what cantools'
    ``decode_message(decode_choices=False)`` gives (tests/test_codec_layout.py holds them
    equal); a frame without a layout goes through cantools.

    Raises:
        DecodeError: unknown id, a length other than the DBC's, undecodable bytes, a value
        outside its range or enum; ``reason`` names which.
    """
    layout = frame_layouts().get(frame_id)
    if layout is None:
        return _decode_cantools(frame_id, data)
    if len(data) != layout.length:
        raise DecodeError(f"frame 0x{frame_id:03X} must be {layout.length} bytes, got {len(data)}", "length")
    try:
        intel = int.from_bytes(data, "little") if layout.intel else 0
        motorola = int.from_bytes(data, "big") if layout.motorola else 0
    except (TypeError, ValueError):  # not bytes: cantools says what
        return _decode_cantools(frame_id, data)
    out: dict[str, float] = {}
    for name, is_intel, shift, mask, top, low, high, scale, offset in layout.decode_steps:
        raw = ((intel if is_intel else motorola) >> shift) & mask
        if raw > top:  # a signed signal's negative half
            raw -= mask + 1
        value = out[name] = float(raw * scale + offset)
        if not low <= value <= high:
            raise DecodeError(f"frame 0x{frame_id:03X} {name} {value:g} outside [{low:g}, {high:g}]", "range")
    for name, kind in layout.enums:
        if int(out[name]) not in kind._value2member_map_:
            raise DecodeError(f"frame 0x{frame_id:03X} {name} {out[name]:g} is no {kind.__name__}", "enum")
    return out


def _decode_cantools(frame_id: int, data: bytes | bytearray) -> dict[str, float]:
    """:func:`decode` through cantools, for a frame without a layout."""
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
    """The payload of physical ``signals`` (E2E, freshness and MAC fields 0 unless given), as
    cantools' strict ``Message.encode`` makes it. Through the frame's layout when every value is
    a number in range; anything else (a missing or unknown signal, a choice name, a value out of
    range or not a number) goes to cantools, which then encodes it or raises its own error."""
    layout = frame_layouts().get(frame_id)
    if layout is None:
        return _encode_cantools(frame_id, signals)
    values = dict(signals)
    for name in layout.defaults:
        values.setdefault(name, 0)
    if values.keys() != layout.names:
        return _encode_cantools(frame_id, values)
    intel = motorola = 0
    try:
        for name, is_intel, shift, mask, raw_low, raw_high, to_raw, low, high, choices in layout.encode_steps:
            value = values[name]
            if not isinstance(value, (int, float)):
                return _encode_cantools(frame_id, values)
            raw = to_raw(value)
            in_range = low <= value <= high or raw in choices
            if not (in_range and type(raw) is int and raw_low <= raw <= raw_high):
                return _encode_cantools(frame_id, values)
            if is_intel:
                intel |= (raw & mask) << shift
            else:
                motorola |= (raw & mask) << shift
    except (ValueError, OverflowError, TypeError):  # NaN or infinity: cantools says what
        return _encode_cantools(frame_id, values)
    if not motorola:
        return bytearray(intel.to_bytes(layout.length, "little"))
    payload = int.from_bytes(intel.to_bytes(layout.length, "little"), "big") | motorola
    return bytearray(payload.to_bytes(layout.length, "big"))


def _encode_cantools(frame_id: int, signals: Mapping[str, Any]) -> bytearray:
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
