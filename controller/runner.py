"""The onboard loop on a real bus: fixed-rate cycles triggered by SYNC or by the controller's timer.

* ``sync`` (default): every SYNC(k) frame from the bus starts cycle k at once; the answer is on
  the bus before the next frame is read. Lockstep simulation and a real CANopen SYNC master
  both drive the loop this way.
* ``timer``: the runner keeps its own period (``rate_hz``) with absolute deadlines
  (start + n * period, so errors do not accumulate), reads the bus until each deadline, then
  runs a cycle; the freshness index is the latest SYNC cycle seen. A cycle that ends past the
  next deadline is an overrun: it is counted and the loop skips to the next future period
  (no burst of catch-up cycles).

Every cycle records its start (the summary's period error is each interval between starts
minus the period), its start error against the ideal start [s] (in sync mode: the SYNC
interval's error against the period), its compute time [s] and, in sync mode, the latency from
receiving SYNC to the wheel command handed to the bus; in sync mode an answer later than one
period after its SYNC counts as an overrun. The clock
and the sleep are passed in; telemetry goes to a sink that must not block
(:class:`econav.controller.telemetry.Telemetry` queues and drops).
"""

from __future__ import annotations

import contextlib
import gc
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import can
import numpy as np
from numpy.typing import NDArray

from econav.controller.loop import CycleOutput, OnboardController
from econav.controller.realtime import RealtimeGrant, RealtimeRequest, enter, leave
from econav.protocol.codec import DriveMode, FrameId
from econav.protocol.timing import CONTROL_DT, CONTROL_HZ

SPIN_S = 0.002
"""Timer mode polls the bus without sleeping for the last SPIN_S before a deadline: a sleeping
wait wakes up to a few ms late on a loaded machine (p99 start error 3.8 ms at 50 Hz)."""
GC_EVERY = 250
"""The collector is off inside the loop; every GC_EVERY cycles the youngest generation is swept."""
DRAIN_MAX_FRAMES = 10_000
"""Most frames :meth:`ControllerRunner.run` discards from the bus before its first cycle."""
STOP_HOLD_CYCLES = 25
"""After the goal, a collision or a latched stop under attack the loop keeps commanding stop this
many cycles, then ends."""


class TelemetrySink(Protocol):
    def publish(self, telemetry: dict[str, Any]) -> None: ...


WINDOW_CYCLES = 30_000
"""Cycles the timing percentiles are taken over: the latest 10 minutes at 50 Hz. Each series
is a preallocated ring of this many samples, so a run of days holds the same memory as one of
minutes (the maxima are over the whole run)."""


class Series:
    """One timing series [s]: the latest WINDOW_CYCLES samples in a ring, and the largest
    magnitude of all. :meth:`add` allocates nothing."""

    def __init__(self, capacity: int = WINDOW_CYCLES) -> None:
        self._ring = np.zeros(capacity)
        self.count = 0
        self.max_abs = 0.0

    def add(self, value: float) -> None:
        self._ring[self.count % len(self._ring)] = value
        self.count += 1
        if abs(value) > self.max_abs:
            self.max_abs = abs(value)

    def values(self) -> NDArray[np.float64]:
        """The samples in the window (in no particular order)."""
        return self._ring[: min(self.count, len(self._ring))]

    def __len__(self) -> int:
        return self.count

    def summary(self) -> dict[str, float] | None:
        """p50, p99 of the magnitudes in the window and the maximum over the run [ms]."""
        if not self.count:
            return None
        a = np.abs(self.values()) * 1e3
        p50, p99 = (float(v) for v in np.percentile(a, (50, 99)))
        return {"p50_ms": p50, "p99_ms": p99, "max_ms": self.max_abs * 1e3}


