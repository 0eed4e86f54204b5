"""Getting a stuck rover moving again: no progress for a while, then a fixed manoeuvre.

On rough ground a skid-steer rover can stall with its wheels turning: on the rocky kind's
short-wavelength roughness the simulated Pioneer's wheels wedge in a hollow and spin at the
commanded speed while the chassis stays put (their contacts bear 40-60 N each, the motors give
~1 N m). Whichever action wedged it (forward, a slow turn or a spin), another one frees it. With
the pure-pursuit tracker on the battery planner's routes, 24 of 50 held-out rocky drives timed
out that way before this module existed (``results/goal/heldout.txt``, the earlier evaluation).

:class:`Recovery` is fed once a decision (10 Hz) with what the sensors say: the route length
the rover has covered (:attr:`econav.controller.route.RouteProgress.travelled_m`, from the GPS
fix), its compass heading, the action it was driving, on which side the route lies ahead,
whether the range sensors see the way ahead clear and whether the map has room to spin there.
Over the last ``window`` decisions, if the rover has covered less than ``min_progress_m`` of
route and turned less than ``min_turn_rad`` net, it is stuck, and the recovery drives a
manoeuvre instead of the driver's actions, as Nav2's recovery behaviours (spin, back up, wait)
do; the actions are the driver's own table (the rover has no reverse):

| attempt (in a row) | manoeuvre                                                        |
|--------------------|------------------------------------------------------------------|
| 1st, 4th, ...      | rock: spin towards the route 0.3 s, then away 0.3 s              |
| 2nd, 5th, ...      | forward 0.8 s                                                    |
| 3rd, 6th, ...      | rock away then towards, then forward 0.5 s                       |

Where the stuck window was mostly spins, the cycle starts at the forward manoeuvre instead. No
manoeuvre drives forward when the range sensors see a hit within CLEAR_AHEAD_M, and none spins
where a mapped obstacle is nearer than SPIN_CLEAR_M (a spinning chassis sweeps its footprint
radius: a rock beside a tree hit it); what is left of a manoeuvre then is driven, and where
nothing is the rover waits for the next window.
After a manoeuvre the window starts afresh, and a window with progress resets the attempt count.
The driver (policy or tracker) takes over after each. The pose comes from the caller.
"""

from __future__ import annotations

import collections
import math
from dataclasses import dataclass
from typing import Final

from econav.controller.actions import ACTION_NAMES
from econav.controller.angles import wrap
from econav.errors import ConfigError
from econav.protocol.vehicle import VEHICLE

FORWARD, LEFT_SPIN, RIGHT_SPIN = (ACTION_NAMES.index(n) for n in ("forward", "left_spin", "right_spin"))
CLEAR_AHEAD_M: Final = 0.8
"""Range reading at or below which the way ahead is not clear for a forward manoeuvre [m] (it
drives ~0.4 m)."""
SPIN_CLEAR_M: Final = VEHICLE.footprint_radius + 0.15
"""Least distance from the rover's centre to a mapped obstacle's edge for a manoeuvre to spin [m]."""
ROUTE_SIDE_M: Final = 1.0
"""Distance along the route of the point whose side says which way the route lies [m]."""


@dataclass(frozen=True)
class RecoveryConfig:
    """When the rover counts as stuck, and the manoeuvres' lengths (decisions at 10 Hz)."""

    window: int = 30
    """Decisions over which progress is judged (3 s)."""
    min_progress_m: float = 0.25
    """Route length the rover must cover over the window not to be stuck [m] (a slow turn
    covers ~0.75 m in 3 s, the GPS noise 0.05 m)."""
    min_turn_rad: float = 0.35
    """Net heading change over the window that also counts as moving [rad] (a spin turns
    ~1.5 rad/s)."""
    spin_decisions: int = 3
    """Decisions of each spin of a rock."""
    forward_decisions: int = 8
    """Decisions of the forward manoeuvre."""
    forward_after_rock: int = 5
    """Decisions forward after the third manoeuvre's rock."""

    def __post_init__(self) -> None:
        for name in ("window", "spin_decisions", "forward_decisions", "forward_after_rock"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ConfigError(f"recovery: {name} must be an integer >= 1, got {v!r}")
        for name in ("min_progress_m", "min_turn_rad"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ConfigError(f"recovery: {name} must be > 0, got {v!r}")


class Recovery:
    """The stuck detector and its manoeuvres (module docstring)."""

    def __init__(self, config: RecoveryConfig | None = None) -> None:
        self.config = config or RecoveryConfig()
        self._history: collections.deque[tuple[float, float, int]] = collections.deque(
            maxlen=self.config.window
        )
        self._plan: list[int] = []
        self._attempts = 0
        self.manoeuvres = 0
        """Manoeuvres started since the last :meth:`reset`."""

    def reset(self) -> None:
        """Forget the history (a new route or episode); the manoeuvre count is kept."""
        self._history.clear()
        self._plan.clear()
        self._attempts = 0

    @property
    def active(self) -> bool:
        """Whether a manoeuvre is under way."""
        return bool(self._plan)

    def update(
        self,
        travelled_m: float,
        heading: float,
        last_action: int | None,
        route_left: bool,
        clear_ahead: bool,
        spin_clear: bool,
    ) -> int | None:
        """Once a decision: the action to drive instead of the driver's, or None.

        ``travelled_m`` [m] and ``heading`` [rad] are the sensed route progress and heading,
        ``last_action`` what the rover drove since the last decision (None: stopped),
        ``route_left`` whether the route ahead lies to the rover's left, ``clear_ahead`` whether
        the range sensors see nothing within CLEAR_AHEAD_M, ``spin_clear`` whether the map has
        no obstacle within SPIN_CLEAR_M. A value that is not finite counts as no
        progress and no turn."""
        if self._plan:
            action = self._plan.pop(0)
            if not self._plan:
                self._history.clear()
            return action
        if last_action is None or not (math.isfinite(travelled_m) and math.isfinite(heading)):
            self._history.clear()  # stopped or blind: not stuck, and no window to judge
            return None
        self._history.append((travelled_m, heading, last_action))
        c = self.config
        if len(self._history) < c.window:
            return None
        s0, h0, _ = self._history[0]
        if travelled_m - s0 >= c.min_progress_m or abs(wrap(heading - h0)) >= c.min_turn_rad:
            self._attempts = 0
            return None
        spins = sum(a in (LEFT_SPIN, RIGHT_SPIN) for _, _, a in self._history)
        toward, away = (LEFT_SPIN, RIGHT_SPIN) if route_left else (RIGHT_SPIN, LEFT_SPIN)
        n, ahead = c.spin_decisions, c.forward_after_rock
        rock, forward = [toward] * n + [away] * n, [FORWARD] * c.forward_decisions
        both = [away] * n + [toward] * n + [FORWARD] * ahead
        cycle = [forward, rock, both] if spins > c.window // 2 else [rock, forward, both]
        plan = cycle[self._attempts % len(cycle)]
        self._attempts += 1
        self._history.clear()
        self._plan = [a for a in plan if (a == FORWARD and clear_ahead) or (a != FORWARD and spin_clear)]
        if not self._plan:
            return None
        self.manoeuvres += 1
        return self._plan.pop(0)
