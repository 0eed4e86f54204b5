"""The onboard cycle against hand-made frames: bring-up, driving, every stop and its reason."""

import math

import numpy as np
import pytest

from econav.controller.actions import V_MAX
from econav.controller.loop import LoopConfig, OnboardController, Status
from econav.controller.progress import ProgressCheck, ProgressConfig
from econav.errors import ConfigError
from econav.protocol.codec import (
    DriveMode,
    DriverState,
    FrameEncoder,
    FrameId,
    NmtCommand,
    NmtState,
    NodeId,
    decode,
    heartbeat_id,
)
from econav.protocol.nmt import NmtReceiver, NmtVerdict
from econav.protocol.secoc import DEVELOPMENT_KEY

GOAL = (5.0, 0.0)


class FixedPolicy:
    def __init__(self, action=0):
        self.action = action
        self.states = []

    def act(self, state):
        self.states.append(state)
        return self.action, np.arange(6, dtype=np.float32)


class Rover:
    """Sensor and driver frames of a rover at (x, y) heading psi, fed to a controller cycle by cycle."""

    def __init__(self, controller, x=0.0, y=0.0, psi=0.0):
        self.c = controller
        self.enc = FrameEncoder()
        self.x, self.y, self.psi = x, y, psi
        self.k = 0
        self.driver_state = DriverState.ENABLED
        self.faults = {}
        self.nmt = NmtState.OPERATIONAL
        self.bumper = 0
        self.silent = set()
        self.grade = 0.0
        self.z_noise = 0.0
        self.rng = np.random.default_rng(0)
        self.hb_every = 5
        """Cycles between the driver's state and heartbeat frames (10 Hz at 50 Hz)."""

    def send(self, fid, signals):
        if fid not in self.silent:
            self.c.receive(fid, self.enc.encode(fid, signals), self.k)

    def step(self, speed=0.0):
        self.x += speed * math.cos(self.psi) * 0.02
        w = speed / 0.11
        self.send(FrameId.MOTOR_STATUS, {"SpeedFL": w, "SpeedFR": w, "SpeedRL": w, "SpeedRR": w})
        self.send(FrameId.COMPASS, {"Heading": self.psi % (2 * math.pi)})
        self.send(FrameId.RANGE, {"Bumper": self.bumper, "RangeLeft": 2.0, "RangeRight": 2.0})
        if self.k % 10 == 0:
            self.send(FrameId.GPS_POSITION, {"Fix": 1, "PosX": self.x, "PosY": self.y})
            z = self.grade * self.x + (self.rng.normal(0, self.z_noise) if self.z_noise else 0.0)
            self.send(FrameId.GPS_ALTITUDE, {"Satellites": 12, "Altitude": z})
        if self.k % self.hb_every == 0:
            names = ("Watchdog", "Overcurrent", "Undervoltage", "NotOperational", "Authentication")
            faults = {f"Fault{n}": self.faults.get(n, 0) for n in names}
            self.send(FrameId.DRIVER_STATE, {"State": int(self.driver_state), **faults, "BusVoltage": 12.0,
                                             "Current": 1.0, "CommandAge": 20})  # fmt: skip
            self.send(heartbeat_id(NodeId.DRIVER), {"NmtState": int(self.nmt)})
        out = self.c.cycle(self.k, self.k)
        self.k += 1
        return out


def command(out):
    (data,) = [d for fid, d in out.frames if fid == FrameId.WHEEL_COMMAND]
    sig = decode(FrameId.WHEEL_COMMAND, data)
    return DriveMode(int(sig["Mode"])), sig["LeftSpeed"], sig["RightSpeed"]


def make(action=0, **cfg):
    policy = FixedPolicy(action)
    c = OnboardController(policy, DEVELOPMENT_KEY, LoopConfig(goal=GOAL, **cfg))
    return c, policy, Rover(c)


def test_drives_with_the_policy_every_decision_period():
    c, policy, rover = make(action=0)
    outs = [rover.step(0.3) for _ in range(50)]
    assert c.status is Status.DRIVING
    assert command(outs[-1]) == (DriveMode.ENABLE, pytest.approx(V_MAX), pytest.approx(V_MAX))
    assert c.counters.decisions == len(policy.states) == pytest.approx(10, abs=1)  # every 5th cycle
    heartbeats = [fid for o in outs for fid, _ in o.frames if fid == heartbeat_id(NodeId.CONTROLLER)]
    assert len(heartbeats) == 10
    assert policy.states[-1].shape == (8,) and np.all((policy.states[-1] >= 0) & (policy.states[-1] <= 1))


