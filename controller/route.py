"""Following a planned route: where along it the rover is, and the goal-conditioned state.

A goal-conditioned policy sees the paper's Eq 11 state (:mod:`econav.controller.state`) and,
after it, where the route and the goal lie in the rover's body frame (x forward, y left):

| index | name                | meaning                                    | normalisation (v in m)       |
|-------|---------------------|--------------------------------------------|------------------------------|
| 8, 9  | goal_fwd, goal_left | the goal in the body frame                 | (v / GOAL_SCALE_M + 1) / 2   |
| 10-15 | aD_fwd, aD_left     | the route point D = 0.5, 1, 2 m along the  | (v / AHEAD_SCALE_M + 1) / 2  |
|       |                     | route beyond the rover's nearest point     |                              |
| 16    | off_route           | distance to the nearest route point        | v / AHEAD_SCALE_M            |

Each is clipped to [0, 1], as the Eq 11 entries are.

Training (:mod:`econav.training.goal_env`) and the controller build it with this code, from
the same :class:`RouteProgress`, so what the policy saw in training is what it sees on the
robot. numpy only.
"""

from __future__ import annotations

import math
from typing import Final

import numpy as np
from numpy.typing import NDArray
from scipy.ndimage import gaussian_filter1d

from econav.controller.state import OBS_NAMES

AHEAD_M: Final[tuple[float, ...]] = (0.5, 1.0, 2.0)
"""Distances along the route beyond the nearest point of the route points the policy sees [m]."""
AHEAD_SCALE_M: Final = 2.5
"""Body-frame offset of a route point that maps to 0 or 1 [m]."""
GOAL_SCALE_M: Final = 10.0
"""Body-frame offset of the goal that maps to 0 or 1 [m]."""
ROUTE_SPACING_M: Final = 0.05
"""Spacing a route is resampled to [m]."""
STRAY_M: Final = 2.0
"""Distance from the route beyond which the rover has left it [m]: the controller replans, and
a training episode ends ("strayed")."""
SEARCH_AHEAD_M: Final = 2.0
"""How far along the route beyond the last nearest point the next one is searched [m]: a route
that passes a place twice is followed in order."""

GOAL_OBS_NAMES: Final[tuple[str, ...]] = (
    *OBS_NAMES,
    "goal_fwd",
    "goal_left",
    *(f"a{d:g}_{axis}" for d in AHEAD_M for axis in ("fwd", "left")),
    "off_route",
)
GOAL_OBS_SIZE: Final[int] = len(GOAL_OBS_NAMES)


def resample(points: NDArray[np.float64], spacing_m: float, smoothing_m: float = 0.0) -> NDArray[np.float64]:
    """(N, 2) route points at ``spacing_m`` along the polyline, optionally Gaussian-smoothed
    (the end points stay put).

    Raises:
        ValueError: fewer than two distinct points.
    """
    xy = np.asarray(points, dtype=np.float64)[:, :2]
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(xy, axis=0).T))])
    if len(xy) < 2 or s[-1] <= 0:
        raise ValueError("a route needs at least two distinct points")
    ss = np.arange(0.0, s[-1], spacing_m)
    if s[-1] - ss[-1] > 1e-9:  # the end, unless arange already reached it
        ss = np.append(ss, s[-1])
    out = np.column_stack([np.interp(ss, s, xy[:, 0]), np.interp(ss, s, xy[:, 1])])
    if smoothing_m > 0:
        sigma = smoothing_m / spacing_m
        out = np.column_stack([gaussian_filter1d(out[:, k], sigma, mode="nearest") for k in (0, 1)])
        out[0], out[-1] = xy[0], xy[-1]
    return out


class RouteProgress:
    """The rover's place along one route: the nearest route point, searched forward only."""

    def __init__(self, route: NDArray[np.float64], spacing_m: float = ROUTE_SPACING_M) -> None:
        self.points = resample(route, spacing_m)
        self.spacing_m = spacing_m
        self._search = max(2, round(SEARCH_AHEAD_M / spacing_m))
        self.index = 0
        """Index of the nearest route point."""
        self.offset_m = 0.0
        """Planar distance from the rover to that point at the last :meth:`update` [m]."""

    @property
    def length_m(self) -> float:
        """Planar length of the route [m]."""
        return (len(self.points) - 1) * self.spacing_m

    @property
    def travelled_m(self) -> float:
        """Arc length of the nearest point [m]."""
        return self.index * self.spacing_m

    @property
    def remaining_m(self) -> float:
        """Route length left beyond the nearest point [m]."""
        return self.length_m - self.travelled_m

    def update(self, x: float, y: float) -> float:
        """Move the nearest point to (x, y) [m]; returns the route length gained [m] (>= 0)."""
        window = self.points[self.index : self.index + self._search]
        d = np.hypot(window[:, 0] - x, window[:, 1] - y)
        k = int(np.argmin(d))
        self.offset_m = float(d[k])
        self.index += k
        return k * self.spacing_m

    def ahead(self, distance_m: float) -> NDArray[np.float64]:
        """The route point ``distance_m`` [m] beyond the nearest one (the end if it is nearer)."""
        k = min(self.index + round(distance_m / self.spacing_m), len(self.points) - 1)
        out: NDArray[np.float64] = self.points[k]
        return out


def body_frame(x: float, y: float, heading: float, px: float, py: float) -> tuple[float, float]:
    """(forward, left) of the point (px, py) seen from the pose (x, y, heading) [m, rad]."""
    dx, dy = px - x, py - y
    c, s = math.cos(heading), math.sin(heading)
    return c * dx + s * dy, -s * dx + c * dy


def goal_features(
    x: float, y: float, heading: float, goal: tuple[float, float], progress: RouteProgress
) -> NDArray[np.float32]:
    """Entries 8-16 of the goal-conditioned state (the table above) for the pose (x, y [m],
    heading [rad]); ``progress`` must have been updated to (x, y)."""

    def norm(v: float, scale: float) -> float:
        return (v / scale + 1.0) / 2.0

    out = [norm(v, GOAL_SCALE_M) for v in body_frame(x, y, heading, *goal)]
    for d in AHEAD_M:
        p = progress.ahead(d)
        out += [norm(v, AHEAD_SCALE_M) for v in body_frame(x, y, heading, float(p[0]), float(p[1]))]
    out.append(progress.offset_m / AHEAD_SCALE_M)
    feats: NDArray[np.float32] = np.clip(np.array(out), 0.0, 1.0).astype(np.float32)
    return feats


def goal_observation(
    base: NDArray[np.float32],
    x: float,
    y: float,
    heading: float,
    goal: tuple[float, float],
    progress: RouteProgress,
) -> NDArray[np.float32]:
    """The goal-conditioned state: the Eq 11 state ``base`` then :func:`goal_features`."""
    out: NDArray[np.float32] = np.concatenate([base, goal_features(x, y, heading, goal, progress)])
    return out
