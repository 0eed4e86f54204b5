import contextlib
import math

import cantools
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from econav.errors import DecodeError
from econav.protocol.codec import (
    DBC,
    ENUM_SIGNALS,
    PROTECTED,
    CommandVerdict,
    DriveMode,
    FrameChecker,
    FrameEncoder,
    FrameId,
    WheelCommandEncoder,
    WheelCommandReceiver,
    database,
    decode,
)
from econav.protocol.e2e import E2EReceiver, E2EStatus, crc8_sae_j1850, protect
from econav.protocol.secoc import DEVELOPMENT_KEY, AuthStatus, FreshnessVerifier, compute_mac, key_from_env

KEY = DEVELOPMENT_KEY


def crc8_bitwise(data):
    """An independent, bit-by-bit CRC-8 SAE J1850 (poly 0x1D, init 0xFF, xorout 0xFF)."""
    crc = 0xFF
    for byte in data:
        for i in range(7, -1, -1):
            bit = (byte >> i) & 1
            top = (crc >> 7) & 1
            crc = ((crc << 1) & 0xFF) ^ (0x1D if top ^ bit else 0)
    return crc ^ 0xFF


def test_crc8_check_value_and_independent_implementation():
    assert crc8_sae_j1850(b"123456789") == 0x4B  # the catalogued check value of CRC-8/SAE-J1850
    for data in (b"", b"\x00", b"\xff\x10\x20", bytes(range(40))):
        assert crc8_sae_j1850(data) == crc8_bitwise(data)


# ---- golden frames: fixed byte vectors, worked out by hand from the DBC layout --------------
GOLDEN = [
    # GPS: Fix=1 at bit 12; PosX -7.5 m -> -7500 -> 0xFFE2B4 LE; PosY 3.25 m -> 3250 -> 0x000CB2 LE
    (FrameId.GPS_POSITION, {"Fix": 1, "PosX": -7.5, "PosY": 3.25}, "5c10b4e2ffb20c00"),
    # Heading 1.5708 rad -> 15708 = 0x3D5C
    (FrameId.COMPASS, {"Heading": 1.5708}, "e7005c3d"),
    # Bumper bit 12; 0.5 m -> 5000 = 0x1388; 2.0 m -> 20000 = 0x4E20
    (FrameId.RANGE, {"Bumper": 1, "RangeLeft": 0.5, "RangeRight": 2.0}, "2b108813204e"),
    # 12-bit speeds at 0.01 rad/s: 600 = 0x258, -600 = 0xDA8, 1, -1 = 0xFFF
    (
        FrameId.MOTOR_STATUS,
        {"SpeedFL": 6.0, "SpeedFR": -6.0, "SpeedRL": 0.01, "SpeedRR": -0.01},
        "e2005882da01f0ff",
    ),
    # SYNC: counter byte, then the full cycle index 263 = 0x107 LE, then the MAC (0 unsigned)
    (FrameId.SYNC, {"SyncCounter": 7, "Cycle": 263}, "0707010000000000"),
]


@pytest.mark.parametrize("frame_id, signals, golden", GOLDEN)
def test_golden_frames(frame_id, signals, golden):
    data = FrameEncoder().encode(frame_id, signals)
    assert data.hex() == golden
    if frame_id in PROTECTED:
        assert data[0] == crc8_bitwise(bytes([frame_id & 0xFF, frame_id >> 8]) + data[1:])
    decoded = decode(frame_id, bytes.fromhex(golden))
    for name, value in signals.items():
        assert decoded[name] == pytest.approx(value)


def test_golden_wheel_commands():
    enc = WheelCommandEncoder(key=KEY)
    first = enc.encode_command(DriveMode.ENABLE, 6.0, -3.0, cycle=1)
    second = enc.encode_command(DriveMode.STOP, 0.0, 0.0, cycle=2)
    assert first.hex() == "66106189dad1e202"
    assert second.hex() == "da21020000b5c940"
    # byte 1: counter 1 | freshness lsb 2 << 4; byte 2: mode 2 (stop); MAC over id|bytes 1..4|cycle 2
    assert second[5:8] == compute_mac(KEY, 0x100, second[1:5], 2)
    assert decode(FrameId.WHEEL_COMMAND, first)["RightSpeed"] == pytest.approx(-3.0)


def test_the_dbc_loads_with_cantools_and_documents_every_signal():
    db = cantools.database.load_string(DBC.read_text(), database_format="dbc")
    ids = {m.frame_id for m in db.messages}
    assert ids == {int(f) for f in FrameId}
    for m in db.messages:
        assert m.comment, m.name
        for s in m.signals:
            assert s.minimum is not None and s.maximum is not None, (m.name, s.name)
            if s.name not in (
                "E2E_CRC",
                "E2E_Counter",
                "FreshnessLsb",
                "Mac",
                "NmtState",
            ) and not m.name.startswith("DRIVER_DIAG"):
                assert s.comment or s.unit is not None, (m.name, s.name)
        if m.frame_id in PROTECTED:
            assert [s.name for s in m.signals][:2] == ["E2E_CRC", "E2E_Counter"]


