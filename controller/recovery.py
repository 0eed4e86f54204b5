"""Getting a stuck rover moving again: no progress for a while, then a fixed manoeuvre.

On rough ground a skid-steer rover can stall with its wheels turning: on the rocky kind's
short-wavelength roughness the simulated Pioneer's wheels wedge in a hollow and spin at the
commanded speed while the chassis stays put (their contacts bear 40-60 N each, the motors give
~1 N m). Whichever action wedged it (forward, a slow turn or a spin), another one frees it.

:class:`Recovery` is fed once a decision (10 Hz) with the rover's pose as its driver sees it
(the controller: the estimator's; the goal env: the GPS fix and the compass): the route length
covered (:attr:`econav.controller.route.RouteProgress.travelled_m`), the heading, the action it
has been driving (None: it was not driving: stopped, or the motor driver not enabled), on which
side the route lies ahead, and whether a forward move and a spin have room now (:class:`Room`
and the range sensors). Over the last ``window`` decisions, if the rover has covered less than
``min_progress_m`` of route and its heading has stayed within ``min_turn_rad`` of where it
was (so a full turn counts as turning, and the compass noise does not), it is stuck, and the
recovery drives a manoeuvre instead of the driver's actions, as Nav2's recovery behaviours
(spin, back up, wait) do; the actions are the driver's own table (the rover has no reverse):

| attempt (in a row) | manoeuvre                                                        |
|--------------------|------------------------------------------------------------------|
| 1st, 4th, ...      | rock: spin towards the route 0.3 s, then away 0.3 s              |
| 2nd, 5th, ...      | forward 0.8 s (~0.5 m)                                           |
| 3rd, 6th, ...      | rock away then towards, then forward 0.5 s                       |

Where the first stuck window was mostly spins, the cycle starts at the forward manoeuvre. Each
step of a manoeuvre is checked as it comes: a forward step needs forward room (no range hit
within CLEAR_AHEAD_M, and the strip the rover would sweep clear of mapped obstacles and inside
the map), a spin needs spin room (no mapped obstacle within SPIN_CLEAR_M: a spinning chassis
sweeps its footprint radius); a step without room, or a decision the rover was not driving,
ends the manoeuvre there. After a manoeuvre the window starts afresh; a window with progress
resets the attempt count. A sample that is not finite is skipped. numpy/scipy only.
"""

from __future__ import annotations

import collections
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Final

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from econav.controller.actions import ACTION_NAMES
from econav.controller.angles import wrap
from econav.controller.map_file import SurveyMap
from econav.controller.route import RouteProgress, body_frame
from econav.errors import ConfigError
from econav.protocol.vehicle import VEHICLE

FORWARD, LEFT_SPIN, RIGHT_SPIN = (ACTION_NAMES.index(n) for n in ("forward", "left_spin", "right_spin"))
CLEAR_AHEAD_M: Final = 0.8
"""Range reading at or below which the way ahead is not clear for a forward step [m]."""
SPIN_CLEAR_M: Final = VEHICLE.footprint_radius + 0.15
"""Least distance from the rover's centre to a mapped obstacle's edge for a spin [m]."""
FORWARD_REACH_M: Final = VEHICLE.body_length / 2 + 0.55
"""How far ahead of the rover's centre the strip a forward manoeuvre sweeps reaches [m]: its
front face plus the 0.53 m it drives at full speed in 0.8 s."""
FORWARD_HALF_WIDTH_M: Final = VEHICLE.body_width / 2 + 0.05
"""Least distance from the strip's centre line to a mapped obstacle's edge [m]."""
ROUTE_SIDE_M: Final = 1.0
"""Distance along the route of the point whose side says which way the route lies [m]."""


