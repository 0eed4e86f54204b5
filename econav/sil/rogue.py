"""The rogue node of the ``rogue`` fault: a bus client that answers every SYNC with a wheel
command forged under the wrong key and a replay of the last genuine command, so the scenario
can check that the motor driver refuses both."""

from __future__ import annotations

import threading

from econav.protocol.bus import hub_client


def rogue(port: int, stop: threading.Event) -> dict[str, int]:
    """Forge and replay wheel commands against the driver until ``stop``; how many of each were sent."""
    import can

    from econav.protocol.codec import DriveMode, FrameId, WheelCommandEncoder, decode

    sent = {"forged": 0, "replayed": 0}
    bus = hub_client(port)
    forger = WheelCommandEncoder(key=b"\x13" * 16)  # the wrong key: every MAC is bad
    last: bytes | None = None
    try:
        while not stop.is_set():
            m = bus.recv(0.05)
            if m is None:
                continue
            if m.arbitration_id == FrameId.WHEEL_COMMAND:
                last = bytes(m.data)  # a genuine command: replay it later
            elif m.arbitration_id == FrameId.SYNC:
                k = int(decode(FrameId.SYNC, bytes(m.data))["Cycle"])
                frames = [forger.encode_command(DriveMode.ENABLE, 6.0, -6.0, k)]
                sent["forged"] += 1
                if last is not None:
                    frames.append(last)
                    sent["replayed"] += 1
                for data in frames:
                    bus.send(
                        can.Message(arbitration_id=FrameId.WHEEL_COMMAND, data=data, is_extended_id=False)
                    )
    finally:
        bus.shutdown()
    return sent
