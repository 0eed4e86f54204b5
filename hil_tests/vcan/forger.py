"""A third process on a SocketCAN bus during a drive: for the newest SYNC it hears it sends a
wheel command signed with the wrong key and a replay of the last genuine command, and every
ERROR_EVERY cycles an error frame; on SIGTERM it writes what it sent as JSON (counts, and the
payloads of the forged commands in hex, to be looked for among those the driver accepted).

    python hil_tests/vcan/forger.py --channel vcan0 --out sent.json

The motor driver must refuse every forged and replayed command (its ``mac`` and ``replay``
counters), and the controller and the driver must drive on through the error frames.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import signal
import sys
from pathlib import Path

import can

from econav.errors import DecodeError
from econav.protocol.codec import DriveMode, FrameId, WheelCommandEncoder, decode

WRONG_KEY = b"\x13" * 16
ERROR_EVERY = 10
"""An error frame (CAN_ERR_FLAG, controller problem) every this many SYNCs."""
DRAIN_MAX = 1000


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--channel", default="vcan0")
    p.add_argument("--out", type=Path, required=True)
    args = p.parse_args()
    stopping = {"now": False}
    signal.signal(signal.SIGTERM, lambda *_: stopping.update(now=True))
    bus = can.Bus(interface="socketcan", channel=args.channel)
    forger = WheelCommandEncoder(key=WRONG_KEY)
    sent = {"forged": 0, "replayed": 0, "error_frames": 0, "syncs_heard": 0}
    forged: list[str] = []
    last: bytes | None = None
    print("forger: on the bus", flush=True)
    try:
        while not stopping["now"]:
            k: int | None = None
            m = bus.recv(0.05)
            for _ in range(DRAIN_MAX):  # answer only the newest SYNC among those queued
                if m is None:
                    break
                if m.arbitration_id == FrameId.WHEEL_COMMAND and not m.is_error_frame:
                    last = bytes(m.data)
                elif m.arbitration_id == FrameId.SYNC and not m.is_error_frame:
                    with contextlib.suppress(DecodeError):
                        k = int(decode(FrameId.SYNC, bytes(m.data))["Cycle"])
                        sent["syncs_heard"] += 1
                m = bus.recv(0.0)
            if k is None:
                continue
            frames = [forger.encode_command(DriveMode.ENABLE, 6.0, -6.0, k)]
            sent["forged"] += 1
            forged.append(frames[0].hex())
            if last is not None:
                frames.append(last)
                sent["replayed"] += 1
            for data in frames:
                bus.send(can.Message(arbitration_id=FrameId.WHEEL_COMMAND, data=data, is_extended_id=False))
            if k % ERROR_EVERY == 0:
                data = bytes([0, 0x04, 0, 0, 0, 0, 0, 0])  # CAN_ERR_CRTL: RX warning, as a controller says
                error = can.Message(arbitration_id=4, is_error_frame=True, is_extended_id=False, data=data)
                bus.send(error)
                sent["error_frames"] += 1
    finally:
        bus.shutdown()
        args.out.write_text(json.dumps({**sent, "forged_payloads": forged}) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