class Room:
    """Where a manoeuvre may drive on a surveyed map: distances to its obstacles (made once,
    ~20 ms on a 20 m map, before the loop runs), to obstacles marked since and to the map's
    edge. Ground steeper than the rover's rating is not an obstacle here (on the rocky kind the
    rover stalls beside such short-wavelength steps, where a manoeuvre is what frees it), and a
    spin does not look at the range sensors (in a hollow they see the ground rising)."""

    def __init__(self, survey: SurveyMap) -> None:
        self.survey = survey
        res = survey.resolution
        if survey.obstacles.any():
            # an obstacle grid point stands for its cell (its corners half a diagonal away); a
            # point is measured at its nearest grid point, up to half a diagonal away too
            edt = ndimage.distance_transform_edt(~survey.obstacles) * res
            self._edge_m: NDArray[np.float64] = edt - res * math.sqrt(2.0)
        else:
            self._edge_m = np.full(survey.obstacles.shape, np.inf)
        self.marks: list[tuple[float, float, float]] = []
        """Obstacles marked since (x, y, radius) [m]."""
        self._reach = reach_points(FORWARD_REACH_M, res / 2)
        """Distances ahead of the centre the forward strip is checked at [m]."""

    def clearance(self, x: float, y: float) -> float:
        """Distance from (x, y) [m] to the nearest obstacle's edge, at least (-inf off the map)."""
        s = self.survey
        if not (math.isfinite(x) and math.isfinite(y) and s.contains(x, y)):
            return -math.inf
        d = float(self._edge_m[round((y - s.y_min) / s.resolution), round((x - s.x_min) / s.resolution)])
        x0, x1, y0, y1 = s.bounds
        d = min(d, x - x0, x1 - x, y - y0, y1 - y)  # nothing is known beyond the map's edge
        for mx, my, r in self.marks:
            d = min(d, math.hypot(mx - x, my - y) - r)
        return d

    def spin(self, x: float, y: float) -> bool:
        """Whether the rover may spin at (x, y)."""
        return self.clearance(x, y) >= SPIN_CLEAR_M

    def may_drive(self, action: int, x: float, y: float, heading: float, ranges: tuple[float, float]) -> bool:
        """Whether a manoeuvre may drive ``action`` (forward or a spin) from the pose now:
        forward with no range reading within CLEAR_AHEAD_M and :meth:`forward`, a spin with
        :meth:`spin`."""
        if not all(math.isfinite(v) for v in (x, y, heading)):
            return False
        if action == FORWARD:
            return all(r > CLEAR_AHEAD_M for r in ranges) and self.forward(x, y, heading)
        return self.spin(x, y)

    def forward(self, x: float, y: float, heading: float) -> bool:
        """Whether the strip a forward manoeuvre sweeps from (x, y) along ``heading`` is clear."""
        return self.strip_clear(x, y, heading, self._reach)

    def strip_clear(self, x: float, y: float, heading: float, ahead: NDArray[np.float64]) -> bool:
        """Whether every point at distances ``ahead`` [m] (ascending from 0) from (x, y) along
        ``heading`` lies at least FORWARD_HALF_WIDTH_M from the nearest obstacle's edge: as
        :meth:`clearance` at each point, the marks measured to the whole segment (~10 us, once a
        decision for the guard)."""
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(heading)):
            return False
        w, sv = FORWARD_HALF_WIDTH_M, self.survey
        c, s = math.cos(heading), math.sin(heading)
        ex, ey = x + float(ahead[-1]) * c, y + float(ahead[-1]) * s
        x0, x1, y0, y1 = sv.bounds
        # the distance to the map's edge is linear along the strip: least at one of its ends
        if min(x - x0, x1 - x, y - y0, y1 - y, ex - x0, x1 - ex, ey - y0, y1 - ey) < w:
            return False
        res = sv.resolution
        i = np.rint(ahead * (c / res) + (x - sv.x_min) / res).astype(np.intp)
        j = np.rint(ahead * (s / res) + (y - sv.y_min) / res).astype(np.intp)
        if float(self._edge_m[j, i].min()) < w:
            return False
        length = float(ahead[-1])
        for mx, my, r in self.marks:
            t = min(max((mx - x) * c + (my - y) * s, 0.0), length)  # the strip's point nearest it
            if math.hypot(mx - x - t * c, my - y - t * s) - r < w:
                return False
        return True


