"""The SIL's watchdog-trip check (econav/sil/checks.py) times the trip from the last command the
motor driver accepted, not from the last wheel-command frame on the bus: forged and replayed
commands after it are refused, do not feed the watchdog, and must not hide or fake a trip."""

from __future__ import annotations

from econav.protocol.codec import DriveMode, FrameEncoder, FrameId, WheelCommandEncoder, database
from econav.sil.checks import _watchdog_trip_cycles

KEY = b"\x01" * 16


def bus(forgers_after_the_last: bool) -> tuple[list[tuple[int, bytes]], bytes]:
    """Five genuine commands, one per SYNC, then eleven SYNCs without one and a DRIVER_STATE with
    FaultWatchdog after the tenth; with ``forgers_after_the_last`` a replay of the last genuine
    command and a wrongly signed one follow every SYNC."""
    genuine, wrong = WheelCommandEncoder(key=KEY), WheelCommandEncoder(key=b"\x13" * 16)
    layout = database().get_message_by_frame_id(FrameId.DRIVER_STATE)
    fault = {sig.name: 0 for sig in layout.signals if not sig.name.startswith("E2E")}
    fault.update(State=5, FaultWatchdog=1)
    frames: list[tuple[int, bytes]] = []
    last = b""
    for k in range(16):
        frames.append((FrameId.SYNC, bytes(8)))  # counted, not decoded, by the check
        if k < 5:
            last = genuine.encode_command(DriveMode.ENABLE, 2.0, 2.0, k)
            frames.append((FrameId.WHEEL_COMMAND, last))
        elif forgers_after_the_last:
            frames.append((FrameId.WHEEL_COMMAND, last))
            frames.append((FrameId.WHEEL_COMMAND, wrong.encode_command(DriveMode.ENABLE, 6.0, -6.0, k)))
        if k == 14:
            frames.append((FrameId.DRIVER_STATE, FrameEncoder().encode(FrameId.DRIVER_STATE, fault)))
    return frames, last


def test_the_trip_is_timed_from_the_last_accepted_command():
    frames, last = bus(forgers_after_the_last=False)
    assert _watchdog_trip_cycles(frames, last) == (10, "")


def test_forgeries_after_the_last_accepted_command_do_not_move_the_mark():
    frames, last = bus(forgers_after_the_last=True)
    assert _watchdog_trip_cycles(frames, last) == (10, "")
    # the last wheel-command frame on the bus is a forgery, after which no trip follows (timed from
    # it, the trip would read "never raised")
    last_frame = max(i for i, (fid, _) in enumerate(frames) if fid == FrameId.WHEEL_COMMAND)
    assert frames[last_frame][1] != last
    assert all(fid != FrameId.DRIVER_STATE for fid, _ in frames[last_frame + 1 :])


def test_a_trip_it_cannot_time_says_why():
    frames, last = bus(forgers_after_the_last=False)
    assert _watchdog_trip_cycles(frames, None) == (None, "not timed: the driver accepted no wheel command "
                                                          "(or the sim left no summary)")  # fmt: skip
    cycles, why = _watchdog_trip_cycles([f for f in frames if f[1] != last], last)
    assert cycles is None and "not in the CAN log" in why
    untripped = [f for f in frames if f[0] != FrameId.DRIVER_STATE]
    assert _watchdog_trip_cycles(untripped, last) == (None, "never raised after the last accepted command")