# ---- property tests --------------------------------------------------------------------------
def signal_values(message):
    strategies = {}
    for s in message.signals:
        if s.name in ("E2E_CRC", "E2E_Counter", "FreshnessLsb", "Mac"):
            continue
        if (message.frame_id, s.name) in ENUM_SIGNALS:
            strategies[s.name] = st.sampled_from([int(v) for v in ENUM_SIGNALS[(message.frame_id, s.name)]])
        elif s.scale == 1 and s.offset == 0:
            strategies[s.name] = st.integers(int(s.minimum), int(s.maximum))
        else:
            strategies[s.name] = st.floats(float(s.minimum), float(s.maximum), allow_nan=False)
    return st.fixed_dictionaries(strategies)


@pytest.mark.parametrize("frame_id", [f for f in FrameId if f != FrameId.WHEEL_COMMAND])
@settings(max_examples=60, deadline=None)
@given(data=st.data())
def test_decode_encode_round_trip_within_resolution(frame_id, data):
    message = database().get_message_by_frame_id(frame_id)
    values = data.draw(signal_values(message))
    decoded = decode(frame_id, FrameEncoder().encode(frame_id, values))
    for s in message.signals:
        if s.name in values:
            assert abs(decoded[s.name] - values[s.name]) <= s.scale / 2 + 1e-9, s.name


@settings(max_examples=200, deadline=None)
@given(st.floats(-10.24, 10.23), st.floats(-10.24, 10.23), st.sampled_from(list(DriveMode)))
def test_wheel_command_round_trip(left, right, mode):
    data = WheelCommandEncoder(key=KEY).encode_command(mode, left, right, cycle=77)
    verdict, signals = WheelCommandReceiver(KEY).receive(data, now=77)
    assert verdict is CommandVerdict.ACCEPTED
    assert abs(signals["LeftSpeed"] - left) <= 0.005 + 1e-9
    assert abs(signals["RightSpeed"] - right) <= 0.005 + 1e-9
    assert signals["Mode"] == mode


@settings(max_examples=300, deadline=None)
@given(st.integers(0, 0x7FF), st.binary(max_size=8))
def test_arbitrary_bytes_never_crash_a_decoder(frame_id, payload):
    with contextlib.suppress(DecodeError):
        decode(frame_id, payload)
    rx = WheelCommandReceiver(KEY)
    verdict, _ = rx.receive(payload, now=1000, max_age=2)
    assert verdict is not CommandVerdict.ACCEPTED  # a random payload never authenticates
    checker = FrameChecker()
    for fid in PROTECTED:
        checker.check(fid, payload)


# ---- E2E receive checks ----------------------------------------------------------------------
def frames(n, frame_id=FrameId.COMPASS):
    enc = FrameEncoder()
    return [enc.encode(frame_id, {"Heading": 0.1 * i}) for i in range(n)]


def test_e2e_sequence_statuses():
    f = frames(20)
    rx = E2EReceiver(FrameId.COMPASS, 4)
    assert rx.check(f[0]) is E2EStatus.INITIAL
    assert rx.check(f[1]) is E2EStatus.OK
    assert rx.check(f[1]) is E2EStatus.REPEATED
    assert rx.check(f[3]) is E2EStatus.OK_SOME_LOST  # one lost
    assert rx.check(f[8]) is E2EStatus.WRONG_SEQUENCE  # jumped by 5 > 3
    assert rx.check(f[9]) is E2EStatus.OK  # re-synchronised
    bad = bytearray(f[10])
    bad[2] ^= 0x01
    assert rx.check(bad) is E2EStatus.BAD_CRC
    assert rx.check(f[10][:3]) is E2EStatus.BAD_LENGTH
    assert rx.counts["bad_crc"] == 1 and rx.counts["repeated"] == 1 and rx.counts["wrong_sequence"] == 1


def test_e2e_a_counter_that_steps_back_is_behind_and_loss_never_is():
    f = frames(40)
    rx = E2EReceiver(FrameId.COMPASS, 4)
    assert not rx.behind(f[0])  # nothing received yet
    rx.check(f[5])
    assert [rx.behind(f[i]) for i in (2, 3, 4, 5, 6, 8, 9)] == [True, True, True, False, False, False, False]
    rx.check(f[16])  # counter 1, after a wrap
    assert rx.behind(f[15]) and rx.behind(f[14]) and not rx.behind(f[17])
    assert rx.counts["ok"] + rx.counts["wrong_sequence"] == 1  # behind() moves no state, counts nothing


def test_e2e_counter_wraps_at_15():
    f = frames(40)
    rx = E2EReceiver(FrameId.COMPASS, 4)
    assert all(E2EStatus(rx.check(x)) in (E2EStatus.OK, E2EStatus.INITIAL) for x in f)
    assert [x[1] & 0x0F for x in f[13:17]] == [13, 14, 0, 1]


