"""Any node can send any frame: what the controller, the driver and the sim make of hostile ones."""

import can
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_controller_loop import GOAL, FixedPolicy, Rover, command
from test_controller_loop import make as make_loop

from econav.controller.loop import LoopConfig, OnboardController, Status
from econav.errors import DecodeError
from econav.firmware_sim.motor_driver import MotorDriver
from econav.firmware_sim.rover_sim import RoverSim
from econav.firmware_sim.worldgen import make_world
from econav.protocol.codec import (
    DriveMode,
    DriverState,
    FrameEncoder,
    FrameId,
    NmtCommand,
    NmtState,
    NodeId,
    WheelCommandEncoder,
    decode,
    heartbeat_id,
)
from econav.protocol.e2e import protect
from econav.protocol.nmt import NmtReceiver, NmtVerdict, encode_nmt
from econav.protocol.secoc import DEVELOPMENT_KEY
from econav.protocol.sync import SyncStatus, SyncVerifier, encode_sync
from econav.protocol.timing import CONTROL_DT
from econav.protocol.vehicle import MAX_GROUND_SPEED

KEY = DEVELOPMENT_KEY
OTHER_KEY = b"\x13" * 16
FRAMES = st.tuples(
    st.one_of(
        st.sampled_from([int(f) for f in FrameId] + [0x701, 0x705, 0x710, 0x720]), st.integers(0, 0x7FF)
    ),
    st.binary(min_size=0, max_size=8),
)


# ---- decode ------------------------------------------------------------------------------------
def test_a_state_no_enum_has_is_refused_with_its_reason():
    with pytest.raises(DecodeError) as e:
        decode(0x710, b"\x01")  # a heartbeat with NMT state 1: no such state
    assert e.value.reason == "enum"
    state = {"State": 5, "FaultWatchdog": 0, "FaultOvercurrent": 0, "FaultUndervoltage": 0,
             "FaultNotOperational": 0, "FaultAuthentication": 0, "BusVoltage": 12, "Current": 1,
             "CommandAge": 20}  # fmt: skip
    data = bytearray(FrameEncoder().encode(FrameId.DRIVER_STATE, state))
    data[1] = (data[1] & 0x0F) | (6 << 4)  # State = 6, and a valid CRC over it
    protect(FrameId.DRIVER_STATE, data, data[1] & 0x0F)
    with pytest.raises(DecodeError) as e:
        decode(FrameId.DRIVER_STATE, bytes(data))
    assert e.value.reason == "range"


@settings(max_examples=400, deadline=None)
@given(FRAMES)
def test_decode_raises_only_decode_error(frame):
    fid, data = frame
    try:
        decode(fid, data)
    except DecodeError as e:
        assert e.reason in ("unknown_id", "length", "payload", "range", "enum")


# ---- SYNC ----------------------------------------------------------------------------------------
def test_sync_is_accepted_in_order_and_as_fast_as_time_passes():
    v = SyncVerifier(KEY)
    assert v.verify(encode_sync(KEY, 100), 0.0) == (SyncStatus.OK, 100)
    assert v.verify(encode_sync(KEY, 101), 0.02)[0] is SyncStatus.OK
    assert v.verify(encode_sync(KEY, 101), 0.03)[0] is SyncStatus.REPEAT
    assert v.verify(encode_sync(KEY, 90), 0.04)[0] is SyncStatus.OLD
    assert v.verify(encode_sync(OTHER_KEY, 102), 0.04)[0] is SyncStatus.BAD_MAC
    assert v.verify(encode_sync(KEY, 190), 0.04)[0] is SyncStatus.JUMP  # 89 cycles in 20 ms
    assert v.verify(encode_sync(KEY, 104), 0.04)[0] is SyncStatus.OK  # 101 + 1 + 1 period + 2 slack
    assert v.verify(encode_sync(KEY, 150), 0.04 + 45 * CONTROL_DT)[0] is SyncStatus.OK  # after a pause
    assert v.last == 150
    forged = bytearray(encode_sync(KEY, 151))
    forged[1] ^= 0x01  # cycle 150 with 151's MAC
    assert v.verify(bytes(forged), 1.5)[0] is SyncStatus.BAD_MAC
    assert v.verify(b"\x00" * 5, 1.5)[0] is SyncStatus.MALFORMED
    assert v.last == 150


