import numpy as np
import pytest

from econav.firmware_sim.motor_driver import DriverParams, MotorDriver
from econav.firmware_sim.power import PIONEER_POWERTRAIN, PowertrainParams, bus_power
from econav.protocol.codec import (
    CommandVerdict,
    DriveMode,
    DriverState,
    NmtCommand,
    NmtState,
    WheelCommandEncoder,
)
from econav.protocol.secoc import DEVELOPMENT_KEY
from econav.protocol.timing import CONTROL_DT

KEY = DEVELOPMENT_KEY
NO_TORQUE = np.zeros(4)
AT_REST = np.zeros(4)


class Bench:
    """A driver on the bench: commands and time stepped by hand."""

    def __init__(self, params=None):
        self.d = MotorDriver(KEY, params or DriverParams())
        self.enc = WheelCommandEncoder(key=KEY)
        self.k = 0

    @property
    def t(self):
        return self.k * CONTROL_DT

    def tick(self, n=1, torques=NO_TORQUE, speeds=AT_REST):
        out = None
        for _ in range(n):
            self.k += 1
            out = self.d.update(self.t, CONTROL_DT, torques, speeds)
        return out

    def command(self, mode, left=0.0, right=0.0):
        return self.d.on_wheel_command(
            self.enc.encode_command(mode, left, right, cycle=self.k), self.t, self.k
        )

    def operational(self):
        self.tick(10)
        self.d.on_nmt(NmtCommand.START, 0x10, self.t)


def test_boot_then_pre_operational_then_operational():
    b = Bench()
    assert b.d.state == DriverState.BOOT and b.d.nmt == NmtState.BOOT_UP
    b.d.on_nmt(NmtCommand.START, 0, b.t)  # ignored while booting
    assert b.d.nmt == NmtState.BOOT_UP
    b.tick(5)
    assert b.d.state == DriverState.PRE_OPERATIONAL and b.d.nmt == NmtState.PRE_OPERATIONAL
    b.d.on_nmt(NmtCommand.START, 0x22, b.t)  # another node's id
    assert b.d.nmt == NmtState.PRE_OPERATIONAL
    b.d.on_nmt(NmtCommand.START, 0x10, b.t)
    assert b.d.nmt == NmtState.OPERATIONAL and b.d.state == DriverState.DISABLED


def test_commands_before_operational_are_refused_and_flagged():
    b = Bench()
    b.tick(10)
    assert b.command(DriveMode.ENABLE, 5, 5) is CommandVerdict.ACCEPTED  # authentic...
    setpoints, torque = b.tick()
    assert torque == 0.0 and not setpoints.any()  # ...but not acted on
    assert b.d.faults["not_operational"]
    assert b.d.state_signals(b.t)["FaultNotOperational"] == 1
    b.d.on_nmt(NmtCommand.START, 0x10, b.t)
    assert not b.d.faults["not_operational"]


def test_enable_drives_with_acceleration_and_speed_limits():
    b = Bench()
    b.operational()
    b.command(DriveMode.ENABLE, 10.0, -3.0)  # 10 > the 6.4 rad/s clamp
    setpoints, torque = b.tick()
    assert b.d.state == DriverState.ENABLED and torque == pytest.approx(2.0)
    step = DriverParams().accel_limit * CONTROL_DT
    np.testing.assert_allclose(setpoints, [step, -step, step, -step])
    for _ in range(20):
        b.command(DriveMode.ENABLE, 10.0, -3.0)
        setpoints, _ = b.tick()
    np.testing.assert_allclose(setpoints, [6.4, -3.0, 6.4, -3.0])


