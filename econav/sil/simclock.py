"""The sim's clock as the SIL sees it on the bus: the cycle index of its SYNC frames, so a run
can act at a point of sim time whatever the machine's load."""

from __future__ import annotations

import time
from collections.abc import Callable

from econav.protocol.bus import hub_client


def await_sim_cycle(port: int, cycle: int, timeout_s: float, alive: Callable[[], bool]) -> int | None:
    """Return the SYNC cycle index once the sim's SYNC on the bus reaches ``cycle``; None after
    ``timeout_s`` [s] or when ``alive()`` turns false (the sim or controller ended first)."""
    from econav.protocol.codec import FrameId, decode

    bus = hub_client(port)
    deadline = time.monotonic() + timeout_s
    try:
        while time.monotonic() < deadline and alive():
            m = bus.recv(0.1)
            if m is not None and m.arbitration_id == FrameId.SYNC:
                k = int(decode(FrameId.SYNC, bytes(m.data))["Cycle"])
                if k >= cycle:
                    return k
    finally:
        bus.shutdown()
    return None
