"""The codec's bit layouts against cantools: every frame of the DBC, every signal.

decode() and the encoders read and write bits through layouts derived from cantools' Database
at first use (protocol/codec.py, FrameLayout). Here they are held to cantools itself: decoded
values equal to ``Database.decode_message(decode_choices=False)`` (with the DBC range and enum
checks decode adds, written out again below), encoded bytes equal to ``Message.encode(strict=True)``,
and every refusal (length, unknown id, range, enum, a missing or unknown signal, NaN) the same
exception with the same message. A layout that is wrong by one bit fails these checks (see
test_a_wrong_layout_is_caught).
"""

import dataclasses
import math
import random

import cantools
import numpy as np
import pytest

from econav.errors import DecodeError
from econav.protocol import codec
from econav.protocol.codec import (
    ENUM_SIGNALS,
    PROTECTED,
    DriveMode,
    FrameEncoder,
    FrameId,
    WheelCommandEncoder,
    database,
    decode,
    frame_layout,
    frame_layouts,
)
from econav.protocol.e2e import protect
from econav.protocol.secoc import DEVELOPMENT_KEY, compute_mac

DB = database()
MESSAGES = sorted(DB.messages, key=lambda m: m.frame_id)
IDS = [pytest.param(m.frame_id, id=m.name) for m in MESSAGES]
RANDOM_PAYLOADS = 3000
"""Random payloads per frame (seeded)."""


# ---- the oracle: cantools plus the checks decode() documents ---------------------------------
def reference_decode(db, frame_id, data):
    """What decode() must return or raise, from cantools' own decode_message."""
    try:
        msg = db.get_message_by_frame_id(frame_id)
    except KeyError:
        raise DecodeError(f"unknown frame id 0x{frame_id:03X}", "unknown_id") from None
    if len(data) != msg.length:
        raise DecodeError(f"frame 0x{frame_id:03X} must be {msg.length} bytes, got {len(data)}", "length")
    try:
        values = db.decode_message(frame_id, bytes(data), decode_choices=False, scaling=True)
    except Exception as e:
        raise DecodeError(f"frame 0x{frame_id:03X}: {e}") from e
    out = {k: float(v) for k, v in values.items()}
    for sig in msg.signals:
        if sig.minimum is None or sig.maximum is None:
            continue
        half = abs(float(sig.scale)) / 2
        low, high = float(sig.minimum) - half, float(sig.maximum) + half
        if not low <= out[sig.name] <= high:
            raise DecodeError(
                f"frame 0x{frame_id:03X} {sig.name} {out[sig.name]:g} outside [{low:g}, {high:g}]", "range"
            )
    for (fid, name), kind in ENUM_SIGNALS.items():
        if fid == frame_id and int(out[name]) not in kind._value2member_map_:
            raise DecodeError(f"frame 0x{frame_id:03X} {name} {out[name]:g} is no {kind.__name__}", "enum")
    return out


def outcome(fn, *args):
    """A call's result, or its exception as (type, message, reason) so two can be compared."""
    try:
        return ("ok", fn(*args))
    except Exception as e:
        return ("raised", type(e), str(e), getattr(e, "reason", None))


def same(a, b):
    """Equal outcomes; decoded values equal bit for bit and in the same signal order."""
    if a[0] == "ok" and b[0] == "ok" and isinstance(a[1], dict):
        return list(a[1].items()) == list(b[1].items()) and all(
            math.copysign(1, x) == math.copysign(1, y)
            for x, y in zip(a[1].values(), b[1].values(), strict=True)
        )
    return a == b


def payloads(msg, rng):
    """Payloads of a frame: all zeros, all ones, seeded random bytes, and for every signal its
    raw extremes (0, 1, all ones, both sides of the sign bit) over random other bits."""
    n = msg.length
    yield bytes(n)
    yield b"\xff" * n
    for _ in range(RANDOM_PAYLOADS):
        yield bytes(rng.getrandbits(8) for _ in range(n))
    layout = frame_layout(msg)
    assert layout is not None
    for sig in layout.signals:
        mask = (1 << sig.length) - 1
        for raw in {0, 1, mask, mask >> 1, (mask >> 1) + 1, rng.getrandbits(sig.length)}:
            for background in (0, rng.getrandbits(8 * n)):
                order = "little" if sig.intel else "big"
                word = int.from_bytes(background.to_bytes(n, "little"), order)
                word = (word & ~(mask << sig.shift)) | (raw << sig.shift)
                yield word.to_bytes(n, order)


def decode_mismatches(db, decode_fn, msg, seed=0):
    rng = random.Random(seed)
    bad = []
    for data in payloads(msg, rng):
        got, want = outcome(decode_fn, msg.frame_id, data), outcome(reference_decode, db, msg.frame_id, data)
        if not same(got, want):
            bad.append((data.hex(), got, want))
    return bad


