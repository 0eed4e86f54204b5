"""A privileged route tracker: how much energy it costs to *drive* an oracle route.

The oracle (:mod:`econav.training.oracle`) prices routes of grid points with ECEM. The rover cannot
drive a grid route exactly: it has six discrete actions, a 0.5 m wide body whose chassis rides
over its four wheels' contact points, skid and slip. This module drives a route with the action table
(five of its six actions; half_forward is never chosen) and the *true* pose (no sensor noise,
no learning) by pure pursuit, so that a policy's energy can be set beside what a drive aimed
at the oracle's route costs, not only beside its grid figure. It is one tracker, not an
optimum: a long lookahead cuts the route's corners (the cheapest forest drive of the
minimum-energy route is 17.6 m long against the route's 24.8 m).

The controller per decision: take the route point ``lookahead_m`` ahead of the nearest one
(searched forward from the last, so a route that doubles back is followed in order), steer
towards it by the heading error e (wrapped to [-pi, pi)):

| error |e|                      | action                           |
|--------------------------------|----------------------------------|
| > spin_above_rad               | left_spin / right_spin (2 / 4)   |
| > turn_above_rad               | slow_left / slow_right (3 / 5)   |
| otherwise                      | forward (0)                      |

Not a baseline of the paper and never used for training: it reads the simulator's ground truth.
"""

from __future__ import annotations

import functools
import itertools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Final

import numpy as np
from numpy.typing import NDArray

from econav.controller.actions import ACTION_NAMES
from econav.controller.angles import wrap
from econav.controller.route import resample
from econav.training.env import EconavEnv

FORWARD, LEFT_SPIN, SLOW_LEFT, RIGHT_SPIN, SLOW_RIGHT = (
    ACTION_NAMES.index(n) for n in ("forward", "left_spin", "slow_left", "right_spin", "slow_right")
)
SEARCH_M = 1.0
"""How far ahead of the last nearest point the next nearest point is searched [m] (the window
holds round(SEARCH_M / spacing_m) points, the last nearest included)."""


@dataclass(frozen=True)
class TrackerParams:
    """Pure-pursuit settings."""

    lookahead_m: float = 0.6
    """Distance along the route from the nearest point to the aim point [m]."""
    spin_above_rad: float = 0.5
    """Heading error above which the rover spins in place [rad]."""
    turn_above_rad: float = 0.12
    """Heading error above which it drives a slow turn [rad]."""
    smoothing_m: float = 0.0
    """Gaussian smoothing of the route along its length, sigma [m] (0: the grid route as is)."""
    spacing_m: float = 0.05
    """Spacing the route is resampled to [m]."""

    def __post_init__(self) -> None:
        if self.lookahead_m <= 0 or self.spacing_m <= 0 or self.smoothing_m < 0:
            raise ValueError("lookahead_m and spacing_m must be > 0, smoothing_m >= 0")
        if not 0 <= self.turn_above_rad <= self.spin_above_rad:
            raise ValueError("need 0 <= turn_above_rad <= spin_above_rad")


class RouteTracker:
    """Pure pursuit of one route with the discrete action table (see the module docstring)."""

    def __init__(self, route: NDArray[np.float64], params: TrackerParams | None = None) -> None:
        self.params = params or TrackerParams()
        self.points = resample(route, self.params.spacing_m, self.params.smoothing_m)
        self._ahead = max(1, round(self.params.lookahead_m / self.params.spacing_m))
        self._search = max(2, round(SEARCH_M / self.params.spacing_m))
        self._nearest = 0

    def reset(self) -> None:
        self._nearest = 0

    def act(self, x: float, y: float, yaw: float) -> int:
        """The action for the true pose (x, y [m], yaw [rad])."""
        window = self.points[self._nearest : self._nearest + self._search]
        self._nearest += int(np.argmin(np.hypot(window[:, 0] - x, window[:, 1] - y)))
        aim = self.points[min(self._nearest + self._ahead, len(self.points) - 1)]
        error = wrap(math.atan2(aim[1] - y, aim[0] - x) - yaw)
        p = self.params
        if abs(error) > p.spin_above_rad:
            return LEFT_SPIN if error > 0 else RIGHT_SPIN
        if abs(error) > p.turn_above_rad:
            return SLOW_LEFT if error > 0 else SLOW_RIGHT
        return FORWARD