def test_watchdog_brakes_to_a_stop_and_latches_a_fault():
    b = Bench()
    b.operational()
    for _ in range(20):
        b.tick()
        b.command(DriveMode.ENABLE, 6.0, 6.0)
    last = b.t
    while b.d.state == DriverState.ENABLED:
        b.tick()
    assert b.t - last == pytest.approx(0.2 + CONTROL_DT)  # tripped on the first cycle past 200 ms
    assert b.d.state == DriverState.FAULT and b.d.faults["watchdog"] and b.d.watchdog_trips == 1
    speeds = [b.tick()[0][0] for _ in range(10)]
    assert speeds[0] < 6.0 and speeds[-1] == 0.0  # braked at 60 rad/s^2: 0.1 s to stop
    # a drive command does nothing in fault; a fault reset clears it (one command per cycle)
    b.command(DriveMode.ENABLE, 6.0, 6.0)
    assert b.d.state == DriverState.FAULT
    b.tick()
    b.command(DriveMode.FAULT_RESET)
    assert b.d.state == DriverState.DISABLED and not any(b.d.faults.values())
    b.tick()
    b.command(DriveMode.ENABLE, 6.0, 6.0)
    assert b.d.state == DriverState.ENABLED


def test_stop_brakes_and_disable_coasts():
    b = Bench()
    b.operational()
    for _ in range(20):
        b.command(DriveMode.ENABLE, 6.0, 6.0)
        b.tick()
    b.command(DriveMode.STOP)
    setpoints, torque = b.tick(10)
    assert b.d.state == DriverState.STOPPED and torque > 0 and not setpoints.any()
    b.command(DriveMode.DISABLE)
    setpoints, torque = b.tick()
    assert b.d.state == DriverState.DISABLED and torque == 0.0


def test_disable_at_speed_brakes_before_coasting():
    b = Bench()
    b.operational()
    for _ in range(20):
        b.command(DriveMode.ENABLE, 6.0, 6.0)
        b.tick()
    b.d.on_nmt(NmtCommand.STOP, 0, b.t)
    setpoints, torque = b.tick()
    assert b.d.state == DriverState.DISABLED
    assert torque > 0 and 0 < setpoints[0] < 6.0  # braking, not coasting
    setpoints, torque = b.tick(10)
    assert torque == 0.0 and not setpoints.any()


def test_idle_current_at_rest_is_the_electronics_draw():
    b = Bench()
    assert b.d.current == pytest.approx(0.401, abs=1e-3)  # before the first update too
    b.operational()
    b.tick(5)
    p = PIONEER_POWERTRAIN
    assert b.d.current == pytest.approx(0.401, abs=1e-3)  # 5.04 W of electronics at 12.57 V
    assert b.d.voltage * b.d.current == pytest.approx(p.nominal_voltage * p.idle_current)
    sig = b.d.state_signals(b.t)
    assert (sig["Current"], sig["BusVoltage"]) == (
        pytest.approx(0.401, abs=1e-3),
        pytest.approx(12.568, abs=1e-3),
    )


def test_stall_and_full_speed_currents_follow_the_powertrain():
    b = Bench()
    b.operational()
    b.command(DriveMode.ENABLE, 6.0, 6.0)
    stall = np.full(4, 2.0)  # the torque limit against a wall: copper losses only
    b.tick(torques=stall, speeds=AT_REST)
    assert b.d.state == DriverState.ENABLED
    assert b.d.current == pytest.approx(1.556, abs=1e-3)  # 2.2 A a motor, but at low PWM duty
    assert b.d.voltage == pytest.approx(12.476, abs=1e-3)
    b.command(DriveMode.ENABLE, 6.0, 6.0)
    b.tick(torques=stall, speeds=np.full(4, 6.4))  # the torque limit at the speed limit: the most
    assert b.d.state == DriverState.ENABLED  # the plant can ask for trips nothing
    assert b.d.current == pytest.approx(7.218, abs=1e-3)
    assert b.d.current < DriverParams().overcurrent_a and b.d.voltage > DriverParams().undervoltage_v
    # V * I is the battery power the plant's meter integrates
    power = bus_power(PIONEER_POWERTRAIN, list(stall), [6.4] * 4)
    assert b.d.voltage * b.d.current == pytest.approx(power)