# ---- decode ----------------------------------------------------------------------------------
def test_every_frame_of_the_dbc_has_a_layout():
    """decode() and the encoders must not quietly fall back to cantools for a DBC frame."""
    assert sorted(frame_layouts()) == [m.frame_id for m in MESSAGES]
    for msg in MESSAGES:
        layout = frame_layouts()[msg.frame_id]
        assert [s.name for s in layout.signals] == [s.name for s in msg.signals]
        assert layout.length == msg.length


@pytest.mark.parametrize("frame_id", IDS)
def test_decode_equals_cantools_on_every_payload(frame_id):
    msg = DB.get_message_by_frame_id(frame_id)
    assert decode_mismatches(DB, decode, msg) == []


@pytest.mark.parametrize("frame_id", IDS)
def test_decode_refuses_a_wrong_length_as_before(frame_id):
    n = DB.get_message_by_frame_id(frame_id).length
    for length in sorted({0, n - 1, n + 1, 8, 9, 64} - {n}):
        data = bytes(range(length))
        got, want = outcome(decode, frame_id, data), outcome(reference_decode, DB, frame_id, data)
        assert got == want and got[3] == "length"


@pytest.mark.parametrize("frame_id", [0x7FF, 0x123, 0x181, 0x800, 0x80000100, -1, 1 << 32, 0x100 + (1 << 40)])
def test_decode_refuses_an_unknown_id_as_before(frame_id):
    got, want = outcome(decode, frame_id, bytes(8)), outcome(reference_decode, DB, frame_id, bytes(8))
    assert got == want and got[3] == "unknown_id"


@pytest.mark.parametrize("kind", [bytearray, memoryview, list, str])
def test_decode_takes_other_payload_types_as_before(kind):
    data = FrameEncoder().encode(FrameId.RANGE, {"Bumper": 1, "RangeLeft": 0.5, "RangeRight": 2.0})
    payload = "x" * len(data) if kind is str else kind(data)
    assert same(
        outcome(decode, FrameId.RANGE, payload), outcome(codec._decode_cantools, FrameId.RANGE, payload)
    )


# ---- encode ----------------------------------------------------------------------------------
def physical_values(sig, rng):
    """A signal's DBC minimum and maximum, zero and the middle when in range, seeded random
    values in range, and the physical value of random raw bit patterns (often out of range)."""
    low, high = sig.minimum, sig.maximum
    out = [low, high, (low + high) / 2, *(rng.uniform(low, high) for _ in range(8))]
    if low <= 0 <= high:
        out.append(0)
    if sig.scale == 1 and sig.offset == 0:
        out += [int(low), int(high), int(rng.uniform(low, high))]
    bits = sig.length
    for _ in range(4):
        raw = rng.getrandbits(bits) - (1 << (bits - 1) if sig.is_signed else 0)
        out.append(raw * sig.scale + sig.offset)
    return out


def reference_encode(frame_id, values):
    """What the codec's raw encoder must give: cantools' strict encode of the filled-in values."""
    msg = DB.get_message_by_frame_id(frame_id)
    values = dict(values)
    if frame_id in PROTECTED:
        values.setdefault("E2E_CRC", 0)
        values.setdefault("E2E_Counter", 0)
    for name in ("FreshnessLsb", "Mac"):
        if any(s.name == name for s in msg.signals):
            values.setdefault(name, 0)
    return bytearray(msg.encode(values, scaling=True, strict=True))


def encode_cases(msg, rng):
    """Signal value sets of a frame: each signal swept over physical_values() with the others at
    a random in-range value, then whole random sets."""
    sigs = msg.signals

    def base():
        return {s.name: rng.uniform(s.minimum, s.maximum) if s.scale != 1 else rng.randint(
            int(s.minimum), int(s.maximum)) for s in sigs}  # fmt: skip

    for sig in sigs:
        for value in physical_values(sig, rng):
            values = base()
            values[sig.name] = value
            yield values
    for _ in range(200):
        yield base()


@pytest.mark.parametrize("frame_id", IDS)
def test_encode_equals_cantools_on_every_signal(frame_id):
    msg = DB.get_message_by_frame_id(frame_id)
    rng = random.Random(frame_id)
    bad = []
    n = 0
    for values in encode_cases(msg, rng):
        got, want = outcome(codec._encode_raw, frame_id, values), outcome(reference_encode, frame_id, values)
        n += got[0] == "ok"
        if got != want:
            bad.append((values, got, want))
    assert bad == []
    assert n > 100  # most cases encode: the comparison is over bytes, not only over refusals


