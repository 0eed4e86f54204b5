"""Firmware of the simulated Pioneer motor driver (CAN node 0x10): a small state machine.

Inputs: NMT_COMMAND and WHEEL_COMMAND frames (bytes), the cycle and time ``t`` [s] passed in
by the caller (the simulator's cycle clock, never the wall clock), and the plant's measured
wheel torques and speeds.
Outputs: wheel speed setpoints with a torque limit for the plant, and the signals of
DRIVER_STATE and DRIVER_DIAG.

Current and voltage: the driver's side of the powertrain model (:mod:`econav.firmware_sim.power`),
the one the plant's battery meter integrates every physics step. Each cycle the driver takes
the wheels' torques and speeds, P = bus_power(...), the pack current I = pack_current(P) and the
bus voltage V = V_oc - R_b * I, and reports I and V in DRIVER_STATE; so V * I is the battery
power the meter records, sampled once a cycle (and quantised to the DBC's 0.1 V and 0.01 A).
The sample is the cycle's last physics step, while the velocity loop's torque transient after a
setpoint step falls in its first ones, so a monitor integrating the reports reads a little low
where the wheel speeds keep changing (1-3 % over the SIL drives, ~10 % in stop-and-go driving;
:data:`econav.sil.checks.BATTERY_TOLERANCE`).

    NMT:    boot --(boot_s)--> pre-operational --START--> operational --STOP--> stopped
    drive:  (operational) disabled --enable--> enabled --stop--> stopped --enable--> enabled
            any --watchdog / overcurrent / undervoltage--> fault --fault reset--> disabled

* Enabled: the two sides run at the commanded speeds, clamped to the speed limit, with the
  acceleration limited.
* Stopped and fault: braking to 0 at the braking deceleration, then holding.
* Disabled (and NMT not operational): the wheels are braked to 0 first, then the power stage
  goes off and they coast (zero torque).
* Watchdog: while enabled, no accepted command for ``watchdog_s`` -> fault (FaultWatchdog),
  braking, one more WatchdogTrips.
* Overcurrent and undervoltage: a pack current above ``overcurrent_a`` or a bus voltage below
  ``undervoltage_v`` (outside boot and fault) -> fault. Within the plant's limits the pack
  current stays below 7.3 A (four motors at 2 N m and 6.4 rad/s draw 87 W) and the bus above
  12 V, so on a healthy pack neither trips: the first guards against a torque beyond the model
  (a short, a seized gearbox), the second against a flat pack.
* NMT commands act only when authenticated (:mod:`econav.protocol.nmt`): a forged, replayed
  or malformed one is counted (``nmt_gate.counts``) and changes nothing.
* Rejected commands (bad CRC, bad MAC, replay or stale, counter jump, wrong length) are counted
  and change nothing else, except that more than ``auth_fault_limit`` bad MACs within
  ``auth_fault_window_s`` raise FaultAuthentication: a forger guessing 24-bit MACs meets a
  stopped rover, not a moving one.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from econav.firmware_sim.power import PIONEER_POWERTRAIN, PowertrainParams, bus_power, pack_state
from econav.firmware_sim.rover import PIONEER_3AT
from econav.protocol.codec import (
    CommandVerdict,
    DriveMode,
    DriverState,
    NmtCommand,
    NmtState,
    NodeId,
    WheelCommandReceiver,
)
from econav.protocol.nmt import NmtReceiver, NmtVerdict
from econav.protocol.timing import WATCHDOG_S
from econav.protocol.vehicle import PACK


@dataclass(frozen=True)
class DriverParams:
    """Parameters of the motor driver firmware."""

    watchdog_s: float = WATCHDOG_S
    """Command watchdog [s]."""
    boot_s: float = 0.1
    """Time from power-on to pre-operational [s]."""
    speed_limit: float = PIONEER_3AT.wheel_speed_limit
    """Wheel speed clamp [rad/s]."""
    accel_limit: float = 30.0
    """Wheel acceleration limit when driving [rad/s^2] (0 -> 6 rad/s in 0.2 s)."""
    brake_decel: float = 60.0
    """Wheel deceleration when stopping or on a fault [rad/s^2]."""
    torque_limit: float = PIONEER_3AT.wheel_torque_limit
    """Motor torque limit at the wheel [N m]."""
    powertrain: PowertrainParams = PIONEER_POWERTRAIN
    """Motors, gearboxes, H-bridge and pack: the model the current and voltage come from (the
    plant's battery meter uses the same one)."""
    overcurrent_a: float = PACK.overcurrent_a
    """Pack current that trips a fault [A] (:data:`econav.protocol.vehicle.PACK`)."""
    undervoltage_v: float = 10.5
    """Bus voltage that trips a fault [V]: the end-of-discharge voltage of a 12 V sealed
    lead-acid pack (1.75 V a cell), the Pioneer 3-AT's battery. A full pack (12.6 V, 0.08 ohm)
    sags to it only at 26 A, past the overcurrent trip; a flat one (below ~11 V open circuit)
    reaches it while driving."""
    freshness_max_age: int = 0
    """How many cycles old an accepted command's SYNC cycle may be: 0 in lockstep, 2 in real time."""
    auth_fault_limit: int = 100
    """Bad MACs within ``auth_fault_window_s`` that raise FaultAuthentication: twice the
    legitimate command rate. Below it a forger needs 2^24 / 100 s (46 h) per expected lucky
    24-bit MAC in lockstep; above it the rover stops."""
    auth_fault_window_s: float = 1.0
    """Window of the bad-MAC count [s]."""


@dataclass
class MotorDriver:
    """The driver node's state; feed it frames and time, read setpoints and status."""

    key: bytes
    params: DriverParams = field(default_factory=DriverParams)
    node: NodeId = NodeId.DRIVER

    def __post_init__(self) -> None:
        self.gate = WheelCommandReceiver(self.key)
        self.nmt_gate = NmtReceiver(self.key)
        self.reset(0.0)
        self.watchdog_trips = 0

    def reset(self, t: float) -> None:
        """Power-on or NMT reset: back to boot; rejection counters survive like real NVRAM stats."""
        self.nmt = NmtState.BOOT_UP
        self.state = DriverState.BOOT
        self.boot_t = t
        self.faults = {
            "watchdog": False,
            "overcurrent": False,
            "undervoltage": False,
            "not_operational": False,
            "authentication": False,
        }
        self._bad_macs: list[float] = []
        self.target = np.zeros(2)  # left, right [rad/s]
        self.output = np.zeros(2)
        self.last_command_t: float | None = None
        pt = self.params.powertrain
        self.current, self.voltage = pack_state(pt, pt.idle_power)
        """Pack current [A] and bus voltage [V] at the last update (the idle draw before the first)."""
        self.changed = True

    # ---- inputs ----------------------------------------------------------------------------
    def on_nmt_frame(self, data: bytes, t: float, cycle: int) -> NmtVerdict:
        """An NMT_COMMAND frame received at cycle ``cycle`` (time ``t``): authenticate, then act."""
        verdict, target = self.nmt_gate.receive(data, cycle, self.params.freshness_max_age)
        if target is not None:
            self.on_nmt(target[0], target[1], t)
        return verdict

    def on_nmt(self, command: int, node_id: int, t: float) -> None:
        """An authenticated NMT command for ``node_id`` (0: every node)."""
        if node_id not in (0, int(self.node)):
            return
        if command == NmtCommand.START and self.nmt != NmtState.BOOT_UP:
            self.nmt = NmtState.OPERATIONAL
            if self.faults["not_operational"]:
                self.faults["not_operational"] = False
                self.changed = True
            if self.state == DriverState.PRE_OPERATIONAL:
                self._set_state(DriverState.DISABLED)
        elif command == NmtCommand.STOP:
            self.nmt = NmtState.STOPPED
            if self.state != DriverState.FAULT:
                self._set_state(DriverState.DISABLED)
        elif command == NmtCommand.PRE_OPERATIONAL and self.nmt != NmtState.BOOT_UP:
            self.nmt = NmtState.PRE_OPERATIONAL
            if self.state != DriverState.FAULT:
                self._set_state(DriverState.PRE_OPERATIONAL)
        elif command in (NmtCommand.RESET_NODE, NmtCommand.RESET_COMMUNICATION):
            self.reset(t)

    def on_wheel_command(self, data: bytes, t: float, cycle: int) -> CommandVerdict:
        """A WHEEL_COMMAND frame received at cycle ``cycle`` (time ``t``): authenticate, then act."""
        verdict, signals = self.gate.receive(data, cycle, self.params.freshness_max_age)
        if verdict is CommandVerdict.BAD_MAC:
            window = self.params.auth_fault_window_s
            self._bad_macs = [x for x in self._bad_macs if t - x < window] + [t]
            if len(self._bad_macs) > self.params.auth_fault_limit:
                self._fault("authentication")
        if verdict is not CommandVerdict.ACCEPTED or signals is None:
            return verdict
        if self.nmt != NmtState.OPERATIONAL:
            self._fault_flag("not_operational")
            return verdict
        self.last_command_t = t
        mode = int(signals["Mode"])
        if self.state == DriverState.FAULT:
            if mode == DriveMode.FAULT_RESET:
                for k in self.faults:
                    self.faults[k] = False
                self._set_state(DriverState.DISABLED)
            return verdict
        if mode == DriveMode.ENABLE:
            limit = self.params.speed_limit
            self.target = np.clip([signals["LeftSpeed"], signals["RightSpeed"]], -limit, limit)
            self._set_state(DriverState.ENABLED)
        elif mode == DriveMode.STOP:
            self.target = np.zeros(2)
            self._set_state(DriverState.STOPPED)
        elif mode == DriveMode.DISABLE:
            self.target = np.zeros(2)
            self._set_state(DriverState.DISABLED)
        return verdict

    # ---- the control step ------------------------------------------------------------------
    def update(
        self, t: float, dt: float, wheel_torques: NDArray[np.float64], wheel_speeds: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], float]:
        """Advance the firmware to time ``t`` over one step ``dt`` [s].

        Args:
            wheel_torques: the motor torques the plant applied in the last step (FL, FR, RL, RR) [N m].
            wheel_speeds: the wheels' measured speeds at the same instant (FL, FR, RL, RR) [rad/s].

        Returns:
            (wheel speed setpoints FL, FR, RL, RR [rad/s], torque limit [N m]); a torque limit
            of 0 means the power stage is off and the wheels coast.
        """
        p = self.params
        if self.state == DriverState.BOOT and t - self.boot_t >= p.boot_s:
            self.nmt = NmtState.PRE_OPERATIONAL
            self._set_state(DriverState.PRE_OPERATIONAL)
        self._measure(wheel_torques, wheel_speeds)
        if self.state == DriverState.ENABLED:
            age = t - (self.last_command_t if self.last_command_t is not None else t)
            if age > p.watchdog_s + 1e-9:  # tolerance: t is a multiple of a float period
                self.watchdog_trips += 1
                self._fault("watchdog")
        if self.state not in (DriverState.FAULT, DriverState.BOOT):
            if self.current > p.overcurrent_a:
                self._fault("overcurrent")
            elif self.voltage < p.undervoltage_v:
                self._fault("undervoltage")
        powered = self.state in (DriverState.ENABLED, DriverState.STOPPED, DriverState.FAULT)
        if not powered and not self.output.any():
            return np.zeros(4), 0.0  # power stage off: the wheels coast
        target = self.target if self.state == DriverState.ENABLED else np.zeros(2)
        rate = p.accel_limit if self.state == DriverState.ENABLED else p.brake_decel
        step = rate * dt
        self.output = self.output + np.clip(target - self.output, -step, step)
        left, right = self.output
        return np.array([left, right, left, right]), p.torque_limit

    def _measure(self, wheel_torques: NDArray[np.float64], wheel_speeds: NDArray[np.float64]) -> None:
        """Pack current and bus voltage for the wheels' torques and speeds (the module docstring)."""
        pt = self.params.powertrain
        power = bus_power(pt, [float(v) for v in wheel_torques], [float(v) for v in wheel_speeds])
        self.current, self.voltage = pack_state(pt, power)

    # ---- outputs ---------------------------------------------------------------------------
    def command_age(self, t: float) -> float:
        """Time since the last accepted command [s] (inf if none)."""
        return float("inf") if self.last_command_t is None else t - self.last_command_t

    def state_signals(self, t: float) -> dict[str, float]:
        """DRIVER_STATE signal values."""
        age_ms = min(self.command_age(t) * 1000.0, 1020.0)
        return {
            "State": int(self.state),
            "FaultWatchdog": int(self.faults["watchdog"]),
            "FaultOvercurrent": int(self.faults["overcurrent"]),
            "FaultUndervoltage": int(self.faults["undervoltage"]),
            "FaultNotOperational": int(self.faults["not_operational"]),
            "FaultAuthentication": int(self.faults["authentication"]),
            "BusVoltage": min(max(self.voltage, 0.0), 25.5),
            "Current": min(max(self.current, 0.0), PACK.current_sense_a),  # the sense saturates
            "CommandAge": round(age_ms / 4) * 4,
        }

    def diag_signals(self) -> dict[str, int]:
        """DRIVER_DIAG signal values (counters wrap)."""
        c = self.gate.counts
        return {
            "RejectedCrc": c["crc"] % 256,
            "RejectedCounter": c["counter"] % 256,
            "RejectedMac": c["mac"] % 256,
            "RejectedReplay": c["replay"] % 256,
            "RejectedMalformed": c["malformed"] % 256,
            "WatchdogTrips": self.watchdog_trips % 256,
            "Accepted": c["accepted"] % 65536,
        }

    def _set_state(self, state: DriverState) -> None:
        if state != self.state:
            self.state = state
            self.changed = True

    def _fault_flag(self, name: str) -> None:
        if not self.faults[name]:
            self.faults[name] = True
            self.changed = True

    def _fault(self, name: str) -> None:
        self._fault_flag(name)
        self.target = np.zeros(2)
        self._set_state(DriverState.FAULT)