@pytest.mark.parametrize("action", range(6))
def test_commanded_speeds_never_exceed_the_action_table(action):
    _, _, rover = make(action=action)
    for _ in range(20):
        _, left, right = command(rover.step(0.0))
        assert abs(left) <= V_MAX + 0.01 and abs(right) <= V_MAX + 0.01


def test_nmt_start_while_the_driver_is_pre_operational():
    _, _, rover = make()
    rover.nmt, rover.driver_state = NmtState.PRE_OPERATIONAL, DriverState.PRE_OPERATIONAL
    out = [rover.step() for _ in range(6)][-1]
    assert FrameId.NMT_COMMAND in [fid for fid, _ in out.frames]
    data = dict(out.frames)[FrameId.NMT_COMMAND]
    verdict, target = NmtReceiver(DEVELOPMENT_KEY).receive(data, now=rover.k - 1)
    assert verdict is NmtVerdict.ACCEPTED and target == (NmtCommand.START, NodeId.DRIVER)


def test_bumper_latches_a_collision_stop():
    c, _, rover = make()
    [rover.step(0.3) for _ in range(20)]
    rover.bumper = 1
    rover.step(0.3)
    assert c.status is Status.DRIVING  # one frame is not yet a collision
    rover.step(0.3)
    rover.bumper = 0
    outs = [rover.step(0.0) for _ in range(20)]
    assert c.status is Status.COLLISION and c.reason == "bumper contact"
    assert all(command(o)[0] is DriveMode.STOP for o in outs)


def test_stale_compass_stops_and_recovers():
    c, _, rover = make()
    [rover.step(0.3) for _ in range(20)]
    rover.silent.add(FrameId.COMPASS)
    outs = [rover.step(0.3) for _ in range(30)]
    assert c.status is Status.STOPPED and c.reason == "no valid compass data for 0.5 s"
    assert command(outs[-1])[0] is DriveMode.STOP
    rover.silent.clear()
    [rover.step(0.3) for _ in range(5)]
    assert c.status is Status.DRIVING
    assert c.counters.stops == {"no valid compass data for 0.5 s": 1}


def test_gps_outage_coasts_until_the_gps_timeout():
    c, _, rover = make(gps_timeout_s=2.0)
    [rover.step(0.3) for _ in range(20)]
    rover.silent.update({FrameId.GPS_POSITION, FrameId.GPS_ALTITUDE})
    [rover.step(0.3) for _ in range(80)]  # 1.6 s: still driving on odometry
    assert c.status is Status.DRIVING
    assert abs(c.estimator.x[0] - rover.x) < 0.2
    [rover.step(0.3) for _ in range(30)]
    assert c.status is Status.STOPPED and c.reason == "no valid GPS data for 2 s"


def test_driver_fault_stops_and_a_watchdog_fault_is_reset():
    c, _, rover = make()
    [rover.step(0.3) for _ in range(20)]
    rover.driver_state, rover.faults = DriverState.FAULT, {"Watchdog": 1}
    outs = [rover.step(0.0) for _ in range(5)]
    assert c.status is Status.STOPPED and c.reason == "motor driver fault (watchdog)"
    assert command(outs[-1])[0] is DriveMode.FAULT_RESET
    rover.driver_state, rover.faults = DriverState.DISABLED, {}
    outs = [rover.step(0.0) for _ in range(5)]
    # commanding enable again, but not "driving" until the driver says it is enabled
    assert command(outs[-1])[0] is DriveMode.ENABLE
    assert c.status is Status.STOPPED and c.reason == "waiting for the motor driver to enable (disabled)"
    rover.driver_state = DriverState.ENABLED
    [rover.step(0.0) for _ in range(5)]
    assert c.status is Status.DRIVING


def test_lost_driver_heartbeat_stops():
    c, _, rover = make()
    [rover.step(0.3) for _ in range(20)]
    rover.silent.add(heartbeat_id(NodeId.DRIVER))
    [rover.step(0.3) for _ in range(40)]
    assert c.status is Status.STOPPED and c.reason == "motor driver heartbeat lost"