def test_a_clock_that_really_jumped_is_followed_after_three_in_order_cycles():
    v = SyncVerifier(KEY)
    v.verify(encode_sync(KEY, 10), 0.0)
    statuses = [v.verify(encode_sync(KEY, 5000 + i), 0.02 * (i + 1))[0] for i in range(4)]
    assert statuses == [SyncStatus.JUMP, SyncStatus.JUMP, SyncStatus.RESYNC, SyncStatus.OK]
    assert v.last == 5003
    # a scattered burst of far cycles never resynchronises
    w = SyncVerifier(KEY)
    w.verify(encode_sync(KEY, 10), 0.0)
    assert {w.verify(encode_sync(KEY, c), 0.02)[0] for c in (900, 5000, 901 + 300)} == {SyncStatus.JUMP}


# ---- NMT -----------------------------------------------------------------------------------------
def test_nmt_acts_only_when_authentic_and_once():
    rx = NmtReceiver(KEY)
    good = encode_nmt(KEY, NmtCommand.STOP, 0x10, 42)
    assert rx.receive(good, now=42) == (NmtVerdict.ACCEPTED, (NmtCommand.STOP, 0x10))
    assert rx.receive(good, now=42)[0] is NmtVerdict.REPLAY
    assert rx.receive(encode_nmt(OTHER_KEY, NmtCommand.STOP, 0, 43), now=43)[0] is NmtVerdict.BAD_MAC
    unsigned = bytes([int(NmtCommand.STOP), 0, 0, 0, 0, 0, 0, 0])  # 000#0200...: the old frame
    assert rx.receive(unsigned, now=44)[0] is NmtVerdict.BAD_MAC
    assert rx.receive(b"\x02\x00", now=44)[0] is NmtVerdict.MALFORMED
    assert rx.counts == {"accepted": 1, "malformed": 1, "mac": 2, "replay": 1}


def test_a_forged_nmt_stop_leaves_the_driver_operational():
    d = MotorDriver(KEY)
    d.update(0.2, CONTROL_DT, [0.0] * 4, [0.0] * 4)  # booted: pre-operational
    assert d.on_nmt_frame(encode_nmt(KEY, NmtCommand.START, 0x10, 10), 0.2, 10) is NmtVerdict.ACCEPTED
    assert d.nmt == NmtState.OPERATIONAL
    for forged in (
        bytes([2, 0x10, 0, 0, 0, 0, 0, 0]),
        bytes([2, 0]),
        encode_nmt(OTHER_KEY, NmtCommand.STOP, 0, 11),
    ):
        d.on_nmt_frame(forged, 0.22, 11)
    assert d.nmt == NmtState.OPERATIONAL
    assert d.nmt_gate.counts["accepted"] == 1


# ---- the controller --------------------------------------------------------------------------------
def make(**cfg):
    c = OnboardController(FixedPolicy(0), KEY, LoopConfig(goal=GOAL, **cfg))
    return c, Rover(c)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(FRAMES, min_size=1, max_size=40))
def test_no_frame_crashes_the_controller(frames):
    c, rover = make()
    for _ in range(12):
        rover.step(0.3)
    for fid, data in frames:
        if fid == FrameId.SYNC:
            assert c.on_sync(data, 1.0) is None  # no forged SYNC is accepted
        else:
            c.receive(fid, data, rover.k)
    out = rover.step(0.3)
    assert command(out)[0] in tuple(DriveMode)
    assert c.energy >= 0 and c.path_length >= 0


def test_frames_that_impersonate_the_controller_are_counted():
    c, _ = make()
    forged = WheelCommandEncoder(key=OTHER_KEY).encode_command(DriveMode.ENABLE, 6, 6, 3)
    c.receive(FrameId.WHEEL_COMMAND, forged, 0)
    c.receive(FrameId.NMT_COMMAND, bytes(8), 0)
    c.receive(heartbeat_id(NodeId.CONTROLLER), b"\x05", 0)
    assert c.counters.rejected["impersonation"] == 3