@dataclass(frozen=True)
class RecoveryConfig:
    """When the rover counts as stuck, and the manoeuvres' lengths (decisions at 10 Hz)."""

    window: int = 30
    """Decisions over which progress is judged (3 s)."""
    min_progress_m: float = 0.25
    """Route length the rover must cover over the window not to be stuck [m] (a slow turn
    covers ~0.75 m in 3 s, the GPS noise 0.05 m)."""
    min_turn_rad: float = 0.35
    """Heading change from the window's first heading that also counts as moving [rad] (a spin
    turns ~1.5 rad/s; the compass noise is 0.035 rad)."""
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
            if isinstance(v, bool) or not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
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
        self._first = 0
        """Where in the cycle of manoeuvres this run of attempts started."""
        self.manoeuvres = 0
        """Manoeuvres started since the object was made."""
        self._starts: list[float] = []
        """Route progress at each manoeuvre's start since :meth:`reset` [m]."""
        self.active = False
        """Whether the last :meth:`update` returned a manoeuvre's action."""

    def started_near(self, span_m: float) -> int:
        """Manoeuvres started since :meth:`reset` within ``span_m`` [m] of route progress of
        the latest one (0: none): how often the rover stalled at about one place."""
        if not self._starts:
            return 0
        last = self._starts[-1]
        return sum(abs(s - last) <= span_m for s in self._starts)

    def reset(self) -> None:
        """Forget the history and any manoeuvre under way (a new route or episode); the
        manoeuvre count is kept."""
        self._history.clear()
        self._plan.clear()
        self._attempts = 0
        self._starts.clear()
        self.active = False

    def update(
        self,
        travelled_m: float,
        heading: float,
        last_action: int | None,
        route_left: bool,
        may_drive: Callable[[int], bool],
    ) -> int | None:
        """Once a decision: the action to drive instead of the driver's, or None.

        ``travelled_m`` [m] and ``heading`` [rad] are the route progress and heading,
        ``last_action`` what the rover drove since the last decision (None: it was not driving),
        ``route_left`` whether the route ahead lies to the rover's left, ``may_drive(action)``
        whether a manoeuvre's step may be driven now (module docstring; asked only for a step
        about to be driven)."""
        if last_action is None:
            self.reset()  # not driving: nothing is stuck, and what was under way is over
            return None
        if self._plan:
            return self._step(may_drive)
        self.active = False
        if not (math.isfinite(travelled_m) and math.isfinite(heading)):
            return None  # a sample the window cannot use
        self._history.append((travelled_m, heading, last_action))
        c = self.config
        if len(self._history) < c.window:
            return None
        moved = travelled_m - self._history[0][0] >= c.min_progress_m  # mostly: no turn to measure
        h0 = self._history[0][1]
        if moved or max(abs(wrap(h - h0)) for _, h, _ in self._history) >= c.min_turn_rad:
            self._attempts = 0
            return None
        toward, away = (LEFT_SPIN, RIGHT_SPIN) if route_left else (RIGHT_SPIN, LEFT_SPIN)
        n = c.spin_decisions
        cycle = [
            [toward] * n + [away] * n,
            [FORWARD] * c.forward_decisions,
            [away] * n + [toward] * n + [FORWARD] * c.forward_after_rock,
        ]
        if self._attempts == 0:
            spins = sum(a in (LEFT_SPIN, RIGHT_SPIN) for _, _, a in self._history)
            self._first = 1 if spins > c.window // 2 else 0
        self._plan = list(cycle[(self._first + self._attempts) % len(cycle)])
        self._attempts += 1
        self._history.clear()
        action = self._step(may_drive)
        if action is not None:
            self.manoeuvres += 1
            self._starts.append(travelled_m)
        return action

    def _step(self, may_drive: Callable[[int], bool]) -> int | None:
        """The manoeuvre's next action if it has room; else the manoeuvre ends, None."""
        action = self._plan[0]
        if may_drive(action):
            self._plan.pop(0)
            self.active = True
            return action
        self._plan.clear()
        self._history.clear()
        self.active = False
        return None


def recover_on_route(
    recovery: Recovery,
    room: Room,
    route: RouteProgress,
    x: float,
    y: float,
    heading: float,
    last_action: int | None,
    ranges: tuple[float, float],
) -> int | None:
    """:meth:`Recovery.update` for a rover at (x, y, heading) [m, rad] following ``route``
    (updated to that pose) with these range readings [m]: the side the route lies on is that
    of its point ROUTE_SIDE_M ahead, a step's room is :meth:`Room.may_drive`'s. The controller's
    navigator and the goal env both decide this way."""

    def may(action: int) -> bool:
        return room.may_drive(action, x, y, heading, ranges)

    left = route_on_left(route, x, y, heading)
    return recovery.update(route.travelled_m, heading, last_action, left, may)


def reach_points(reach_m: float, step_m: float) -> NDArray[np.float64]:
    """Distances from 0 to ``reach_m`` [m], the last exactly ``reach_m``, at most ``step_m``
    apart: where a strip ahead is checked."""
    return np.linspace(0.0, reach_m, max(2, math.ceil(reach_m / step_m) + 1))


def route_on_left(route: RouteProgress, x: float, y: float, heading: float) -> bool:
    """Whether ``route``'s point ROUTE_SIDE_M ahead lies to the left of a rover at (x, y,
    heading) [m, rad]."""
    side = route.ahead(ROUTE_SIDE_M)
    return body_frame(x, y, heading, float(side[0]), float(side[1]))[1] > 0