@dataclass(frozen=True)
class Drive:
    """One tracked drive."""

    outcome: str
    energy: float
    """ECEM energy over the true path [u] (the env's ``energy_total``)."""
    path_length: float
    """3-D length of the true path [m]."""
    steps: int
    positions: NDArray[np.float64]
    """(steps + 1, 3) true chassis positions x, y, z [m], the start included."""
    yaws: NDArray[np.float64]
    """(steps + 1,) true headings [rad], the start included."""
    battery: NDArray[np.float64]
    """(steps + 1,) metered battery energy since the start [J] (the env's ``battery_total_j``)."""

    @property
    def battery_j(self) -> float:
        """Metered battery energy of the whole drive [J]."""
        return float(self.battery[-1])


def drive(env: EconavEnv, tracker: RouteTracker, seed: int = 0) -> Drive:
    """Drive one episode of ``env`` (its own start, goal and step limit) with ``tracker``."""
    _, info = env.reset(seed=seed)
    tracker.reset()
    truth = env.plant.truth()
    positions, yaws, battery = [info["position"]], [truth.yaw], [0.0]
    while True:
        _, _, terminated, truncated, info = env.step(
            tracker.act(float(truth.position[0]), float(truth.position[1]), truth.yaw)
        )
        truth = env.plant.truth()  # the pose after the step: recorded, and the next action's input
        positions.append(info["position"])
        yaws.append(truth.yaw)
        battery.append(info["battery_total_j"])
        if terminated or truncated:
            arrays = [np.array(a) for a in (positions, yaws, battery)]
            for a in arrays:
                a.setflags(write=False)  # driven_minimum's results are cached and shared
            return Drive(info["outcome"], info["energy_total"], info["path_length"], info["steps"], *arrays)


STEPS_PER_METRE: Final = 40
"""Step limit per metre of route of :func:`route_step_limit` (0.25 m/s: the tracker drives
0.3-0.6 m/s)."""


def route_step_limit(points: NDArray[np.float64]) -> int:
    """An env step limit for driving the route of (N, 2+) points [m]: STEPS_PER_METRE per metre
    of its planar length, and at least the policies' 600."""
    return max(600, int(STEPS_PER_METRE * np.hypot(*np.diff(points[:, :2], axis=0).T).sum()))


SWEEP: Final[tuple[TrackerParams, ...]] = tuple(
    TrackerParams(lookahead_m=look, smoothing_m=smooth, spin_above_rad=spin, turn_above_rad=turn)
    for look, smooth, (spin, turn) in itertools.product(
        (0.6, 1.0, 1.5), (0.0, 0.3), ((0.5, 0.12), (0.8, 0.2))
    )
)
"""The tracker settings :func:`cheapest_drive` tries (12)."""


def cheapest_drive(
    env: EconavEnv,
    route: NDArray[np.float64],
    sweep: Sequence[TrackerParams] = SWEEP,
    on_drive: Callable[[TrackerParams, Drive], None] | None = None,
) -> tuple[TrackerParams, Drive] | None:
    """The cheapest drive of ``route`` that reached the goal over the tracker settings ``sweep``
    (None: none did); ``on_drive`` sees every drive."""
    best: tuple[TrackerParams, Drive] | None = None
    for params in sweep:
        d = drive(env, RouteTracker(route, params))
        if on_drive is not None:
            on_drive(params, d)
        if d.outcome == "goal" and (best is None or d.energy < best[1].energy):
            best = (params, d)
    return best


@functools.lru_cache(maxsize=8)
def driven_minimum(world: str) -> tuple[TrackerParams, Drive] | None:
    """The cheapest drive of ``world``'s (default world's) oracle minimum-energy route over
    :data:`SWEEP`, in one fresh default env (the policies' step limit, whatever an experiment's
    own env settings are); cached per process."""
    from econav.training.oracle import plan

    env = EconavEnv(world)
    try:
        return cheapest_drive(env, plan(env.world).min_energy.points[:, :2])
    finally:
        env.close()
