"""The onboard battery ledger: the energy the rover has drawn from its pack, from the driver's reports.

The motor driver reports the pack current and the bus voltage in DRIVER_STATE (``Current`` [A],
``BusVoltage`` [V]; at 10 Hz and on every change of state). Like a battery monitor (a coulomb
counter) the ledger integrates their product over the controller's cycle clock:

    E += V * I * period        for every cycle, (V, I) the last accepted reading

so it needs no clock of its own: the caller passes the cycle index in (:meth:`reading` with the
cycle a frame arrived in, :meth:`advance` once a cycle), and the same frames give the same
figure. What V * I measures is the battery power at the pack terminals, the figure the plant's
battery meter integrates (``econav.firmware_sim.power``); the ledger sees it sampled at 10 Hz
(one physics step's power each time) and quantised to the DBC's 0.1 V and 0.01 A, and over the
fault-free SIL drives it came within 3 % of the meter (``econav.sil.checks.BATTERY_TOLERANCE``).

Hold and gaps. A reading is held until the next one, for at most ``timeout_s`` (by default the
controller's driver-state timeout, SENSOR_TIMEOUT_S = 0.5 s: the age past which it no longer
trusts the driver's state enough to drive; five readings missed in a row). A cycle more than
``timeout_s`` after the held reading's is not integrated: the ledger stops there, and the time
until the next reading is a *gap*, counted (:attr:`gaps`, :attr:`unmetered_s`, the first
MAX_GAP_RECORDS as cycle intervals in :attr:`gap_cycles`). A gap is never filled in from the
readings on either side of it: while the driver is silent (dead, restarting, cut off) the pack's
draw is unknown, and a figure that says what it did not measure is worse than a figure with a
stated hole. It does hold a reading up to the timeout, as a monitor that cannot know the next
reading is late must; the ledger never goes back on what it integrated, so its figure only grows.

The ledger's span is the cycles from its first reading (:attr:`first_cycle`) to the last one it
was advanced through (:attr:`end_cycle`, exclusive), gaps excluded: compare it with a meter over
those cycles.

Trust. DRIVER_STATE is a sensor-class frame: E2E protection (CRC, alive counter), no MAC. The
DBC ranges are the signals' whole raw ranges (0-25.5 V, 0-655.35 A), so the controller also
refuses, as forged, a reading no pack or driver on this rover makes
(:func:`econav.controller.loop.implausible_driver_state`: above the pack's 14.4 V, or above the
driver's 10 A overcurrent trip without its fault). A forger who stays plausible and wins the
alive-counter race (its counter one or a few ahead of the genuine sender's) is believed until
the next genuine reading: at most 14.4 V x 10 A = 144 W held for about two reports (0.2 s,
~29 J) per forged frame, against the rover's 5-60 W. The genuine frame it displaces is refused
(repeated, or stepping back behind the forger's counter), counted as a forgery and in
:attr:`forged`, and three within 10 s latch "bus under attack" (:mod:`econav.controller.loop`).
That bounds the damage but does not undo it: a non-zero :attr:`forged` says the figure may hold
a forger's readings; the ledger is a battery monitor's figure, as good as the bus it listens to.
"""

from __future__ import annotations

from typing import Any, Final

from econav.protocol.timing import SENSOR_TIMEOUT_S

MAX_GAP_RECORDS: Final[int] = 100
"""Gaps recorded as cycle intervals; later ones are only counted."""


class BatteryLedger:
    """Integrates the driver's reported V * I over the cycle clock (see the module docstring)."""

    def __init__(self, period_s: float, timeout_s: float = SENSOR_TIMEOUT_S) -> None:
        if not period_s > 0:
            raise ValueError(f"period_s must be > 0, got {period_s}")
        if not timeout_s >= period_s:
            raise ValueError(f"timeout_s must be at least one period ({period_s} s), got {timeout_s}")
        self.period_s = period_s
        self.hold_cycles = round(timeout_s / period_s)
        """How long a reading is held [cycles]: the reading of cycle r covers cycles r .. r +
        hold_cycles, the ages up to ``timeout_s``, the loop's own rule for a stale driver state."""
        self.energy_j = 0.0
        """Battery energy drawn over the metered cycles [J]."""
        self.readings = 0
        """Readings accepted."""
        self.forged = 0
        """DRIVER_STATE frames the controller found forged while it integrated (a second sender's
        value, or a genuine frame refused for stepping back behind one): a non-zero count means a
        forger's readings may be in :attr:`energy_j`."""
        self.gaps = 0
        """Gaps: stretches of more than ``timeout_s`` without a reading, after the first."""
        self.unmetered_s = 0.0
        """Time inside the gaps [s], not integrated."""
        self.first_cycle: int | None = None
        """Cycle of the first reading: where the span starts (None: no reading yet)."""
        self._until: int | None = None
        """The next cycle to integrate: every cycle before it is settled (metered or in a gap)."""
        self._held: tuple[int, float] | None = None
        """(cycle, power [W]) of the last reading."""
        self._gap_start: int | None = None
        self._gap_records: list[tuple[int, int]] = []

    @property
    def end_cycle(self) -> int | None:
        """The span's end (exclusive): the cycle after the last one advanced through."""
        return self._until

    @property
    def power_w(self) -> float | None:
        """The held reading's power [W]; None before the first reading and inside a gap."""
        if self._held is None or self._gap_start is not None:
            return None
        return self._held[1]

    @property
    def gap_cycles(self) -> list[tuple[int, int]]:
        """The first MAX_GAP_RECORDS gaps as [start, end) cycle intervals, one still open ending
        at :attr:`end_cycle`."""
        gaps = list(self._gap_records)
        if self._gap_start is not None and self._until is not None and len(gaps) < MAX_GAP_RECORDS:
            gaps.append((self._gap_start, self._until))
        return gaps

    def reading(self, k: int, voltage: float, current: float) -> None:
        """An accepted DRIVER_STATE's BusVoltage [V] and Current [A], received in cycle k. The
        cycles before k are settled with the previous reading; this one counts from cycle k on
        (or from the next cycle to integrate, if cycle k was integrated already)."""
        if self._until is None:
            self.first_cycle = self._until = k
        else:
            self.advance(k - 1)
        if self._gap_start is not None:  # the driver speaks again: the gap ends here
            if len(self._gap_records) < MAX_GAP_RECORDS:
                self._gap_records.append((self._gap_start, self._until))
            self._gap_start = None
        self._held = (k, voltage * current)
        self.readings += 1

    def advance(self, k: int) -> None:
        """Integrate through cycle k (all of its period), holding the last reading; call it once
        a cycle. A cycle index that does not move forward changes nothing."""
        if self._until is None or self._held is None or k < self._until:
            return
        held_k, power = self._held
        last_held = held_k + self.hold_cycles  # the last cycle the reading covers
        metered = max(0, min(k, last_held) - self._until + 1)
        self.energy_j += power * metered * self.period_s
        self._until += metered
        if k >= self._until:  # the rest lies past the hold: a gap
            if self._gap_start is None:
                self._gap_start = self._until
                self.gaps += 1
            self.unmetered_s += (k - self._until + 1) * self.period_s
            self._until = k + 1

    def summary(self) -> dict[str, Any]:
        """The ledger's figures, for the controller's summary (controller.json)."""
        return {
            "energy_j": self.energy_j,
            "first_cycle": self.first_cycle,
            "end_cycle": self.end_cycle,
            "readings": self.readings,
            "forged": self.forged,
            "gaps": self.gaps,
            "unmetered_s": self.unmetered_s,
            "gap_cycles": [list(g) for g in self.gap_cycles],
        }
