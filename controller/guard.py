"""The collision guard: a policy's action never drives the rover into an obstacle it knows of.

A goal-conditioned policy drives worlds it never saw, and it can misjudge: on two held-out
forest pairs it drove a slow turn into the tree beside its start where the route asked for a
spin. As Nav2's collision monitor stops a controller's command that would run into an obstacle,
the guard checks the policy's action once a decision where the recovery
(:mod:`econav.controller.recovery`) drives none of its own, against what the navigator plans
on: the map's obstacles, the obstacles marked since and the map's edge
(:class:`~econav.controller.recovery.Room`).

An action that drives the rover forward (forward, half-speed forward and the slow turns: every
row of the action table whose wheel speeds sum above 0) needs the strip ahead clear: every
point from the rover's centre to GUARD_REACH_M ahead of it (every half grid spacing) at least
FORWARD_HALF_WIDTH_M (half the body's width plus 0.05 m) from an obstacle's edge. Where it is
not, the guard drives the spin towards the route (the side of its point 1 m ahead) instead, if
the spin has room (:meth:`Room.spin`); where neither has room the policy's action stands, the
guard having nothing better. A spin is not checked: in place it sweeps the footprint radius,
which the planner's growth of obstacles keeps clear along the route; the plant's spins also
drift (up to 0.03 m a decision), which the guard does not catch. The route keeps at least the
footprint radius plus 0.25 m from every obstacle's edge, so on a straight stretch of it,
heading along it, the strip is clear and the guard does not act.

Range readings are not used: on rough ground they see the terrain rising, and an obstacle the
map lacks is marked from them (:mod:`econav.controller.navigator`) before it is near.
numpy/scipy only.
"""

from __future__ import annotations

import math
from typing import Final

import numpy as np

from econav.controller.actions import ACTION_TABLE
from econav.controller.recovery import LEFT_SPIN, RIGHT_SPIN, Room, reach_points, route_on_left
from econav.controller.route import RouteProgress
from econav.protocol.vehicle import VEHICLE

GUARD_REACH_M: Final = VEHICLE.body_length / 2 + 0.25
"""How far ahead of the rover's centre the strip a forward-driving action needs clear reaches
[m]: its front face plus 0.25 m, ~0.4 s at full speed (4 decisions)."""
DRIVES_FORWARD: Final[frozenset[int]] = frozenset(
    int(a) for a in np.flatnonzero(ACTION_TABLE.sum(axis=1) > 0)
)
"""The actions that move the rover forward."""

__all__ = ["DRIVES_FORWARD", "GUARD_REACH_M", "LEFT_SPIN", "RIGHT_SPIN", "Guard"]


class Guard:
    """The collision guard on one map (module docstring)."""

    def __init__(self, room: Room) -> None:
        self.room = room
        self._ahead = reach_points(GUARD_REACH_M, room.survey.resolution / 2)
        self.replaced = 0
        """Decisions whose action the guard replaced since the object was made (asked only
        for an action about to be driven)."""

    def check(self, action: int, route: RouteProgress, x: float, y: float, heading: float) -> int:
        """The action to drive for the policy's ``action`` at the pose (x, y, heading) [m, rad]
        on ``route``: ``action`` itself, or the spin towards the route where it would drive into
        an obstacle. A pose that is not finite leaves ``action`` as it is."""
        if action not in DRIVES_FORWARD or not all(math.isfinite(v) for v in (x, y, heading)):
            return action
        if self.room.strip_clear(x, y, heading, self._ahead) or not self.room.spin(x, y):
            return action
        self.replaced += 1
        return LEFT_SPIN if route_on_left(route, x, y, heading) else RIGHT_SPIN