def test_a_stopped_driver_is_restarted_and_never_reported_as_driving():
    c, rover = make()
    [rover.step(0.3) for _ in range(20)]
    assert c.status is Status.DRIVING
    rover.nmt, rover.driver_state = NmtState.STOPPED, DriverState.DISABLED  # someone stopped it
    outs = [rover.step(0.0) for _ in range(6)]
    assert c.status is Status.STOPPED and c.reason == "motor driver not operational (nmt stopped)"
    starts = [d for fid, d in outs[-1].frames if fid == FrameId.NMT_COMMAND]
    assert NmtReceiver(KEY).receive(starts[0], now=rover.k - 1)[1] == (NmtCommand.START, NodeId.DRIVER)
    rover.nmt, rover.driver_state = NmtState.OPERATIONAL, DriverState.ENABLED
    [rover.step(0.3) for _ in range(6)]
    assert c.status is Status.DRIVING


def test_repeated_authentication_faults_stop_the_rover_for_good():
    c, rover = make()
    [rover.step(0.3) for _ in range(20)]
    rover.driver_state, rover.faults = DriverState.FAULT, {"Authentication": 1}
    outs = [rover.step(0.0) for _ in range(60)]  # the first fault is reset within a second
    assert any(command(o)[0] is DriveMode.FAULT_RESET for o in outs)
    assert not c.attacked
    rover.driver_state, rover.faults = DriverState.ENABLED, {}
    [rover.step(0.3) for _ in range(10)]
    rover.driver_state, rover.faults = DriverState.FAULT, {"Authentication": 1}  # again, 1.4 s later
    outs = [rover.step(0.0) for _ in range(10)]
    assert c.attacked and c.status is Status.STOPPED and c.reason == "bus under attack"
    rover.driver_state, rover.faults = DriverState.ENABLED, {}
    outs += [rover.step(0.3) for _ in range(100)]
    assert all(command(o)[0] is DriveMode.STOP for o in outs[-100:])
    assert c.halted and outs[-1].telemetry["alarm"] == "bus under attack"


def test_wheel_speeds_no_rover_reaches_do_not_inflate_the_distance():
    c, rover = make()
    [rover.step(0.3) for _ in range(20)]
    before, k0 = c.travelled, rover.k
    enc = FrameEncoder()
    for _ in range(50):
        rover.step(0.0)
        c.receive(FrameId.MOTOR_STATUS, enc.encode(FrameId.MOTOR_STATUS, dict.fromkeys(
            ("SpeedFL", "SpeedFR", "SpeedRL", "SpeedRR"), 20.0)), rover.k)  # fmt: skip
    assert c.travelled - before <= MAX_GROUND_SPEED * (rover.k - k0) * CONTROL_DT + 1e-9


# ---- the driver and the sim ---------------------------------------------------------------------
@settings(max_examples=300, deadline=None)
@given(st.lists(st.binary(min_size=0, max_size=8), min_size=1, max_size=30))
def test_no_payload_crashes_the_driver_or_moves_it(payloads):
    d = MotorDriver(KEY)
    d.update(0.2, CONTROL_DT, [0.0] * 4, [0.0] * 4)
    for i, data in enumerate(payloads):
        d.on_wheel_command(data, 0.2, 10 + i)
        d.on_nmt_frame(data, 0.2, 10 + i)
    assert d.gate.counts["accepted"] == 0 and d.nmt_gate.counts["accepted"] == 0
    assert d.state == DriverState.PRE_OPERATIONAL and not d.target.any()


@pytest.fixture(scope="module")
def sim():
    bus = can.Bus(interface="virtual", channel="hostile", receive_own_messages=False)
    s = RoverSim(bus, make_world("desert"), KEY, lockstep=False)
    yield s
    s.close()
    bus.shutdown()


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.lists(st.tuples(st.integers(0, 0x1FFFFFFF), st.binary(max_size=8), st.booleans()), max_size=20))
def test_no_frame_crashes_the_sim(sim, frames):
    for fid, data, extended in frames:
        sim._handle(
            can.Message(arbitration_id=fid if extended else fid & 0x7FF, data=data, is_extended_id=extended)
        )
    assert sim.driver.gate.counts["accepted"] == 0