@pytest.mark.parametrize("frame_id", IDS)
def test_frame_encoder_equals_cantools_then_e2e(frame_id):
    """FrameEncoder.encode: cantools' bytes, then counter and CRC for a protected frame."""
    msg = DB.get_message_by_frame_id(frame_id)
    rng = random.Random(frame_id + 1)
    enc = FrameEncoder()
    counter = -1
    for values in list(encode_cases(msg, rng))[:300]:
        try:
            want = reference_encode(frame_id, values)
        except Exception as e:
            with pytest.raises(ValueError) as got:
                enc.encode(frame_id, values)
            assert str(got.value) == f"frame 0x{frame_id:03X}: {e}"
            continue
        if frame_id in PROTECTED:
            counter = (counter + 1) % 15
            protect(frame_id, want, counter)
        assert enc.encode(frame_id, values) == bytes(want)


BAD_VALUES = [
    ("nan", math.nan),
    ("inf", math.inf),
    ("-inf", -math.inf),
    ("string", "enable"),
    ("unknown choice", "fly"),
    ("numpy int", np.int64(1)),
    ("numpy float", np.float64(0.5)),
    ("bool", True),
    ("none", None),
    ("huge", 1e300),
]


@pytest.mark.parametrize("frame_id", IDS)
@pytest.mark.parametrize(("label", "bad"), BAD_VALUES, ids=[b[0] for b in BAD_VALUES])
def test_odd_values_encode_or_fail_as_cantools_does(frame_id, label, bad):
    msg = DB.get_message_by_frame_id(frame_id)
    rng = random.Random(0)
    base = next(iter(encode_cases(msg, rng)))
    for sig in msg.signals:
        values = dict(base, **{sig.name: bad})
        assert outcome(codec._encode_raw, frame_id, values) == outcome(reference_encode, frame_id, values)


@pytest.mark.parametrize("frame_id", IDS)
def test_missing_extra_and_out_of_range_signals_are_refused_as_cantools_does(frame_id):
    msg = DB.get_message_by_frame_id(frame_id)
    rng = random.Random(2)
    base = next(iter(encode_cases(msg, rng)))
    cases = [dict(base, Bogus=1)]
    for sig in msg.signals:
        cases.append({k: v for k, v in base.items() if k != sig.name})
        step = abs(sig.scale)
        cases.append(dict(base, **{sig.name: sig.minimum - step}))
        cases.append(dict(base, **{sig.name: sig.maximum + step}))
        cases.append(dict(base, **{sig.name: sig.minimum - step * 1e-7}))  # within cantools' tolerance
    for values in cases:
        assert outcome(codec._encode_raw, frame_id, values) == outcome(reference_encode, frame_id, values)
        got, want = outcome(FrameEncoder().encode, frame_id, values), None
        try:
            data = reference_encode(frame_id, values)
        except Exception as e:
            want = ("raised", ValueError, f"frame 0x{frame_id:03X}: {e}", None)
        else:
            if frame_id in PROTECTED:
                protect(frame_id, data, 0)
            want = ("ok", bytes(data))
        assert got == want


def test_unknown_frame_ids_are_refused_by_the_encoder_as_before():
    for frame_id in (0x7FF, 0x123, -1, 0x80000100):
        with pytest.raises(ValueError, match="unknown frame id"):
            FrameEncoder().encode(frame_id, {})


def test_wheel_commands_equal_cantools_counter_mac_and_crc():
    """WheelCommandEncoder: cantools' bytes, the counter, the MAC over bytes 1..4, then the CRC."""
    enc = WheelCommandEncoder(key=DEVELOPMENT_KEY)
    rng = random.Random(3)
    for i in range(500):
        mode = rng.choice(list(DriveMode))
        left, right = rng.uniform(-10.24, 10.23), rng.choice([rng.uniform(-10.24, 10.23), 0.0, 6.0, -6.0])
        cycle = rng.choice([i, rng.getrandbits(32), 0, (1 << 32) - 1])
        want = reference_encode(
            FrameId.WHEEL_COMMAND,
            {"Mode": int(mode), "LeftSpeed": left, "RightSpeed": right, "FreshnessLsb": cycle & 0xF},
        )
        want[1] = (want[1] & 0xF0) | (i % 15)
        want[5:8] = compute_mac(DEVELOPMENT_KEY, FrameId.WHEEL_COMMAND, want[1:5], cycle)
        protect(FrameId.WHEEL_COMMAND, want, i % 15)
        assert enc.encode_command(mode, left, right, cycle) == bytes(want)
    msg = 'Expected signal "LeftSpeed" value greater than or equal to -10.24'
    with pytest.raises(cantools.database.errors.EncodeError, match=msg):
        enc.encode_command(DriveMode.ENABLE, -10.3, 0.0, 1)