def test_goal_reached_stops_for_good():
    c, _, rover = make(goal_radius=0.5)
    rover.x = 4.8
    outs = [rover.step(0.0) for _ in range(15)]
    assert c.status is Status.GOAL and command(outs[-1])[0] is DriveMode.STOP


def test_corrupted_frames_are_counted_not_used():
    c, _, rover = make()
    [rover.step(0.3) for _ in range(10)]
    bad = bytearray(rover.enc.encode(FrameId.COMPASS, {"Heading": 3.0}))
    bad[2] ^= 0xFF
    c.receive(FrameId.COMPASS, bytes(bad), rover.k)
    c.receive(FrameId.RANGE, b"\x00", rover.k)
    assert c.counters.rejected == {"bad_crc": 1, "bad_length": 1}
    assert abs(c.sensors.heading) < 0.1  # the corrupted heading was not taken


def test_energy_ledger_charges_a_climb():
    c, _, rover = make()
    rover.grade = 0.1
    for _ in range(500):
        rover.step(0.5)
    assert c.path_length > 4.0
    assert c.energy == pytest.approx(c.path_length * math.atan(0.1) / (math.pi / 4) * 25.0, rel=0.3)


def test_altitude_noise_does_not_read_as_climbing():
    c, _, rover = make()
    rover.z_noise = 0.03  # the GPS's altitude noise (firmware_sim.sensors.SensorNoise.gps_z)
    for _ in range(2000):  # 20 m: one climb counted from noise costs ~1.9 u, so not 5 m
        rover.step(0.5)
    assert c.path_length > 19.0
    assert c.travelled == pytest.approx(20.0, rel=0.02)
    # u/m on level ground (raw fixes over 0.2 m: 1.6; the plant's true level drive: 0.124)
    assert c.energy / c.path_length < 0.3


def test_the_ledger_adds_nothing_at_rest():
    c, _, rover = make()
    rover.z_noise = 0.03
    for _ in range(1500):  # 30 s standing: 150 noisy altitude fixes at one place
        rover.step(0.0)
    assert c.travelled < 0.05
    assert c.energy < 0.05


def test_a_faster_loop_still_decides_every_decision_period():
    policy = FixedPolicy(0)
    c = OnboardController(policy, DEVELOPMENT_KEY, LoopConfig(goal=GOAL, period_s=0.005))  # 200 Hz
    rover = Rover(c)
    rover.hb_every = 20  # the driver's 10 Hz does not follow the controller's rate
    for _ in range(200):  # 1 s; the fake rover's sensor frames come every cycle, which is only faster
        rover.step(0.3)
    assert c.status is Status.DRIVING
    assert c.counters.decisions == pytest.approx(10, abs=1)  # 0.1 s decisions, as at 50 Hz


def test_the_battery_ledger_integrates_the_driver_state_and_counts_a_silence():
    c, _, rover = make()
    outs = [rover.step(0.3) for _ in range(100)]  # DRIVER_STATE: 12.0 V x 1.0 A every 5th cycle
    # the cycle-0 frame came before the controller's first cycle: the ledger starts at cycle 5
    assert c.battery.first_cycle == 5 and c.battery.end_cycle == 100
    assert c.battery.energy_j == pytest.approx(12.0 * 95 * 0.02)
    energy = outs[-1].telemetry["energy"]
    assert energy["battery_j"] == pytest.approx(c.battery.energy_j) and energy["battery_w"] == pytest.approx(
        12.0
    )
    assert energy["battery_gaps"] == 0
    rover.silent.add(FrameId.DRIVER_STATE)  # the last reading came at cycle 95
    outs = [rover.step(0.0) for _ in range(50)]
    assert c.reason == "no valid driver state data for 0.5 s"
    assert outs[-1].telemetry["energy"]["battery_w"] is None and c.battery.gaps == 1
    assert c.battery.energy_j == pytest.approx(12.0 * (95 - 5 + 26) * 0.02)  # held 0.5 s, then not
    rover.silent.clear()
    [rover.step(0.0) for _ in range(10)]
    assert c.battery.gap_cycles == [(121, 150)] and c.battery.unmetered_s == pytest.approx(29 * 0.02)


