"""The rogue node of the ``rogue`` fault: a bus client that answers SYNC with a wheel command
forged under the wrong key and a replay of the last genuine command, so the scenario can check
that the motor driver refuses both.

It answers only the newest SYNC it has heard, so it sends at most one forged and one
replayed command a cycle, under the driver's 100 bad MACs a second. Answering every queued
SYNC, a rogue that fell 50 cycles behind on a loaded machine sent them in one burst, the
driver rightly raised FaultAuthentication (the ``auth_dos`` attack's answer), and the
scenario's outcome depended on the machine's load."""

from __future__ import annotations

import contextlib
import threading

from econav.protocol.bus import hub_client

DRAIN_MAX = 1000
"""Most queued frames the rogue reads before it answers the newest SYNC among them."""


def rogue(port: int, stop: threading.Event) -> dict[str, int]:
    """Forge and replay wheel commands against the driver until ``stop``; how many of each were sent."""
    import can

    from econav.errors import DecodeError
    from econav.protocol.codec import DriveMode, FrameId, WheelCommandEncoder, decode

    sent = {"forged": 0, "replayed": 0}
    bus = hub_client(port)
    forger = WheelCommandEncoder(key=b"\x13" * 16)  # the wrong key: every MAC is bad
    last: bytes | None = None
    try:
        while not stop.is_set():
            k: int | None = None
            m = bus.recv(0.05)
            for _ in range(DRAIN_MAX):  # read what is queued; answer only the newest SYNC
                if m is None:
                    break
                if m.arbitration_id == FrameId.WHEEL_COMMAND:
                    last = bytes(m.data)  # a genuine command: replay it later
                elif m.arbitration_id == FrameId.SYNC:
                    with contextlib.suppress(DecodeError):
                        k = int(decode(FrameId.SYNC, bytes(m.data))["Cycle"])
                m = bus.recv(0.0)
            if k is None:
                continue
            frames = [forger.encode_command(DriveMode.ENABLE, 6.0, -6.0, k)]
            sent["forged"] += 1
            if last is not None:
                frames.append(last)
                sent["replayed"] += 1
            for data in frames:
                bus.send(can.Message(arbitration_id=FrameId.WHEEL_COMMAND, data=data, is_extended_id=False))
    finally:
        bus.shutdown()
    return sent
