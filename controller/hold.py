"""Holding a goal-conditioned policy's last action against a near-equal greedy one (opt-in).

The shipped goal policy switches action 1.8x as often as the pure-pursuit tracker on the same
routes (``benchmarks/action_switches.py``), and every switch between a spin and a drive costs
battery that the ride along the route does not need. Each decision, :class:`ActionHold` keeps
the action it chose last while that action's Q-value is within ``margin`` of the greedy one's
and neither range sensor sees anything nearer than 1.9 m (:data:`CLEAR_RANGE_M`); otherwise it
takes the greedy action. Only an action the hold chose and the rover then drove is kept: after
a stop, a recovery manoeuvre or the collision guard's spin the policy's choice stands.

A margin of 0 is the greedy policy, and the default. With 0.4 the held-out evaluation
(``results/goal/heldout_hold.txt`` against ``heldout.txt``) spent 0.954x the greedy drives'
battery on the pairs both complete and met the hills target (0.786x the shortest route against
0.881x), but the forest's collisions went 4 % -> 8 % and the arrivals 94 % -> 92 %, so
``econav run --hold-margin`` and ``econav evaluate --hold-margin`` turn it on for a user who
would trade one for the other. The margin is in the units of the shipped policy's Q-values (its
return); 0.4 was chosen on drives of training-pool worlds (``benchmarks/hold_margin.py``), never
on the held-out ones.

Fixed-goal (paper) policies are driven greedily, as the paper drives them.
"""

from __future__ import annotations

import math
from typing import Final

import numpy as np
from numpy.typing import NDArray

from econav.controller.state import OBS_NAMES, proximity
from econav.errors import ConfigError
from econav.protocol.vehicle import RANGE_SENSORS

HOLD_MARGIN: Final[float] = 0.0
"""Q-value margin within which the last action is kept (goal-conditioned drives); 0: greedy."""
RANGE_ENTRIES: Final[tuple[int, ...]] = (OBS_NAMES.index("range_left"), OBS_NAMES.index("range_right"))
"""The state's range-sensor proximities: 0 where the sensor sees nothing within its reach."""
CLEAR_RANGE_M: Final[float] = RANGE_SENSORS.range_max - 0.1
"""A reading at or beyond this counts as nothing in sight [m]: the sensor's reach less 0.1 m, ten
times the simulated sensors' noise (σ 0.01 m), which puts half of the readings of open ground
just inside the reach."""
CLEAR_PROXIMITY: Final[float] = float(proximity([CLEAR_RANGE_M])[0])
""":data:`CLEAR_RANGE_M` as the state's proximity (:func:`econav.controller.state.proximity`)."""


def range_clear(obs: NDArray[np.float32]) -> bool:
    """Whether neither range sensor of the state ``obs`` sees anything nearer than
    :data:`CLEAR_RANGE_M`."""
    return all(float(obs[i]) < CLEAR_PROXIMITY for i in RANGE_ENTRIES)


class ActionHold:
    """The action of each decision from the policy's Q-values, the last one kept within the margin."""

    def __init__(self, margin: float = HOLD_MARGIN) -> None:
        number = isinstance(margin, int | float) and not isinstance(margin, bool)
        if not (number and math.isfinite(margin) and margin >= 0):
            raise ConfigError(f"action hold margin must be a finite number >= 0, got {margin!r}")
        self.margin = float(margin)
        self.last: int | None = None
        """The action chosen last (None: none since :meth:`reset`)."""
        self.held = 0
        """Decisions at which the last action was kept over a different greedy one."""

    def choose(self, best: int, q: NDArray[np.float32], obs: NDArray[np.float32], driven: int | None) -> int:
        """The action to drive for the policy's greedy action ``best``, its Q-values ``q`` (one
        per action) and the state ``obs`` it saw, ``driven`` being the action driven since the
        last decision (None: the rover stood). Only an action this hold chose and that was then
        driven is kept: after a stop, a recovery manoeuvre or the collision guard's spin the
        policy's choice stands, as it does where a range sensor sees something."""
        last = self.last if driven is not None and driven == self.last else None
        clear = range_clear(obs)
        if clear and last is not None and last != best and float(q[last]) > float(q[best]) - self.margin:
            self.held += 1
            return last
        self.last = best
        return best

    def reset(self) -> None:
        """Forget the last action (a new goal, or the rover stopped)."""
        self.last = None
