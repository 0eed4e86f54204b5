"""Giving up a fixed goal the rover no longer gets nearer to (Nav2's progress checker, judged on
the distance to the goal rather than on movement, so that an orbit counts as no progress too).

A fixed-goal policy (the paper's agents: one memorised route) driven off its route can settle
into a limit cycle: near the desert goal, after a run of stale-command stops, the shipped desert
policy alternated left and right spins 0.9 m from the goal for 12 s of one real-time drive
(``delay50`` with its bursts every 4.6 s), and a CI run of ``delay50`` was still driving at its
90 s limit. Each decision
while driving, :class:`ProgressCheck` takes the estimated distance to the goal; when it has not
come ``min_m`` below its reference within ``window_s`` of driving, the controller stops for good
with the reason. Time stopped for another reason (a fault, a stale sensor) does not count: the
window counts decisions, and the controller decides only while it may drive.

Goal drives (a navigator) do not use it: a battery-optimal route may lead away from the goal
for a long time, and their recovery (:mod:`econav.controller.recovery`) handles a stall.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from econav.errors import ConfigError
from econav.protocol.timing import DECISION_DT


@dataclass(frozen=True)
class ProgressConfig:
    window_s: float = 15.0
    """Driving time within which the rover must get ``min_m`` nearer to the goal [s] (Nav2's
    movement_time_allowance is 10 s; at half speed forward, 0.33 m/s, the rover covers 5 m
    in 15 s)."""
    min_m: float = 0.25
    """How much nearer counts as progress [m] (the GPS noise is 0.05 m)."""

    def __post_init__(self) -> None:
        for name in ("window_s", "min_m"):
            v = getattr(self, name)
            if isinstance(v, bool) or not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ConfigError(f"progress check: {name} must be a finite number > 0, got {v!r}")

    @property
    def window(self) -> int:
        """The window in decisions (one every DECISION_DT)."""
        return max(1, round(self.window_s / DECISION_DT))

    def reason(self) -> str:
        return f"no progress toward the goal: not {self.min_m:g} m nearer in {self.window_s:g} s of driving"


class ProgressCheck:
    """The reference distance and the decisions since the rover last came ``min_m`` below it."""

    def __init__(self, config: ProgressConfig | None = None) -> None:
        self.config = config or ProgressConfig()
        self.reference_m: float | None = None
        """Goal distance at the last progress [m] (None: no decision yet)."""
        self.since = 0
        """Decisions since then."""

    def update(self, distance_m: float) -> bool:
        """One decision while driving, at ``distance_m`` [m] from the goal: True once the rover
        has made no progress for the whole window."""
        if not math.isfinite(distance_m):
            return False  # no estimate to judge (the estimator never gives one)
        if self.reference_m is None or distance_m <= self.reference_m - self.config.min_m:
            self.reference_m, self.since = distance_m, 0
            return False
        self.since += 1
        return self.since >= self.config.window