class TakeoverRover(Rover):
    """After each genuine frame of ``frame_id`` a forger sends its own with the next alive counter
    and a valid CRC, so the genuine one that follows is refused as a repeat."""

    def __init__(self, controller, frame_id, forged_signals, ahead=1):
        super().__init__(controller)
        self.frame_id, self.forged_signals = frame_id, forged_signals
        self.forger = FrameEncoder()
        self.ahead = ahead
        """How far past the genuine sender's last counter the forger's counter lies (1: its next)."""

    def send(self, fid, signals):
        super().send(fid, signals)
        if fid == self.frame_id and self.k >= 20:
            data = bytearray(self.forger.encode(fid, self.forged_signals))
            counter = (self.enc.counters[fid] + self.ahead) % 15  # 1: the genuine sender's next
            data[1] = (data[1] & 0xF0) | counter
            protect(fid, data, counter)
            self.c.receive(fid, bytes(data), self.k)


@pytest.mark.parametrize(
    ("frame_id", "signals"),
    [
        (FrameId.RANGE, {"Bumper": 1, "RangeLeft": 0.01, "RangeRight": 0.01}),
        (FrameId.GPS_POSITION, {"Fix": 1, "PosX": 6.9, "PosY": 1.0}),
        (FrameId.GPS_ALTITUDE, {"Satellites": 12, "Altitude": 50.0}),
    ],
    ids=["bumper", "gps", "altitude"],
)
def test_a_forger_who_wins_the_counter_race_stops_the_rover_saying_why(frame_id, signals):
    c = OnboardController(FixedPolicy(0), KEY, LoopConfig(goal=GOAL))
    rover = TakeoverRover(c, frame_id, signals)
    [rover.step(0.3) for _ in range(80)]
    assert c.attacked and c.reason == "bus under attack"
    assert c.status is Status.STOPPED  # not a collision, not a goal
    assert c.energy < 1.0


@pytest.mark.parametrize("corrupt", [bytes(6), bytes(3)], ids=["bad_crc", "bad_length"])
def test_corrupt_range_frames_every_cycle_do_not_blind_the_bumper(corrupt):
    # a frame refused for its CRC or its length is never used: it cannot reset the contact count
    c, _, rover = make_loop(action=0)
    [rover.step(0.3) for _ in range(20)]
    rover.bumper = 1
    for _ in range(5):
        c.receive(FrameId.RANGE, corrupt, rover.k)
        rover.step(0.0)
    assert c.status is Status.COLLISION and c.reason == "bumper contact"
    assert sum(c.counters.rejected.values()) >= 5


def test_heartbeats_that_contradict_the_drivers_state_are_forged():
    c, rover = make()
    [rover.step(0.3) for _ in range(20)]
    for _ in range(2):
        c.receive(heartbeat_id(NodeId.DRIVER), bytes([int(NmtState.STOPPED)]), rover.k)
        rover.step(0.3)
    assert c.status is Status.DRIVING  # the driver said "enabled": the heartbeat is not believed
    for _ in range(3):
        c.receive(heartbeat_id(NodeId.DRIVER), bytes([int(NmtState.STOPPED)]), rover.k)
        rover.step(0.3)
    assert c.attacked and c.reason == "bus under attack"
    assert c.counters.rejected["heartbeat_contradicts_state"] == 5


def test_a_false_driver_fault_every_half_second_is_caught():
    faults = {"FaultWatchdog": 0, "FaultOvercurrent": 1, "FaultUndervoltage": 0, "FaultNotOperational": 0,
              "FaultAuthentication": 0}  # fmt: skip
    state = {"State": int(DriverState.FAULT), **faults, "BusVoltage": 12, "Current": 1, "CommandAge": 20}
    c = OnboardController(FixedPolicy(0), KEY, LoopConfig(goal=GOAL))
    rover = TakeoverRover(c, FrameId.DRIVER_STATE, state)
    rover.hb_every = 25  # the forger follows one genuine DRIVER_STATE in every 25 cycles
    [rover.step(0.3) for _ in range(120)]
    assert c.attacked and c.reason == "bus under attack"


