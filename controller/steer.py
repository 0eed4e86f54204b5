"""Pure pursuit with the discrete action table: the aim point's distance along the route and the
steering by heading error, one implementation for the route tracker
(:mod:`econav.training.tracker`) and the collision guard's steering above an obstacle downhill
(:mod:`econav.controller.guard`).

| heading error |e| [rad]   | action                         |
|---------------------------|--------------------------------|
| > spin_above              | left_spin / right_spin (2 / 4) |
| > turn_above              | slow_left / slow_right (3 / 5) |
| otherwise                 | forward (0)                    |

A positive error is a target to the left (counter-clockwise).
"""

from __future__ import annotations

from typing import Final

from econav.controller.actions import ACTION_NAMES

FORWARD, LEFT_SPIN, SLOW_LEFT, RIGHT_SPIN, SLOW_RIGHT = (
    ACTION_NAMES.index(n) for n in ("forward", "left_spin", "slow_left", "right_spin", "slow_right")
)
LOOKAHEAD_M: Final = 0.6
"""How far along the route beyond its nearest point the aim point lies [m]."""
SPIN_ABOVE_RAD: Final = 0.5
"""Heading error above which the rover spins in place [rad]."""
TURN_ABOVE_RAD: Final = 0.12
"""Heading error above which it drives a slow turn [rad]."""


def steer(error: float, spin_above: float = SPIN_ABOVE_RAD, turn_above: float = TURN_ABOVE_RAD) -> int:
    """The action for a heading error ``error`` [rad] (the table above)."""
    if abs(error) > spin_above:
        return LEFT_SPIN if error > 0 else RIGHT_SPIN
    if abs(error) > turn_above:
        return SLOW_LEFT if error > 0 else SLOW_RIGHT
    return FORWARD
