"""Giving up a fixed goal the rover no longer gets nearer to (Nav2's progress checker, judged on
the distance to the goal rather than on movement, so that an orbit counts as no progress too).

A fixed-goal policy (the paper's agents: one memorised route) driven off its route can settle
into a limit cycle: near the desert goal, after a run of stale-command stops, the shipped desert
policy alternated left and right spins 0.9 m from the goal for 12 s of one real-time drive
(``delay50`` with its bursts every 4.6 s), and a CI run of ``delay50`` was still driving at its
90 s limit. Each decision
while driving, :class:`ProgressCheck` takes the estimated distance to the goal; when it has not
come ``min_m`` below its reference within ``window_s`` of driving, the controller stops for good
with the reason. Time stopped for another reason (a fault, a stale sensor, the motor driver not
enabled yet) does not count: the window adds the decision period of each decision judged, and
the controller judges only while it drives.

Goal drives (a navigator) do not use it: a battery-optimal route may lead away from the goal
for a long time, and their recovery (:mod:`econav.controller.recovery`) handles a stall.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Final

from econav.errors import ConfigError

MIN_WINDOW_S: Final[float] = 1.0
"""The shortest window [s]: at its top speed on the level (0.70 m/s) the rover needs 0.36 s to
come 0.25 m nearer, so a window much shorter would give up a rover driving at its goal."""


@dataclass(frozen=True)
class ProgressConfig:
    window_s: float = 15.0
    """Driving time within which the rover must get ``min_m`` nearer to the goal [s] (Nav2's
    movement_time_allowance is 10 s; at half speed forward, 0.33 m/s, the rover covers 5 m
    in 15 s)."""
    min_m: float = 0.25
    """How much nearer counts as progress [m] (the GPS noise is 0.05 m)."""

    def __post_init__(self) -> None:
        for name, least in (("window_s", MIN_WINDOW_S), ("min_m", 0.0)):
            v = getattr(self, name)
            number = isinstance(v, int | float) and not isinstance(v, bool)
            ok = number and math.isfinite(v) and (v >= least if least > 0 else v > 0)
            if not ok:
                bound = f">= {least:g}" if least > 0 else "> 0"
                raise ConfigError(f"progress check: {name} must be a finite number {bound}, got {v!r}")

    def reason(self) -> str:
        return f"no progress toward the goal: not {self.min_m:g} m nearer in {self.window_s:g} s of driving"


class ProgressCheck:
    """The reference distance and the decisions since the rover last came ``min_m`` below it."""

    def __init__(self, config: ProgressConfig | None = None) -> None:
        self.config = config or ProgressConfig()
        self.reference_m: float | None = None
        """Goal distance at the last progress [m] (None: no decision yet)."""
        self.since_s = 0.0
        """Driving time judged since then [s]."""

    def update(self, distance_m: float, dt_s: float) -> bool:
        """One decision while driving, at ``distance_m`` [m] from the goal, ``dt_s`` [s] of
        driving after the one before: True once the rover has made no progress for the whole
        window."""
        if not math.isfinite(distance_m):
            return False  # no estimate to judge (the estimator never gives one)
        if self.reference_m is None or distance_m <= self.reference_m - self.config.min_m:
            self.reference_m, self.since_s = distance_m, 0.0
            return False
        self.since_s += dt_s
        return self.since_s >= self.config.window_s - 1e-9  # the sum of decision periods, rounded