GREEDY = {"State": int(DriverState.ENABLED), "FaultWatchdog": 0, "FaultOvercurrent": 0,
          "FaultUndervoltage": 0, "FaultNotOperational": 0, "FaultAuthentication": 0,
          "BusVoltage": 12.0, "Current": 9.0, "CommandAge": 20}  # fmt: skip
"""A DRIVER_STATE a forger might send to inflate the battery ledger, plausible on its face."""


@pytest.mark.parametrize("ahead", [2, 3])
def test_a_forger_who_jumps_the_counter_ahead_is_caught_by_the_genuine_frame_stepping_back(ahead):
    # the genuine next frame is refused (wrong sequence) whatever the forger's counter; that it
    # steps back behind the forger's is what gives the second sender away
    c = OnboardController(FixedPolicy(0), KEY, LoopConfig(goal=GOAL))
    rover = TakeoverRover(c, FrameId.DRIVER_STATE, GREEDY, ahead=ahead)
    [rover.step(0.3) for _ in range(80)]
    assert c.attacked and c.reason == "bus under attack"
    assert c.status is Status.STOPPED
    assert c.counters.rejected["wrong_sequence"] >= 3
    forged = c.counters.rejected["wrong_sequence"] + c.counters.rejected.get("resync_forged", 0)
    assert c.battery.forged == forged  # the ledger knows it was fed


@pytest.mark.parametrize(
    ("change", "why"),
    [({"BusVoltage": 25.5}, "implausible_voltage"), ({"Current": 655.35}, "implausible_current")],
)
def test_a_driver_state_no_pack_or_driver_can_report_is_a_forgery(change, why):
    c, _, rover = make_loop()
    [rover.step(0.3) for _ in range(20)]
    before = c.battery.energy_j
    forged = FrameEncoder().encode(FrameId.DRIVER_STATE, {**GREEDY, **change})
    c.receive(FrameId.DRIVER_STATE, forged, rover.k)
    assert c.counters.rejected[why] == 1
    rover.step(0.3)
    assert c.battery.energy_j - before < 1.0  # the genuine 12 W for a cycle, not kilowatts
    for _ in range(2):
        c.receive(FrameId.DRIVER_STATE, forged, rover.k)
        rover.step(0.3)
    assert c.attacked and c.reason == "bus under attack"


def test_an_overcurrent_the_driver_reports_with_its_fault_is_believed():
    c, _, rover = make_loop()
    rover.faults = {"Overcurrent": 1}
    rover.driver_state = DriverState.FAULT
    [rover.step(0.0) for _ in range(10)]
    state = {**GREEDY, "State": int(DriverState.FAULT), "FaultOvercurrent": 1, "Current": 15.0}
    c.receive(FrameId.DRIVER_STATE, rover.enc.encode(FrameId.DRIVER_STATE, state), rover.k)
    assert c.counters.rejected == {}
    assert c.battery.readings > 0 and c.battery.power_w == pytest.approx(12.0 * 15.0)


def test_an_overcurrent_beyond_the_drivers_current_sense_is_forged_even_with_its_fault():
    c, _, rover = make_loop()
    [rover.step(0.3) for _ in range(20)]
    state = {**GREEDY, "State": int(DriverState.FAULT), "FaultOvercurrent": 1, "Current": 655.35}
    c.receive(FrameId.DRIVER_STATE, rover.enc.encode(FrameId.DRIVER_STATE, state), rover.k)
    assert c.counters.rejected == {"implausible_current": 1} and c.battery.forged == 1