def test_a_braking_wheel_draws_nothing_but_the_electronics():
    b = Bench()
    b.operational()
    b.tick(torques=np.full(4, -2.0), speeds=np.full(4, 5.0))  # generating: no regeneration either
    assert b.d.current == pytest.approx(0.401, abs=1e-3)


def test_overcurrent_trips_a_fault():
    b = Bench()
    b.operational()
    b.command(DriveMode.ENABLE, 6.0, 6.0)
    b.tick(torques=np.full(4, 4.0), speeds=np.full(4, 6.0))  # twice the torque limit: 16.6 A > 10 A
    assert b.d.state == DriverState.FAULT and b.d.faults["overcurrent"]
    assert b.d.state_signals(b.t)["FaultOvercurrent"] == 1


def test_more_than_the_pack_can_give_trips_instead_of_raising():
    b = Bench()
    b.operational()
    b.command(DriveMode.ENABLE, 6.0, 6.0)
    b.tick(torques=np.full(4, 40.0), speeds=np.full(4, 6.0))  # kilowatts from a 496 W pack
    assert b.d.current == pytest.approx(78.75) and b.d.voltage == pytest.approx(6.3)
    assert b.d.state == DriverState.FAULT and b.d.faults["overcurrent"]


def test_a_flat_pack_trips_undervoltage_when_driving():
    b = Bench(DriverParams(powertrain=PowertrainParams(nominal_voltage=11.0)))
    b.operational()
    b.command(DriveMode.ENABLE, 6.0, 6.0)
    b.tick()  # at rest: 10.96 V
    assert b.d.state == DriverState.ENABLED
    b.command(DriveMode.ENABLE, 6.0, 6.0)
    b.tick(torques=np.full(4, 2.0), speeds=np.full(4, 6.0))  # 7.9 A sag it to 10.37 V
    assert b.d.voltage < 10.5
    assert b.d.state == DriverState.FAULT and b.d.faults["undervoltage"] and not b.d.faults["overcurrent"]


def test_rejections_are_counted_and_reported():
    b = Bench()
    b.operational()
    frame = b.enc.encode_command(DriveMode.ENABLE, 1.0, 1.0, cycle=b.k)
    assert b.d.on_wheel_command(frame, b.t, b.k) is CommandVerdict.ACCEPTED
    assert b.d.on_wheel_command(frame, b.t, b.k) is CommandVerdict.REPLAY
    assert b.d.on_wheel_command(b"\x00" * 8, b.t, b.k) is CommandVerdict.BAD_CRC
    assert b.d.on_wheel_command(b"\x00", b.t, b.k) is CommandVerdict.MALFORMED
    diag = b.d.diag_signals()
    assert (diag["Accepted"], diag["RejectedReplay"], diag["RejectedCrc"], diag["RejectedMalformed"]) == (
        1,
        1,
        1,
        1,
    )


def test_nmt_reset_reboots():
    b = Bench()
    b.operational()
    b.d.on_nmt(NmtCommand.RESET_NODE, 0, b.t)
    assert b.d.state == DriverState.BOOT
    b.tick(10)
    assert b.d.state == DriverState.PRE_OPERATIONAL


def test_a_flood_of_forgeries_raises_an_authentication_fault():
    from econav.protocol.e2e import protect

    b = Bench()
    b.operational()
    for _ in range(5):
        b.command(DriveMode.ENABLE, 6.0, 6.0)
        b.tick()
    for i in range(101):
        if i == 100:
            assert b.d.state == DriverState.ENABLED  # 100 in a second are tolerated (and counted)
        forged = bytearray(b.enc.encode_command(DriveMode.ENABLE, 6.0, 6.0, cycle=b.k))
        forged[6] ^= 1 + i // 256
        forged[7] ^= 1 + i % 255  # guess another MAC, fix up the CRC
        protect(0x100, forged, forged[1] & 0x0F)
        assert b.d.on_wheel_command(bytes(forged), b.t, b.k) is CommandVerdict.BAD_MAC
    assert b.d.state == DriverState.FAULT and b.d.faults["authentication"]
    assert b.d.state_signals(b.t)["FaultAuthentication"] == 1
