"""RoverSim over python-can's in-process virtual bus: determinism, bad frames, heartbeats."""

import hashlib
import logging

import can
import pytest

from firmware_sim.rover_sim import RoverSim
from firmware_sim.worldgen import make_world
from protocol.codec import DriveMode, FrameEncoder, FrameId, WheelCommandEncoder
from protocol.secoc import DEVELOPMENT_KEY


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


def drive(world, channel, cycles=60, seed=1, junk=False):
    sim_bus, ctl_bus = pair(channel)
    sim = RoverSim(
        sim_bus, world, DEVELOPMENT_KEY, seed=seed, lockstep_timeout_s=0.01, wall_clock=FakeWall(0.0005)
    )
    enc = WheelCommandEncoder(key=DEVELOPMENT_KEY)
    nmt = FrameEncoder().encode(FrameId.NMT_COMMAND, {"NmtCommand": 1, "NmtNodeId": 0})
    digest = hashlib.sha256()
    try:
        for k in range(cycles):
            if k == 6:
                ctl_bus.send(can.Message(arbitration_id=0, data=nmt, is_extended_id=False))
            if k >= 6:
                ctl_bus.send(
                    can.Message(
                        arbitration_id=0x100,
                        data=enc.encode_command(DriveMode.ENABLE, 6, 6),
                        is_extended_id=False,
                    )
                )
            if junk:
                ctl_bus.send(
                    can.Message(arbitration_id=0x7FF, data=b"\x01", is_extended_id=False)
                )  # unknown id
                ctl_bus.send(
                    can.Message(arbitration_id=0x1A1, data=b"\x01", is_extended_id=False)
                )  # short compass
                ctl_bus.send(
                    can.Message(arbitration_id=0x000, data=b"\x01\x02\x03", is_extended_id=False)
                )  # long NMT
                ctl_bus.send(can.Message(arbitration_id=0x1ABCDE, data=b"", is_extended_id=True))
            sim.step()
            while (m := ctl_bus.recv(0)) is not None:
                digest.update(m.arbitration_id.to_bytes(2, "little") + bytes(m.data))
        return sim, digest.hexdigest(), sim.plant.truth().position.tolist()
    finally:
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
    assert sim_a.driver.gate.counts["accepted"] == 54


def test_bad_frames_are_counted_and_ignored(world):
    sim, _, _ = drive(world, "junk", cycles=20, junk=True)
    # the last cycle's junk is still queued when the run ends
    assert sim.counters.unknown == 2 * 19  # unknown id and the extended frame
    assert sim.counters.malformed == 2 * 19  # short compass, long NMT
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
