"""RoverSim over python-can's in-process virtual bus: determinism, bad frames, heartbeats."""

import hashlib
import logging
import threading

import can
import pytest

from econav.firmware_sim.rover_sim import RoverSim
from econav.firmware_sim.worldgen import make_world
from econav.protocol.codec import DriveMode, DriverState, FrameId, NmtCommand, WheelCommandEncoder, decode
from econav.protocol.nmt import encode_nmt
from econav.protocol.secoc import DEVELOPMENT_KEY


@pytest.fixture(scope="module")
def world():
    return make_world("forest")


def pair(channel):
    return (
        can.Bus(interface="virtual", channel=channel, receive_own_messages=False),
        can.Bus(interface="virtual", channel=channel, receive_own_messages=False),
    )


class FakeWall:
    """A wall clock that advances by ``step`` each time it is read."""

    def __init__(self, step):
        self.t = 0.0
        self.step = step

    def __call__(self):
        self.t += self.step
        return self.t


class Responder(threading.Thread):
    """A controller on the other end: answers every SYNC with a signed command for its cycle.

    It records every frame it hears; ``late`` = a cycle whose answer it holds back and sends
    only after the next SYNC, i.e. too late.
    """

    def __init__(self, bus, late=None, junk=False):
        super().__init__(daemon=True)
        self.bus, self.late, self.junk = bus, late, junk
        self.enc = WheelCommandEncoder(key=DEVELOPMENT_KEY)
        self.digest = hashlib.sha256()
        self.stop = threading.Event()
        self.held = None

    def send(self, frame_id, data, extended=False):
        self.bus.send(can.Message(arbitration_id=frame_id, data=data, is_extended_id=extended))

    def run(self):
        while not self.stop.is_set():
            m = self.bus.recv(0.05)
            if m is None:
                continue
            self.digest.update(m.arbitration_id.to_bytes(2, "little") + bytes(m.data))
            if m.arbitration_id != FrameId.SYNC:
                continue
            k = int(decode(FrameId.SYNC, bytes(m.data))["Cycle"])
            if k == 6:
                self.send(FrameId.NMT_COMMAND, encode_nmt(DEVELOPMENT_KEY, NmtCommand.START, 0, k))
            if self.junk:
                self.send(0x7FF, b"\x01")  # unknown id
                self.send(0x1A1, b"\x01")  # short compass
                self.send(0x000, b"\x01\x02\x03")  # long NMT
                self.send(0x1ABCDE, b"", extended=True)
            command = self.enc.encode_command(DriveMode.ENABLE, 6, 6, cycle=k)
            if self.held is not None:
                self.send(FrameId.WHEEL_COMMAND, self.held)
                self.held = None
            if k == self.late:
                self.held = command
            elif k >= 6:
                self.send(FrameId.WHEEL_COMMAND, command)


def drive(world, channel, cycles=60, seed=1, **responder):
    sim_bus, ctl_bus = pair(channel)
    sim = RoverSim(sim_bus, world, DEVELOPMENT_KEY, seed=seed, lockstep_timeout_s=0.05)
    ctl = Responder(ctl_bus, **responder)
    ctl.start()
    try:
        for _ in range(cycles):
            sim.step()
        return sim, ctl.digest.hexdigest(), sim.plant.truth().position.tolist()
    finally:
        ctl.stop.set()
        ctl.join()
        sim.close()
        sim_bus.shutdown()
        ctl_bus.shutdown()


def test_lockstep_runs_with_one_seed_give_identical_traffic(world):
    sim_a, a, pos_a = drive(world, "det-a")
    _, b, pos_b = drive(world, "det-b")
    _, c, _ = drive(world, "det-c", seed=2)
    assert a == b
    assert pos_a == pos_b
    assert a != c  # the sensor noise seed shows in the frames
    assert sim_a.driver.gate.counts["accepted"] == 60 - 6
    assert sim_a.counters.freewheel_cycles == 6  # no answers before NMT start at cycle 6
    assert sim_a.driver.nmt_gate.counts["accepted"] == 1 and sim_a.driver.state == DriverState.ENABLED
    assert len(sim_a.accepted_commands) == 54


def test_a_late_answer_is_refused_and_the_next_cycle_waits_for_its_own(world):
    sim, _, _ = drive(world, "late", cycles=30, late=20)
    gate = sim.driver.gate.counts
    assert gate["replay"] == 1  # the answer to SYNC 20, arriving in cycle 21: stale
    assert gate["accepted"] == 30 - 6 - 1
    assert sim.counters.freewheel_cycles == 6 + 1  # cycle 20 timed out
    assert sim.driver.gate.auth.last == 29


def test_bad_frames_are_counted_and_ignored(world):
    sim, _, _ = drive(world, "junk", cycles=20, junk=True)
    # junk for cycle k is read while waiting for cycle k's command (from cycle 6 on) or
    # until the timeout, so every cycle's four junk frames are seen
    assert sim.counters.unknown == 2 * 20  # unknown id and the extended frame
    assert sim.counters.malformed == 20  # short compass
    assert sim.driver.nmt_gate.counts["malformed"] == 20  # long NMT: the driver's gate refuses it
    assert sim.driver.gate.counts["accepted"] == 14


def test_a_lost_controller_is_noticed_by_heartbeat(world, caplog):
    sim_bus, ctl_bus = pair("hb")
    sim = RoverSim(sim_bus, world, DEVELOPMENT_KEY, lockstep=False, wall_clock=FakeWall(0.02))
    try:
        with caplog.at_level(logging.WARNING, logger="econav.sim"):
            for k in range(100):
                if k < 30:
                    ctl_bus.send(can.Message(arbitration_id=0x701, data=b"\x05", is_extended_id=False))
                sim.step()
        assert sim.counters.controller_lost == 1
        assert "controller heartbeat lost" in caplog.text
    finally:
        sim.close()
        sim_bus.shutdown()
        ctl_bus.shutdown()