@dataclass
class LoopStats:
    """Timing of the cycles the runner ran [s] (percentiles over the latest WINDOW_CYCLES)."""

    period: float = CONTROL_DT
    start_error: Series = field(default_factory=Series)
    period_error: Series = field(default_factory=Series)
    """Each interval between consecutive cycle starts minus the period."""
    compute: Series = field(default_factory=Series)
    latency: Series = field(default_factory=Series)
    overruns: int = 0
    cycles: int = 0
    drained: int = 0
    """Frames waiting on the bus when the loop started, discarded unread."""
    last_start: float | None = None
    """Clock time the latest cycle started [s]."""

    def started(self, t: float) -> None:
        """A cycle started at clock time ``t`` [s]."""
        if self.last_start is not None:
            self.period_error.add(t - self.last_start - self.period)
        self.last_start = t

    def summary(self) -> dict[str, Any]:
        return {
            "cycles": self.cycles,
            "overruns": self.overruns,
            "drained_at_start": self.drained,
            "period_error": self.period_error.summary(),
            "start_error": self.start_error.summary(),
            "compute": self.compute.summary(),
            "sync_to_command": self.latency.summary(),
        }


class ControllerRunner:
    def __init__(
        self,
        controller: OnboardController,
        bus: can.BusABC,
        telemetry: TelemetrySink | None = None,
        mode: str = "sync",
        rate_hz: float = CONTROL_HZ,
        clock: Callable[[], float] = time.perf_counter,
        on_cycle: Callable[[CycleOutput], None] | None = None,
        realtime: RealtimeRequest | None = None,
    ) -> None:
        if mode not in ("sync", "timer"):
            raise ValueError(f"mode must be 'sync' or 'timer', got {mode!r}")
        if not (math.isfinite(rate_hz) and rate_hz > 0):
            raise ValueError(f"rate must be > 0 Hz, got {rate_hz}")
        self.controller = controller
        self.bus = bus
        self.telemetry = telemetry
        self.mode = mode
        self.period = 1.0 / rate_hz
        self.clock = clock
        self.on_cycle = on_cycle
        self.realtime = realtime or RealtimeRequest()
        self.granted: RealtimeGrant | None = None
        """What :meth:`run` got of ``realtime`` (None before it runs)."""
        self.stats = LoopStats(period=self.period)
        self.sync_k: int | None = None
        self._held = 0
        self._last_sync_t: float | None = None
        self._own_k = 0
        if abs(controller.config.period_s - self.period) > 1e-9:
            raise ValueError(
                "in sync mode the controller's period must be the SYNC period (CONTROL_DT)"
                if mode == "sync"
                else f"the controller's period_s must be 1 / rate = {self.period} s"
            )

    def _handle(self, msg: can.Message) -> bool:
        """Feed one frame to the controller; True if it was a SYNC."""
        if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id:
            return False
        data = bytes(msg.data)
        if msg.arbitration_id == FrameId.SYNC:
            k = self.controller.on_sync(data, self.clock())
            if k is None:  # refused: a forged, replayed, repeated or too early cycle
                return False
            self.sync_k = k
            return True
        self.controller.receive(msg.arbitration_id, data, self._k_now())
        return False

    def _k_now(self) -> int:
        """The controller's cycle index for frames arriving now."""
        if self.mode == "timer":
            return self._own_k
        return self.sync_k if self.sync_k is not None else 0

    def _run_cycle(self, k: int, t_trigger: float, freshness: int | None) -> bool:
        """One cycle; False when the run is over (goal or collision held long enough)."""
        t0 = self.clock()
        self.stats.started(t0)
        out = self.controller.cycle(k, freshness)
        for frame_id, data in out.frames:
            self.bus.send(can.Message(arbitration_id=frame_id, data=data, is_extended_id=False))
        t1 = self.clock()
        self.stats.compute.add(t1 - t0)
        if self.mode == "sync":
            self.stats.latency.add(t1 - t_trigger)
            if t1 - t_trigger > self.period:  # the answer came after the next SYNC was due
                self.stats.overruns += 1
        self.stats.cycles += 1
        if self.telemetry is not None or self.on_cycle is not None:  # else never built
            out.telemetry["loop"] = {"compute_s": t1 - t0, "overruns": self.stats.overruns}
            if self.telemetry is not None:
                self.telemetry.publish(out.telemetry)
            if self.on_cycle is not None:
                self.on_cycle(out)
        if self.stats.cycles % GC_EVERY == 0:
            gc.collect(0)  # the youngest generation only: tens of microseconds
        if self.controller.halted:
            self._held += 1
            return self._held < STOP_HOLD_CYCLES
        return True

    def final_stop(self, wait_s: float) -> None:
        """Command stop once more before the controller goes away: answer the next accepted SYNC
        (waiting at most ``wait_s`` [s]) with a signed stop, or without one repeat it for the last
        accepted cycle (the driver refuses a repeat, but the bus then ends on a stop; its watchdog
        brakes the wheels 0.2 s after their last accepted command in any case). Bus errors are
        swallowed: this runs on the way out."""
        cycle = self.sync_k
        deadline = self.clock() + wait_s
        with contextlib.suppress(can.CanError, OSError):
            while (remaining := deadline - self.clock()) > 0:
                msg = self.bus.recv(remaining)
                if msg is not None and self._handle(msg):
                    cycle = self.sync_k
                    break
            if cycle is not None:
                data = self.controller.commands.encode_command(DriveMode.STOP, 0.0, 0.0, cycle)
                self.bus.send(
                    can.Message(arbitration_id=FrameId.WHEEL_COMMAND, data=data, is_extended_id=False)
                )

    def run(self, max_cycles: int | None = None, max_seconds: float | None = None) -> LoopStats:
        """Run until the goal or a collision (plus STOP_HOLD_CYCLES), max_cycles or max_seconds,
        the calling thread under ``realtime`` (:mod:`econav.controller.realtime`) meanwhile.

        Raises:
            RealtimeError: the OS refuses the real-time priority or the CPU asked for.
        """
        self.granted = enter(self.realtime)
        gc.collect()
        gc.freeze()  # what exists now is never scanned again
        gc.disable()  # no collector pauses inside the loop: the cycle makes no reference cycles
        try:
            self._drain()
            start = self.clock()
            deadline = math.inf if max_seconds is None else start + max_seconds
            if self.mode == "sync":
                self._run_sync(max_cycles, deadline)
            else:
                self._run_timer(max_cycles, deadline, start)
        finally:
            gc.enable()
            gc.unfreeze()
            leave(self.granted)
        return self.stats

    def _drain(self) -> None:
        """Discard what queued on the bus before the loop ran (the senders' frames while the
        controller loaded its policy): stale, and read in one cycle they would look like a
        second sender walking the alive counters (MAX_FRAMES_PER_CYCLE)."""
        while self.stats.drained < DRAIN_MAX_FRAMES and self.bus.recv(0.0) is not None:
            self.stats.drained += 1

    def _run_sync(self, max_cycles: int | None, deadline: float) -> None:
        while (max_cycles is None or self.stats.cycles < max_cycles) and self.clock() < deadline:
            msg = self.bus.recv(min(0.5, max(deadline - self.clock(), 0.0)))
            if msg is None:
                continue
            t = self.clock()
            if self._handle(msg):
                assert self.sync_k is not None
                if self._last_sync_t is not None:
                    self.stats.start_error.add(t - self._last_sync_t - self.period)
                self._last_sync_t = t
                if not self._run_cycle(self.sync_k, t, self.sync_k):
                    return

    def _run_timer(self, max_cycles: int | None, deadline: float, start: float) -> None:
        n = 1
        while (max_cycles is None or self.stats.cycles < max_cycles) and self.clock() < deadline:
            due = start + n * self.period
            while (now := self.clock()) < due:  # sleep in recv, then poll the last SPIN_S
                wait = due - now - SPIN_S
                msg = self.bus.recv(wait if wait > 0 else 0.0)
                if msg is not None:
                    self._handle(msg)
            t = self.clock()
            self.stats.start_error.add(t - due)
            if not self._run_cycle(self._own_k, t, self.sync_k):
                return
            self._own_k += 1
            end = self.clock()
            next_due = start + (n + 1) * self.period
            if end > next_due:  # overran: skip the periods already missed
                self.stats.overruns += 1
                skip_to = math.floor((end - start) / self.period) + 1
                # the frames of the periods missed are waiting: genuine, not a flood
                self.controller.expect_backlog(self._own_k, skip_to - n)
                n = skip_to
            else:
                n += 1
