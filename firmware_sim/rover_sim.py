"""The simulated rover on the CAN bus: the PyBullet plant plus the firmware of every node on it.

One :class:`RoverSim` runs the motor driver (node 0x10), the GPS (0x20), compass (0x21) and
range/bumper (0x22) nodes and the clock (0x05) that emits SYNC. Each 20 ms cycle k:

1. the sensor nodes publish what is due at cycle k (rates from :mod:`econav.protocol.timing`),
   then the clock publishes SYNC(k), signed with the bus key (:mod:`econav.protocol.sync`):
   SYNC closes the cycle's data, so the controller's answer always follows it on the bus;
2. the sim reads the bus: NMT and wheel commands go to the driver, anything else is counted;
   in lockstep it waits until the wheel command answering SYNC(k) is accepted (its SecOC
   freshness is the cycle index, so a late answer to an earlier SYNC is refused as stale), or
   freewheels after ``lockstep_timeout_s`` of wall time; in real time it takes whatever has
   arrived, accepting answers to SYNCs up to REALTIME_MAX_AGE cycles old;
3. the driver firmware runs and the plant advances one cycle (4 or 5 physics steps, 24 per
   five cycles, so 240 Hz physics stays on the 50 Hz cycle).

Time inside the firmware is the cycle clock t = k * CONTROL_DT, never the wall clock, so a
lockstep run with one seed repeats frame for frame. The bus is passed in (python-can).
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import can
import numpy as np

from econav.errors import DecodeError
from econav.firmware_sim.motor_driver import DriverParams, MotorDriver
from econav.firmware_sim.plant import RoverPlant, RoverTruth
from econav.firmware_sim.sensors import SensorNoise, SensorSuite
from econav.firmware_sim.world import World
from econav.protocol.codec import (
    CommandVerdict,
    FrameEncoder,
    FrameId,
    NmtState,
    NodeId,
    WheelCommandReceiver,
    frame_length,
    heartbeat_id,
)
from econav.protocol.sync import encode_sync
from econav.protocol.timing import CONTROL_DT, GPS_EVERY, HEARTBEAT_EVERY, NODE_LOST_S, PHYSICS_HZ, SLOW_EVERY

log = logging.getLogger("econav.sim")

REALTIME_MAX_AGE = 2
"""In real time, a command may answer a SYNC up to this many cycles old (transport jitter)."""


@dataclass
class SimCounters:
    """What the sim saw on the bus, for its status line and tests."""

    cycles: int = 0
    frames_sent: int = 0
    frames_received: int = 0
    unknown: int = 0
    malformed: int = 0
    freewheel_cycles: int = 0
    controller_lost: int = 0


class RoverSim:
    """The plant and node firmware of one rover, talking to ``bus``."""

    def __init__(
        self,
        bus: can.BusABC,
        world: World,
        key: bytes,
        seed: int = 0,
        lockstep: bool = True,
        lockstep_timeout_s: float = 0.1,
        noise: SensorNoise | None = None,
        driver_params: DriverParams | None = None,
        wall_clock: Callable[[], float] = time.monotonic,
        on_truth: Callable[[int, RoverTruth], None] | None = None,
        gps_outage: tuple[float, float] | None = None,
        driver_outage: tuple[float, float] | None = None,
    ) -> None:
        self.bus = bus
        self.world = world
        self.lockstep = lockstep
        self.lockstep_timeout_s = lockstep_timeout_s
        self.wall_clock = wall_clock
        self.on_truth = on_truth
        """Called with (k, truth) at the start of every cycle: the ground truth for SIL reports."""
        self.gps_outage = gps_outage
        """(t0, t1) [s] of cycle time in which the GPS node sends nothing (a fault scenario)."""
        self.driver_outage = driver_outage
        """(t0, t1) [s]: the motor-driver node is dead (sends nothing, hears nothing, motors braked
        by their shorted windings) and powers up again at t1 from boot, as a killed and restarted
        driver would."""
        self._driver_was_dead = False
        self.plant = RoverPlant(world)
        self.plant.step(24)  # settle on the ground
        self.sensors = SensorSuite(self.plant, noise or SensorNoise(), np.random.default_rng(seed))
        params = driver_params or DriverParams(freshness_max_age=0 if lockstep else REALTIME_MAX_AGE)
        self.key = key
        """The bus key: the driver's gates and the SYNC this node signs as the time master."""
        self.driver = MotorDriver(key, params)
        self.encoder = FrameEncoder()
        self.k = 0
        self.counters = SimCounters()
        self.controller_heartbeat_t: float | None = None
        self._controller_present = False
        self._gps = self.sensors.gps()
        self._sent_boot = False
        self.accepted_commands: list[bytes] = []
        """Every wheel command payload the driver accepted, in order (the SIL compares them with
        what the controller sent: an accepted forgery would show here)."""

    @property
    def t(self) -> float:
        """Cycle clock [s]."""
        return self.k * CONTROL_DT

    def close(self) -> None:
        self.plant.close()

    # ---- one cycle -------------------------------------------------------------------------
    def step(self) -> None:
        """Run cycle k: publish, read the bus, run the firmware, advance the plant."""
        truth = self.plant.truth()  # one read serves the sensor frames and the driver: no physics between
        if self.on_truth is not None:
            self.on_truth(self.k, truth)
        dead = self.driver_dead
        if self._driver_was_dead and not dead:
            self._restart_driver()
        self._driver_was_dead = dead
        self._publish(truth)
        self._receive()
        if dead:
            # fail-safe: a driver without power shorts the motor windings (dynamic braking);
            # coasting instead let the rover roll down a dune at 1.6 m/s in the restart scenario
            self.plant.command(np.zeros(4))
        else:
            setpoints, torque = self.driver.update(
                self.t, CONTROL_DT, truth.wheel_torques, truth.wheel_speeds
            )
            self.plant.command(setpoints, torque)
        steps = math.floor((self.k + 1) * PHYSICS_HZ * CONTROL_DT + 1e-9) - math.floor(
            self.k * PHYSICS_HZ * CONTROL_DT + 1e-9
        )
        self.plant.step(steps)
        self.k += 1
        self.counters.cycles = self.k

    def run(
        self,
        max_cycles: int | None = None,
        max_seconds: float | None = None,
        status_every_s: float | None = None,
        status: Callable[[str], None] = log.info,
    ) -> float:
        """Run until ``max_cycles`` or ``max_seconds`` of wall time; real time paces by the wall clock.

        Returns the wall time it ran [s].
        """
        start = self.wall_clock()
        next_status = start + status_every_s if status_every_s else math.inf
        while (max_cycles is None or self.k < max_cycles) and (
            max_seconds is None or self.wall_clock() - start < max_seconds
        ):
            self.step()
            now = self.wall_clock()
            if now >= next_status:
                status(self.status_line(now - start))
                next_status += status_every_s or math.inf
            if not self.lockstep:
                deadline = start + self.k * CONTROL_DT
                if deadline > now:
                    time.sleep(deadline - now)
        return self.wall_clock() - start

    def status_line(self, elapsed: float) -> str:
        c, d = self.counters, self.driver
        rate = c.cycles / elapsed if elapsed > 0 else 0.0
        rejected = {k: v for k, v in d.gate.counts.items() if k != "accepted" and v}
        return (
            f"cycle {c.cycles} (t={self.t:.2f} s, {rate:.0f} cycles/s)  driver {d.state.name.lower()}"
            f" nmt {d.nmt.name.lower()}  accepted {d.gate.counts['accepted']}  rejected {rejected or 0}"
            f"  watchdog trips {d.watchdog_trips}  freewheel {c.freewheel_cycles}  unknown {c.unknown}"
            f"  malformed {c.malformed}  controller {'present' if self._controller_present else 'absent'}"
        )

    # ---- bus output ------------------------------------------------------------------------
    def _send(self, frame_id: int, signals: Mapping[str, float]) -> None:
        self._send_raw(frame_id, self.encoder.encode(frame_id, signals))

    def _send_raw(self, frame_id: int, data: bytes) -> None:
        self.bus.send(can.Message(arbitration_id=frame_id, data=data, is_extended_id=False))
        self.counters.frames_sent += 1

    @property
    def driver_dead(self) -> bool:
        o = self.driver_outage
        return o is not None and o[0] <= self.t < o[1]

    def _restart_driver(self) -> None:
        """Power-on of a restarted driver: boot state, a fresh command gate (its RAM is gone; the
        rejection counts carry over like the NVRAM statistics), a boot-up heartbeat."""
        counts = dict(self.driver.gate.counts)
        self.driver.reset(self.t)
        self.driver.gate = WheelCommandReceiver(self.driver.key)
        self.driver.gate.counts.update(counts)
        self._send(heartbeat_id(NodeId.DRIVER), {"NmtState": int(NmtState.BOOT_UP)})
        log.warning("motor driver restarted at cycle %d", self.k)

    def _publish(self, truth: RoverTruth) -> None:
        k, d = self.k, self.driver
        if not self._sent_boot:
            for node in (NodeId.SIM, NodeId.DRIVER, NodeId.GPS, NodeId.COMPASS, NodeId.RANGE):
                self._send(heartbeat_id(node), {"NmtState": int(NmtState.BOOT_UP)})
            self._sent_boot = True
        dead = self.driver_dead
        enc = np.clip(self.sensors.encoders(truth), -20.48, 20.47)
        if not dead:  # the encoders are read by the driver
            self._send(
                FrameId.MOTOR_STATUS,
                {"SpeedFL": enc[0], "SpeedFR": enc[1], "SpeedRL": enc[2], "SpeedRR": enc[3]},
            )
        heading = self.sensors.compass(truth) % (2 * math.pi)
        self._send(FrameId.COMPASS, {"Heading": min(heading, 6.2831)})
        ranges = self.sensors.ranges()
        self._send(
            FrameId.RANGE,
            {"Bumper": int(self.sensors.bumper()), "RangeLeft": ranges[0], "RangeRight": ranges[1]},
        )
        out = self.gps_outage is not None and self.gps_outage[0] <= self.t < self.gps_outage[1]
        if k % GPS_EVERY == 0 and not out:
            fix = self.sensors.gps(truth)
            self._send(FrameId.GPS_POSITION, {"Fix": 1, "PosX": fix.x, "PosY": fix.y})
            self._send(FrameId.GPS_ALTITUDE, {"Satellites": 12, "Altitude": fix.z})
        if not dead and (d.changed or k % HEARTBEAT_EVERY == 0):
            self._send(FrameId.DRIVER_STATE, d.state_signals(self.t))
            d.changed = False
        if not dead and k % HEARTBEAT_EVERY == 0:
            self._send(heartbeat_id(NodeId.DRIVER), {"NmtState": int(d.nmt)})
        if k % SLOW_EVERY == 0:
            if not dead:
                self._send(FrameId.DRIVER_DIAG, d.diag_signals())
            for node in (NodeId.SIM, NodeId.GPS, NodeId.COMPASS, NodeId.RANGE):
                self._send(heartbeat_id(node), {"NmtState": int(NmtState.OPERATIONAL)})
        self._send_raw(FrameId.SYNC, encode_sync(self.key, k))

    # ---- bus input -------------------------------------------------------------------------
    def _receive(self) -> None:
        if not self.lockstep or self.driver_dead:  # a dead driver accepts nothing: do not wait
            while (msg := self.bus.recv(0.0)) is not None:
                self._handle(msg)
            self._check_controller()
            return
        deadline = self.wall_clock() + self.lockstep_timeout_s
        while True:
            remaining = deadline - self.wall_clock()
            if remaining <= 0:
                self.counters.freewheel_cycles += 1
                break
            msg = self.bus.recv(remaining)
            if msg is None:
                continue
            if self._handle(msg) is CommandVerdict.ACCEPTED:
                break
        self._check_controller()

    def _check_controller(self) -> None:
        hb = self.controller_heartbeat_t
        present = hb is not None and self.wall_clock() - hb < NODE_LOST_S
        if self._controller_present and not present:
            self.counters.controller_lost += 1
            log.warning("controller heartbeat lost at cycle %d", self.k)
        self._controller_present = present

    def _handle(self, msg: can.Message) -> CommandVerdict | None:
        """Dispatch one received frame; malformed or unknown frames are counted, never raised."""
        self.counters.frames_received += 1
        if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id:
            self.counters.unknown += 1
            return None
        fid = msg.arbitration_id
        data = bytes(msg.data)
        if fid in (FrameId.WHEEL_COMMAND, FrameId.NMT_COMMAND) and self.driver_dead:
            return None  # nobody listens
        if fid == FrameId.WHEEL_COMMAND:
            verdict = self.driver.on_wheel_command(data, self.t, self.k)  # the driver counts verdicts
            if verdict is CommandVerdict.ACCEPTED:
                self.accepted_commands.append(data)
            return verdict
        if fid == FrameId.NMT_COMMAND:
            self.driver.on_nmt_frame(data, self.t, self.k)  # the driver counts verdicts
            return None
        if fid == heartbeat_id(NodeId.CONTROLLER):
            self.controller_heartbeat_t = self.wall_clock()
            return None
        try:
            if len(data) != frame_length(fid):
                self.counters.malformed += 1
                return None
        except DecodeError:
            self.counters.unknown += 1
        return None  # a known frame of another node: not the rover's to act on