def test_payload_moved_to_another_id_fails_the_crc():
    data = FrameEncoder().encode(FrameId.COMPASS, {"Heading": 1.0})
    assert E2EReceiver(FrameId.COMPASS, 4).check(data) is E2EStatus.INITIAL
    assert E2EReceiver(0x1A3, 4).check(data) is E2EStatus.BAD_CRC
    with pytest.raises(ValueError):
        protect(0x100, bytearray(8), 15)


# ---- the motor driver's gate: E2E + SecOC ---------------------------------------------------
def test_forged_replayed_corrupted_and_jumped_commands_are_rejected_and_counted():
    enc = WheelCommandEncoder(key=KEY)
    rx = WheelCommandReceiver(KEY)
    good = [enc.encode_command(DriveMode.ENABLE, 3.0, 3.0, cycle=k) for k in range(30)]
    assert rx.receive(good[0], now=0)[0] is CommandVerdict.ACCEPTED
    assert rx.receive(good[1], now=1)[0] is CommandVerdict.ACCEPTED
    # replay: an exact copy of an earlier frame, and a repeat of the last one
    assert rx.receive(good[0], now=2)[0] is CommandVerdict.REPLAY
    assert rx.receive(good[1], now=2)[0] is CommandVerdict.REPLAY
    # forged: an attacker without the key changes the speed and fixes up the CRC
    forged = bytearray(good[2])
    forged[3] ^= 0x10
    protect(0x100, forged, forged[1] & 0x0F)
    assert rx.receive(forged, now=2)[0] is CommandVerdict.BAD_MAC
    # signed with another key
    other = WheelCommandEncoder(key=b"k" * 16)
    assert (
        rx.receive(other.encode_command(DriveMode.ENABLE, 3.0, 3.0, cycle=2), now=2)[0]
        is CommandVerdict.BAD_MAC
    )
    # corrupted on the wire
    corrupt = bytearray(good[2])
    corrupt[6] ^= 0x04
    assert rx.receive(corrupt, now=2)[0] is CommandVerdict.BAD_CRC
    assert rx.receive(good[2][:7], now=2)[0] is CommandVerdict.MALFORMED
    # genuine frames are still accepted after all that
    assert rx.receive(good[2], now=2)[0] is CommandVerdict.ACCEPTED
    # a counter jump beyond the limit (4 frames lost): fresh and authentic, E2E rejects once
    assert rx.receive(good[7], now=7)[0] is CommandVerdict.BAD_COUNTER
    assert rx.receive(good[8], now=8)[0] is CommandVerdict.ACCEPTED
    assert rx.counts == {"accepted": 4, "crc": 1, "counter": 1, "mac": 2, "replay": 2, "malformed": 1}


def test_freshness_is_the_cycle_index():
    enc = WheelCommandEncoder(key=KEY)

    def verify(v, cycle, now, max_age=0):
        frame = enc.encode_command(DriveMode.ENABLE, 1.0, 1.0, cycle=cycle)
        return v.verify(0x100, frame[1:5], frame[1] >> 4, frame[5:8], now, max_age)

    v = FreshnessVerifier(KEY)
    assert verify(v, 10, now=10) is AuthStatus.OK
    # lockstep: an answer to the previous SYNC arriving late is stale, not this cycle's command
    assert verify(v, 11, now=12) is AuthStatus.STALE
    assert verify(v, 12, now=12) is AuthStatus.OK
    # real time: answers up to max_age cycles old are accepted, in order
    assert verify(v, 13, now=15, max_age=2) is AuthStatus.OK
    assert verify(v, 13, now=15, max_age=2) is AuthStatus.REPLAY
    # long loss or a restarted sender never desynchronises: the cycle comes from SYNC
    assert verify(v, 5000, now=5000) is AuthStatus.OK
    # a frame recorded long ago is still recognised as a replay, within the look-back
    assert verify(v, 4950, now=5001) is AuthStatus.REPLAY
    # a command for a cycle that has not happened yet is not accepted
    assert verify(v, 5010, now=5002) is AuthStatus.BAD_MAC
    with pytest.raises(ValueError, match="32-bit"):
        enc.encode_command(DriveMode.ENABLE, 0.0, 0.0, cycle=-1)


def test_key_from_configuration():
    assert key_from_env({}) == DEVELOPMENT_KEY
    assert key_from_env({"ECONAV_CAN_KEY": "00" * 16}) == bytes(16)
    with pytest.raises(ValueError, match="hex"):
        key_from_env({"ECONAV_CAN_KEY": "zz"})
    with pytest.raises(ValueError, match="16 to 64 bytes"):
        key_from_env({"ECONAV_CAN_KEY": "00" * 4})


def test_decode_errors_name_the_frame():
    with pytest.raises(DecodeError, match="unknown frame id 0x123"):
        decode(0x123, b"\x00")
    with pytest.raises(DecodeError, match="0x1A1 must be 4 bytes, got 2"):
        decode(FrameId.COMPASS, b"\x00\x00")
    with pytest.raises(ValueError, match="0x1A1"):
        FrameEncoder().encode(FrameId.COMPASS, {"Heading": 9.0})
    assert math.isfinite(decode(FrameId.COMPASS, bytes(4))["Heading"])