def test_a_rover_that_gets_no_nearer_gives_the_fixed_goal_up_for_good():
    # spinning on the spot (the shipped desert policy's limit cycle near its goal): stopped after
    # the progress window of driving, with the reason, and the stop is latched
    c, policy, rover = make(action=2, progress=ProgressConfig(window_s=5.0, min_m=0.25))
    outs = [rover.step(0.0) for _ in range(240)]  # 4.8 s
    assert c.status is Status.DRIVING and c.gave_up is None
    outs = [rover.step(0.0) for _ in range(30)]
    assert c.status is Status.STOPPED and c.halted
    assert c.reason == "no progress toward the goal: not 0.25 m nearer in 5 s of driving" == c.gave_up
    assert command(outs[-1])[0] is DriveMode.STOP
    decided = len(policy.states)
    outs = [rover.step(0.3) for _ in range(100)]  # moving again changes nothing
    assert command(outs[-1])[0] is DriveMode.STOP and len(policy.states) == decided
    assert c.counters.stops == {c.gave_up: 1}


def test_slow_progress_and_time_stopped_by_a_fault_do_not_give_the_goal_up():
    c, _, rover = make(progress=ProgressConfig(window_s=5.0, min_m=0.25))
    [rover.step(0.06) for _ in range(500)]  # 0.3 m in 5 s: nearer by min_m within every window
    assert c.status is Status.DRIVING and c.gave_up is None
    rover.driver_state, rover.faults = DriverState.FAULT, {"Overcurrent": 1}
    [rover.step(0.0) for _ in range(500)]  # 10 s stopped by the fault: not driving, not judged
    assert c.status is Status.STOPPED and c.gave_up is None
    rover.driver_state, rover.faults = DriverState.ENABLED, {}
    [rover.step(0.06) for _ in range(500)]
    assert c.status is Status.DRIVING and c.gave_up is None


def test_a_progress_config_of_none_never_gives_up():
    c, _, rover = make(action=2, progress=None)
    [rover.step(0.0) for _ in range(1000)]
    assert c.status is Status.DRIVING and c.progress is None


def test_waiting_for_the_motor_driver_does_not_count_as_driving():
    c, _, rover = make(action=2, progress=ProgressConfig(window_s=5.0, min_m=0.25))
    rover.driver_state = DriverState.DISABLED
    [rover.step(0.0) for _ in range(500)]  # 10 s deciding while the driver is not enabled
    assert c.status is not Status.DRIVING and c.gave_up is None and not c.halted
    rover.driver_state = DriverState.ENABLED
    [rover.step(0.0) for _ in range(200)]  # 4 s driving on the spot: inside the window
    assert c.status is Status.DRIVING and c.gave_up is None


@pytest.mark.parametrize(("period_s", "cycles"), [(0.02, 250), (0.2, 25)])
def test_the_window_is_driving_time_whatever_the_loop_rate(period_s, cycles):
    # at 5 Hz every cycle decides (0.2 s apart): the 5 s window is 25 decisions, not 50
    c, _, rover = make(action=2, period_s=period_s, progress=ProgressConfig(window_s=5.0, min_m=0.25))
    rover.hb_every = 1  # the driver's state each cycle, fresh at 5 Hz too
    [rover.step(0.0) for _ in range(cycles - 5)]
    assert c.gave_up is None
    [rover.step(0.0) for _ in range(10)]
    assert c.gave_up is not None


@pytest.mark.parametrize(
    "bad",
    [{"window_s": 0.0}, {"window_s": 0.5}, {"window_s": True}, {"min_m": -1.0}, {"window_s": float("nan")},
     {"min_m": True}],
)  # fmt: skip
def test_a_bad_progress_config_is_refused(bad):
    with pytest.raises(ConfigError, match="progress check"):
        ProgressConfig(**bad)


def test_the_progress_check_resets_its_reference_on_progress_only():
    p = ProgressCheck(ProgressConfig(window_s=1.0, min_m=0.25))  # 5 decisions 0.2 s apart
    assert not p.update(10.0, 0.2) and p.reference_m == 10.0
    assert not any(p.update(d, 0.2) for d in (9.9, 9.8, 10.5, 9.85))  # no 0.25 m below 10.0
    assert p.update(9.8, 0.2)  # the fifth decision without progress
    p = ProgressCheck(ProgressConfig(window_s=1.0, min_m=0.25))
    assert not any(p.update(d, 0.2) for d in (10.0, 9.9, 9.8, 9.75, 9.6, 9.5, 9.4, 9.3))
    assert p.reference_m == 9.5 and p.since_s == pytest.approx(0.4)
    assert not p.update(float("nan"), 0.2) and p.since_s == pytest.approx(0.4)
