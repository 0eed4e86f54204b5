"""The CAN issue's acceptance test: hub, sim and a python-can client in separate processes."""

import time

import can
import cantools
from canproc import client, hub, process, wait_for_port

from econav.protocol.codec import (
    DBC,
    DriveMode,
    DriverState,
    FrameEncoder,
    FrameId,
    NmtCommand,
    NmtState,
    WheelCommandEncoder,
    decode,
)
from econav.protocol.e2e import protect
from econav.protocol.nmt import encode_nmt
from econav.protocol.secoc import DEVELOPMENT_KEY
from econav.protocol.timing import CONTROL_DT


class Controller:
    """A minimal controller on the bus: answers each SYNC, records what it hears."""

    def __init__(self, bus):
        self.bus = bus
        self.enc = WheelCommandEncoder(key=DEVELOPMENT_KEY)
        self.frames = FrameEncoder()
        self.sync = 0
        self.gps = []
        self.wheels = []
        self.states = []
        self.diag = None
        self.heartbeats = {}
        self.sent = []

    def send(self, frame_id, data):
        self.bus.send(can.Message(arbitration_id=frame_id, data=data, is_extended_id=False))

    def nmt_start(self):
        self.send(FrameId.NMT_COMMAND, encode_nmt(DEVELOPMENT_KEY, NmtCommand.START, 0x10, self.cycle))

    def cycles(self, n, mode=DriveMode.ENABLE, speed=6.0, before_command=None, answer=True, timeout=60.0):
        """Run n SYNC cycles, answering each with a command unless ``answer`` is False."""
        end = self.sync + n
        deadline = time.monotonic() + timeout
        while self.sync < end and time.monotonic() < deadline:
            m = self.bus.recv(1.0)
            if m is None:
                continue
            fid, data = m.arbitration_id, bytes(m.data)
            if fid == FrameId.SYNC:
                self.sync += 1
                self.cycle = int(decode(fid, data)["Cycle"])
                if before_command:
                    before_command(self)
                if answer:
                    frame = self.enc.encode_command(mode, speed, speed, self.cycle)
                    self.sent.append(frame)
                    self.send(FrameId.WHEEL_COMMAND, frame)
                if self.sync % 5 == 0:
                    self.send(0x701, bytes([int(NmtState.OPERATIONAL)]))
            elif fid == FrameId.GPS_POSITION:
                self.gps.append((self.sync, decode(fid, data)))
            elif fid == FrameId.MOTOR_STATUS:
                self.wheels.append((self.sync, decode(fid, data)))
            elif fid == FrameId.DRIVER_STATE:
                self.states.append((self.sync, decode(fid, data)))
            elif fid == FrameId.DRIVER_DIAG:
                self.diag = decode(fid, data)
            elif 0x700 < fid < 0x780:
                self.heartbeats[fid] = decode(fid, data)["NmtState"]
        assert self.sync == end, "the sim stopped sending SYNC"


def test_drive_watchdog_rejections_and_log(tmp_path):
    log = tmp_path / "bus.log"
    with hub(tmp_path, "--log", str(log)) as port:
        sim_args = [
            "sim",
            "--world",
            "desert",
            "--can-port",
            str(port),
            "--max-seconds",
            "100",
            "--status-every",
            "0",
        ]
        with process(sim_args, tmp_path / "sim.out") as sim:
            wait_for_port(port, sim)
            bus = client(port)
            try:
                c = Controller(bus)
                c.cycles(10, answer=False)  # boot: the driver reaches pre-operational
                c.nmt_start()
                c.cycles(150)  # 3 s of full forward

                # drives: encoders and GPS move
                speeds = [w["SpeedFL"] for _, w in c.wheels[-20:]]
                assert min(speeds) > 5.0
                xs = [g["PosX"] for _, g in c.gps]
                assert xs[-1] - xs[0] > 1.0
                assert c.heartbeats[0x710] == int(NmtState.OPERATIONAL)
                assert any(s["State"] == DriverState.ENABLED for _, s in c.states)

                # stop commanding: the watchdog brakes within 200 ms of the last command
                last = c.sync
                c.cycles(25, answer=False)
                fault = next(k for k, s in c.states if k > last and s["State"] == DriverState.FAULT)
                assert (fault - last) * CONTROL_DT <= 0.2 + 2 * CONTROL_DT
                assert c.states[-1][1]["FaultWatchdog"] == 1
                stopped = next(k for k, w in c.wheels if k > last and abs(w["SpeedFL"]) < 0.3)
                assert (stopped - last) * CONTROL_DT <= 0.2 + 0.2  # watchdog + braking from 6 rad/s

                # recover, then inject a forged, a replayed and a corrupted command each cycle
                c.cycles(2, mode=DriveMode.FAULT_RESET, speed=0.0)
                c.cycles(5)
                replay = c.sent[-3]

                def inject(ctl):
                    forged = bytearray(ctl.sent[-1])
                    forged[3] ^= 0x08
                    protect(0x100, forged, forged[1] & 0x0F)
                    corrupt = bytearray(ctl.sent[-1])
                    corrupt[4] ^= 0x01
                    for frame in (bytes(forged), replay, bytes(corrupt)):
                        ctl.send(FrameId.WHEEL_COMMAND, frame)

                c.cycles(60, before_command=inject)  # a DRIVER_DIAG goes out once a second
                assert c.diag is not None
                assert c.diag["RejectedMac"] >= 50
                assert c.diag["RejectedReplay"] >= 50
                assert c.diag["RejectedCrc"] >= 50
                assert min(w["SpeedFL"] for _, w in c.wheels[-20:]) > 5.0  # unaffected
            finally:
                bus.shutdown()
    # every frame on the recorded log decodes with the DBC
    db = cantools.database.load_string(DBC.read_text(), database_format="dbc")
    frames = list(can.LogReader(str(log)))
    assert len(frames) > 1000
    ids = set()
    for m in frames:
        db.decode_message(m.arbitration_id, bytes(m.data))
        ids.add(m.arbitration_id)
    assert {
        FrameId.SYNC,
        FrameId.WHEEL_COMMAND,
        FrameId.MOTOR_STATUS,
        FrameId.GPS_POSITION,
        FrameId.RANGE,
    } <= ids
