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
which the planner's growth of obstacles keeps clear along the route. The route keeps at least
the footprint radius plus 0.25 m from every obstacle's edge, so on a straight stretch of it,
heading along it, the strip is clear and the guard does not act.

On a slope the plant slides downhill while it spins or turns slowly (~0.03 m a decision on the
21-24 % slopes where two held-out drives started, desert 5003 pair 0 and forest 5004 pair 1:
the policy turned away from its route and slid sideways into the obstacle below it within 27
decisions). So first, where the ground falls at SLIDE_GRADE or more and the point SLIDE_REACH_M
downhill of the rover has no spin room (an obstacle's edge within the footprint radius plus
0.15 m of it), every action of the policy is replaced by the action that steers towards the
route's point 1 m ahead (:mod:`econav.controller.steer`, the tracker's table), which leads
along the planner's clearance. The action is then checked as the policy's would be.

Range readings are not used: on rough ground they see the terrain rising, and an obstacle the
map lacks is marked from them (:mod:`econav.controller.navigator`) before it is near.
numpy/scipy only.
"""

from __future__ import annotations

import math
from typing import Final

import numpy as np

from econav.controller.actions import ACTION_TABLE
from econav.controller.recovery import (
    LEFT_SPIN,
    RIGHT_SPIN,
    ROUTE_SIDE_M,
    SPIN_CLEAR_M,
    Room,
    reach_points,
    route_on_left,
)
from econav.controller.route import RouteProgress, body_frame
from econav.controller.steer import steer
from econav.protocol.vehicle import VEHICLE

GUARD_REACH_M: Final = VEHICLE.body_length / 2 + 0.25
"""How far ahead of the rover's centre the strip a forward-driving action needs clear reaches
[m]: its front face plus 0.25 m, ~0.4 s at full speed (4 decisions)."""
DRIVES_FORWARD: Final[frozenset[int]] = frozenset(
    int(a) for a in np.flatnonzero(ACTION_TABLE.sum(axis=1) > 0)
)
"""The actions that move the rover forward."""
SLIDE_GRADE: Final = 0.10
"""Grade (rise over run) from which the guard counts on the rover sliding downhill [-]: from
rest a second's spin slides it 0.07 m on a 2 % plane, 0.27 m on 10 % and 0.40 m on 20 % (`python
benchmarks/slope_hold.py --spin`)."""
SLIDE_REACH_M: Final = 0.3
"""How far downhill of the rover the guard looks for an obstacle [m]: ten decisions of the
~0.03 m a decision the rover slid on the two held-out starts of the module docstring."""

__all__ = [
    "DRIVES_FORWARD",
    "GUARD_REACH_M",
    "LEFT_SPIN",
    "RIGHT_SPIN",
    "SLIDE_GRADE",
    "SLIDE_REACH_M",
    "Guard",
]


class Guard:
    """The collision guard on one map (module docstring)."""

    def __init__(self, room: Room) -> None:
        self.room = room
        self._ahead = reach_points(GUARD_REACH_M, room.survey.resolution / 2)
        self.replaced = 0
        """Decisions whose action the guard replaced since the object was made (asked only
        for an action about to be driven)."""
        self.downhill = 0
        """Of those, decisions it drove the route above an obstacle downhill."""

    def check(self, action: int, route: RouteProgress, x: float, y: float, heading: float) -> int:
        """The action to drive for the policy's ``action`` at the pose (x, y, heading) [m, rad]
        on ``route``: ``action`` itself; the route's steering above an obstacle downhill; the
        spin towards the route where a forward action would drive into an obstacle (module
        docstring). A pose that is not finite leaves ``action`` as it is."""
        if not all(math.isfinite(v) for v in (x, y, heading)):
            return action
        driven = action
        if self.slides_onto_obstacle(x, y):
            aim = route.ahead(ROUTE_SIDE_M)
            forward, left = body_frame(x, y, heading, float(aim[0]), float(aim[1]))
            driven = steer(math.atan2(left, forward))
            self.downhill += driven != action
        if (
            driven in DRIVES_FORWARD
            and not self.room.strip_clear(x, y, heading, self._ahead)
            and self.room.spin(x, y)
        ):
            driven = LEFT_SPIN if route_on_left(route, x, y, heading) else RIGHT_SPIN
        self.replaced += driven != action
        return driven

    def slides_onto_obstacle(self, x: float, y: float) -> bool:
        """Whether the ground at (x, y) [m] falls at SLIDE_GRADE or more towards an obstacle:
        the point SLIDE_REACH_M down its fall line has no spin room."""
        ux, uy, grade = self.room.fall_line(x, y)
        if grade < SLIDE_GRADE:
            return False
        return self.room.clearance(x + SLIDE_REACH_M * ux, y + SLIDE_REACH_M * uy) < SPIN_CLEAR_M
