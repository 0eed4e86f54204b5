"""The SIL's own client on a bus it did not start (``econav demo`` or ``econav sil`` with
``--can-interface ...``, e.g. SocketCAN on vcan0): python-can's logger writes every frame it
hears to the run folder's can.log, as the hub does on its own bus, and the same frames give the
sim's clock (the cycle of the latest SYNC), so a run can act at a point of sim time."""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

NOTIFIER_TIMEOUT_S = 0.1
"""How long the tap's reader waits in one recv [s] (how soon close() returns)."""


class BusTap:
    """A python-can Notifier on the bus ``config`` names with two listeners: can.Logger on
    ``log`` (a .log suffix: candump -L format) and the SYNC clock. Open it before the
    controller and the sim join the bus, close it after they leave.

    Raises:
        CommandError: the bus cannot be opened.
    """

    def __init__(self, config: dict[str, Any], log: Path) -> None:
        import can

        from econav.commands.canbus import open_config

        self.bus = open_config(config)
        self.frames = 0
        self._cycle: int | None = None
        self._changed = threading.Condition()
        self._logger = can.Logger(str(log))
        self._notifier = can.Notifier(self.bus, [self._logger, self._on_message], timeout=NOTIFIER_TIMEOUT_S)

    def _on_message(self, msg: Any) -> None:
        from econav.errors import DecodeError
        from econav.protocol.codec import FrameId, decode

        self.frames += 1
        if msg.arbitration_id != FrameId.SYNC or msg.is_error_frame or msg.is_extended_id:
            return
        with contextlib.suppress(DecodeError):
            k = int(decode(FrameId.SYNC, bytes(msg.data))["Cycle"])
            with self._changed:
                self._cycle = k
                self._changed.notify_all()

    def await_cycle(self, cycle: int, timeout_s: float, alive: Callable[[], bool]) -> int | None:
        """The SYNC cycle once the sim's SYNC reaches ``cycle``; None after ``timeout_s`` [s] or
        when ``alive()`` turns false (as :func:`econav.sil.simclock.await_sim_cycle`)."""
        deadline = time.monotonic() + timeout_s
        with self._changed:
            while time.monotonic() < deadline and alive():
                if self._cycle is not None and self._cycle >= cycle:
                    return self._cycle
                self._changed.wait(0.1)
        return None

    def close(self) -> None:
        """Stop reading, close can.log and the bus."""
        self._notifier.stop()
        self._logger.stop()
        self.bus.shutdown()