def test_a_burst_that_walks_the_alive_counter_round_is_caught():
    # every counter value in one cycle with plausible values: the genuine next frame would then
    # look like a normal step forward; more frames of one id than a sender sends give it away
    c, _, rover = make_loop()
    [rover.step(0.3) for _ in range(20)]
    forger = rover.enc  # the forger predicts the counters: it shares the genuine sequence
    for _ in range(3):
        for _ in range(14):
            c.receive(FrameId.DRIVER_STATE, forger.encode(FrameId.DRIVER_STATE, GREEDY), rover.k)
        rover.step(0.3)
    assert c.counters.rejected["too_many_frames"] >= 3
    assert c.attacked and c.reason == "bus under attack"
    assert c.battery.forged >= 3


def test_a_fault_that_clears_without_the_controllers_reset_is_forged():
    c, _, rover = make_loop()
    [rover.step(0.3) for _ in range(20)]
    fault = {**GREEDY, "State": int(DriverState.FAULT), "FaultOvercurrent": 1, "Current": 11.0}
    c.receive(FrameId.DRIVER_STATE, rover.enc.encode(FrameId.DRIVER_STATE, fault), rover.k)
    assert c.sensors.driver_state == DriverState.FAULT  # one frame: believed, the rover stops
    [rover.step(0.3) for _ in range(30)]  # the genuine driver says "enabled" without a reset
    assert c.counters.rejected == {"fault_cleared_unasked": 1} and c.battery.forged == 1
    assert c.status is Status.DRIVING and not c.attacked  # believed again at once


def test_a_genuine_fault_is_reset_and_driven_on_without_a_forgery():
    c, _, rover = make_loop()
    [rover.step(0.3) for _ in range(20)]
    rover.driver_state, rover.faults = DriverState.FAULT, {"Watchdog": 1}
    outs = [rover.step(0.0) for _ in range(10)]
    assert any(command(o)[0] is DriveMode.FAULT_RESET for o in outs)
    rover.driver_state, rover.faults = DriverState.DISABLED, {}
    [rover.step(0.3) for _ in range(10)]
    rover.driver_state = DriverState.ENABLED
    [rover.step(0.3) for _ in range(10)]
    assert c.status is Status.DRIVING and c.counters.rejected == {} and c.battery.forged == 0


@pytest.mark.parametrize("jump", [4, 7, 11])
def test_a_forger_that_jumps_the_alive_counter_to_take_over_an_id_is_caught(jump):
    # after each genuine RANGE frame (counter g) the forger sends g + jump, which re-syncs the
    # receiver, and g + jump + 1 in sequence with a phantom obstacle; the genuine g + 1 then
    # re-syncs again. Loss re-syncs only after 4 frames lost in a row, never twice in a cycle
    from econav.protocol.codec import FrameEncoder

    c, _, rover = make_loop()
    [rover.step(0.3) for _ in range(20)]
    forger, send = FrameEncoder(), rover.send

    def send_and_forge(fid, signals):
        send(fid, signals)
        if fid == FrameId.RANGE:
            g = rover.enc.counters[fid]
            for counter in ((g + jump) % 15, (g + jump + 1) % 15):
                forger.counters[fid] = (counter - 1) % 15
                phantom = {"Bumper": 0, "RangeLeft": 0.7, "RangeRight": 0.7}
                c.receive(fid, forger.encode(fid, phantom), rover.k)

    rover.send = send_and_forge
    [rover.step(0.3) for _ in range(5)]
    assert c.counters.rejected.get("resync_forged", 0) >= 3
    assert c.attacked and c.reason == "bus under attack"


def test_loss_alone_never_counts_as_a_resync_forgery():
    # 4 frames lost in a row, now and then: a re-sync each time, one frame per cycle, no forgery
    c, _, rover = make_loop()
    send = rover.send

    def lossy(fid, signals):
        if fid in (FrameId.RANGE, FrameId.COMPASS) and rover.k % 50 < 5:
            rover.enc.encode(fid, signals)  # sent, and lost on the bus: the counter moves on
            return
        send(fid, signals)

    rover.send = lossy
    for _ in range(400):
        rover.step(0.3)
    assert c.counters.rejected.get("wrong_sequence", 0) >= 6
    assert "resync_forged" not in c.counters.rejected and not c.attacked