# ---- layouts beyond this DBC: Motorola order, offsets, integer scales, what falls back -------
SYNTHETIC = """VERSION ""
NS_ :
BS_:
BU_: A B
BO_ 1300 MOTOROLA: 8 A
 SG_ Word : 7|16@0+ (1,0) [0|65535] "" B
 SG_ Signed : 23|12@0- (0.5,-3) [-1027|1020.5] "" B
 SG_ Odd : 27|5@0+ (4,8) [8|132] "" B
 SG_ Intel : 40|10@1- (0.25,0) [-128|127.75] "" B
 SG_ Wide : 33|4@1+ (1,0) [0|20] "" B
 SG_ Tail : 61|3@1+ (1,0) [0|7] "" B
BO_ 1301 FLOATS: 8 A
 SG_ Value : 0|32@1- (1,0) [-1000|1000] "" B
BO_ 1302 MUX: 8 A
 SG_ Sel M : 0|8@1+ (1,0) [0|255] "" B
 SG_ A m0 : 8|8@1+ (1,0) [0|255] "" B
 SG_ B m1 : 8|8@1+ (1,0) [0|255] "" B
SIG_VALTYPE_ 1301 Value : 1;
"""


@pytest.fixture
def synthetic(monkeypatch):
    db = cantools.database.load_string(SYNTHETIC, database_format="dbc")
    layouts = {m.frame_id: lay for m in db.messages if (lay := frame_layout(m)) is not None}
    monkeypatch.setattr(codec, "frame_layouts", lambda: layouts)
    monkeypatch.setattr(codec, "database", lambda: db)
    monkeypatch.setattr(codec, "_limits", lambda fid: codec._message_limits(db.get_message_by_frame_id(fid)))
    return db, layouts


def test_a_synthetic_dbc_with_motorola_signals_and_offsets_decodes_and_encodes_as_cantools(synthetic):
    db, layouts = synthetic
    assert sorted(layouts) == [1300]  # the float and the multiplexed frame go to cantools
    msg = db.get_message_by_name("MOTOROLA")
    assert decode_mismatches(db, decode, msg) == []
    rng = random.Random(5)
    for _ in range(2000):
        values = {
            s.name: rng.choice([s.minimum, s.maximum, rng.uniform(s.minimum, s.maximum)]) for s in msg.signals
        }
        values["Word"], values["Tail"] = rng.randint(0, 65535), rng.randint(0, 7)
        values["Wide"] = rng.randint(0, 20)  # the DBC allows more than its 4 bits hold: cantools refuses
        got = outcome(codec._encode_raw, msg.frame_id, values)
        want = outcome(lambda v: bytearray(msg.encode(v, scaling=True, strict=True)), values)
        assert got == want


def test_frames_without_a_layout_still_decode_through_cantools(synthetic):
    db, _ = synthetic
    data = bytes(db.get_message_by_name("FLOATS").encode({"Value": 12.5}))
    assert decode(1301, data) == {"Value": 12.5}
    assert codec._encode_raw(1301, {"Value": -3.0}) == bytearray(
        db.get_message_by_name("FLOATS").encode({"Value": -3.0})
    )


# ---- the checks can fail -----------------------------------------------------------------------
def test_a_wrong_layout_is_caught():
    """One signal read one bit off, as unsigned, at a wrong scale or with a wrong range: the
    comparison with cantools finds it (so the tests above would)."""
    msg = DB.get_message_by_frame_id(FrameId.MOTOR_STATUS)
    layout = frame_layout(msg)
    speed = layout.signals[2]
    values = {"SpeedFL": 1.0, "SpeedFR": -2.5, "SpeedRL": 3.0, "SpeedRR": 0.0}
    for wrong, encodes_wrong in (
        (dataclasses.replace(speed, shift=speed.shift + 1), True),
        (dataclasses.replace(speed, signed=False), False),  # a positive value encodes alike
        (dataclasses.replace(speed, scale=0.02), False),  # the encoder scales with cantools' conversion
        (dataclasses.replace(speed, limits=(-20.0, 20.0)), False),
    ):
        signals = tuple(wrong if s is speed else s for s in layout.signals)
        layouts = {**frame_layouts(), FrameId.MOTOR_STATUS: dataclasses.replace(layout, signals=signals)}
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(codec, "frame_layouts", lambda layouts=layouts: layouts)
            assert decode_mismatches(DB, decode, msg) != []
            encoded = codec._encode_raw(FrameId.MOTOR_STATUS, values)
            assert (encoded != reference_encode(FrameId.MOTOR_STATUS, values)) is encodes_wrong
