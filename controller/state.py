"""The policy's state vector (paper Eq 11), built by the same code in training and on the robot.

    s_t = { d_t, o_t, p_t, c_t, beta_t }                                       (Eq 11)

| index | name        | meaning                                   | raw unit | normalisation            |
|-------|-------------|-------------------------------------------|----------|--------------------------|
| 0     | goal_dist   | planar distance to the goal               | m        | d / dist_scale, clip 0-1 |
| 1     | range_left  | left distance sensor, as proximity        | m        | (r_max - r)/(r_max - r_min) |
| 2     | range_right | right distance sensor, as proximity       | m        | same                     |
| 3     | pos_x       | GPS x                                     | m        | (x - x_min) / size_x     |
| 4     | pos_y       | GPS y                                     | m        | (y - y_min) / size_y     |
| 5     | head_cos    | compass heading vector, x component       | -        | (cos psi + 1) / 2        |
| 6     | head_sin    | compass heading vector, y component       | -        | (sin psi + 1) / 2        |
| 7     | slope       | slope from recent elevation change        | rad      | (beta / slope_scale + 1)/2 |

All eight values lie in [0, 1]. A distance reading is mapped to *proximity* (1 = touching,
0 = nothing within r_max) so that "the largest normalised reading exceeds theta_o" (Eq 19)
means "something is close", as with the paper's Webots distance sensors.

Heading psi is the yaw of the body x axis, counter-clockwise from world +x (east) [rad].
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Final

import numpy as np
from numpy.typing import NDArray

from econav.protocol.vehicle import RANGE_SENSORS

OBS_NAMES: Final[tuple[str, ...]] = (
    "goal_dist",
    "range_left",
    "range_right",
    "pos_x",
    "pos_y",
    "head_cos",
    "head_sin",
    "slope",
)
OBS_SIZE: Final[int] = len(OBS_NAMES)


@dataclass(frozen=True)
class ObservationSpec:
    """Normalisation constants of the state vector; exported with every policy."""

    x_min: float = -10.0
    """World x lower bound [m]."""
    y_min: float = -10.0
    """World y lower bound [m]."""
    size_x: float = 20.0
    """World extent along x [m]."""
    size_y: float = 20.0
    """World extent along y [m]."""
    dist_scale: float = 20.0 * math.sqrt(2.0)
    """Goal distance that maps to 1 [m] (the world diagonal)."""
    range_min: float = RANGE_SENSORS.range_min
    """Distance-sensor minimum range [m]."""
    range_max: float = RANGE_SENSORS.range_max
    """Distance-sensor maximum range [m]."""
    slope_scale: float = math.pi / 4
    """Slope magnitude that maps to 0 or 1 [rad] (45 degrees)."""


DEFAULT_SPEC: Final[ObservationSpec] = ObservationSpec()


def area_spec(
    x_min: float, y_min: float, size_x: float, size_y: float, base: ObservationSpec = DEFAULT_SPEC
) -> ObservationSpec:
    """``base`` normalising positions by the area (x_min, y_min, size_x, size_y) [m] and the goal
    distance by its diagonal: a goal-conditioned policy's spec on a map (the Eq 11 entries then
    mean the same on a 20 m world and a 50 m one)."""
    return replace(
        base, x_min=x_min, y_min=y_min, size_x=size_x, size_y=size_y, dist_scale=math.hypot(size_x, size_y)
    )


def proximity(
    ranges: NDArray[np.float64] | Sequence[float], spec: ObservationSpec = DEFAULT_SPEC
) -> NDArray[np.float64]:
    """Distance readings [m] -> proximity in [0, 1] (1 at range_min, 0 at range_max or beyond)."""
    r = np.asarray(ranges, dtype=np.float64)
    return np.clip((spec.range_max - r) / (spec.range_max - spec.range_min), 0.0, 1.0)


def build_observation(
    position_xy: tuple[float, float],
    goal_xy: tuple[float, float],
    ranges: tuple[float, float],
    heading: float,
    slope: float,
    spec: ObservationSpec = DEFAULT_SPEC,
) -> NDArray[np.float32]:
    """The Eq 11 state vector (float32, shape (8,), every entry in [0, 1]).

    Args:
        position_xy: GPS (or estimated) planar position [m].
        goal_xy: goal planar position [m].
        ranges: left and right distance readings [m].
        heading: compass heading psi [rad].
        slope: terrain slope from recent elevation change [rad], positive uphill.
        spec: normalisation constants.

    Raises:
        ValueError: an input is not finite.
    """
    x, y = position_xy
    values = (x, y, goal_xy[0], goal_xy[1], ranges[0], ranges[1], heading, slope)
    if not all(math.isfinite(v) for v in values):
        raise ValueError(f"observation inputs must be finite, got {values}")
    d_goal = math.hypot(goal_xy[0] - x, goal_xy[1] - y)
    span = spec.range_max - spec.range_min
    raw = (
        d_goal / spec.dist_scale,
        (spec.range_max - ranges[0]) / span,  # proximity(), clipped with the rest
        (spec.range_max - ranges[1]) / span,
        (x - spec.x_min) / spec.size_x,
        (y - spec.y_min) / spec.size_y,
        (math.cos(heading) + 1.0) / 2.0,
        (math.sin(heading) + 1.0) / 2.0,
        (slope / spec.slope_scale + 1.0) / 2.0,
    )
    out: NDArray[np.float32] = np.array([_unit(v) for v in raw], dtype=np.float32)
    return out


def _unit(v: float) -> float:
    """``v`` clipped to [0, 1] as np.clip does it (max with 0, then min with 1; no NaN comes here)."""
    v = v if v > 0.0 else 0.0
    return v if v < 1.0 else 1.0


class SlopeEstimator:
    """Terrain slope from recent elevation change (beta_t of Eq 11).

    Fed with position fixes (x, y, z) [m]; the slope is atan(dz / planar) between the newest
    fix and the newest older fix at least ``baseline`` metres away in the plane, among the
    last ``window`` fixes. A baseline keeps GPS altitude noise from swamping the estimate;
    when the rover has not moved that far (e.g. spinning in place) the slope reads 0.
    """

    def __init__(self, baseline: float = 0.5, window: int = 15) -> None:
        if baseline <= 0 or window < 2:
            raise ValueError("baseline must be > 0 m and window >= 2 fixes")
        self.baseline = baseline
        self._fixes: deque[tuple[float, float, float]] = deque(maxlen=window)
        self._slope = 0.0

    @property
    def slope(self) -> float:
        """Latest slope estimate [rad], positive uphill."""
        return self._slope

    def reset(self) -> None:
        """Forget all fixes."""
        self._fixes.clear()
        self._slope = 0.0

    def update(self, x: float, y: float, z: float) -> float:
        """Add a fix and return the new slope estimate [rad]."""
        self._fixes.append((x, y, z))
        self._slope = 0.0
        for px, py, pz in reversed(list(self._fixes)[:-1]):
            planar = math.hypot(x - px, y - py)
            if planar >= self.baseline:
                self._slope = math.atan2(z - pz, planar)
                break
        return self._slope
