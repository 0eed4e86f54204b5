"""A world: a heightfield plus obstacles, with a default start and goal.

Coordinates are ENU metres: x east, y north, z up. ``heights[j, i]`` is the terrain height at
``x = x_min + i * resolution``, ``y = y_min + j * resolution``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from econav.controller.terrain_map import bilinear

ObstacleShape = Literal["cylinder", "sphere"]


@dataclass(frozen=True)
class Obstacle:
    """A static obstacle standing on the terrain."""

    x: float
    """Centre x [m]."""
    y: float
    """Centre y [m]."""
    radius: float
    """Footprint radius [m] (cylinder radius, or sphere radius)."""
    height: float
    """Cylinder height above the terrain [m]; for a sphere, 2 * radius."""
    shape: ObstacleShape = "cylinder"


EXTRA_OBSTACLE_HEIGHT_M = 0.5
"""Height of a boulder added to a world that its map lacks (``econav sim --extra-obstacle``) [m]:
above the range sensors' 0.2 m."""


@dataclass(frozen=True)
class World:
    """A generated world. Build one with :func:`econav.firmware_sim.worldgen.make_world`."""

    kind: str
    """World kind, one of :data:`econav.firmware_sim.worldgen.KINDS`."""
    seed: int
    """Seed the world was generated from."""
    heights: NDArray[np.float64] = field(repr=False)
    """(ny, nx) terrain heights [m]."""
    resolution: float
    """Grid spacing [m]."""
    x_min: float
    """x of column 0 [m]."""
    y_min: float
    """y of row 0 [m]."""
    obstacles: tuple[Obstacle, ...]
    start: tuple[float, float]
    """Default start (x, y) [m]."""
    goal: tuple[float, float]
    """Default goal (x, y) [m]."""
    rolling_resistance: float = 0.05
    """Coefficient of rolling resistance C_rr of the ground [-]: the rolling-resistance force is
    C_rr times the wheel's normal load (:mod:`econav.firmware_sim.power`). The generator sets it
    per kind from published figures (:data:`econav.firmware_sim.worldgen.SPECS`)."""

    @property
    def shape(self) -> tuple[int, int]:
        """(ny, nx) grid shape."""
        ny, nx = self.heights.shape
        return ny, nx

    @property
    def size(self) -> tuple[float, float]:
        """World extent (size_x, size_y) [m]."""
        ny, nx = self.heights.shape
        return ((nx - 1) * self.resolution, (ny - 1) * self.resolution)

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """(x_min, x_max, y_min, y_max) [m]."""
        sx, sy = self.size
        return (self.x_min, self.x_min + sx, self.y_min, self.y_min + sy)

    @property
    def start_yaw(self) -> float:
        """Default start heading [rad]: facing the goal."""
        return math.atan2(self.goal[1] - self.start[1], self.goal[0] - self.start[0])

    def contains(self, x: float, y: float, margin: float = 0.0) -> bool:
        """Whether (x, y) lies inside the world, at least ``margin`` metres from its edge."""
        x0, x1, y0, y1 = self.bounds
        return x0 + margin <= x <= x1 - margin and y0 + margin <= y <= y1 - margin

    def height_at(
        self, x: float | NDArray[np.float64], y: float | NDArray[np.float64]
    ) -> NDArray[np.float64]:
        """Bilinearly interpolated terrain height [m] at (x, y), clamped to the grid."""
        return bilinear(self.heights, self.x_min, self.y_min, self.resolution, x, y)

    def grade(self) -> NDArray[np.float64]:
        """(ny, nx) terrain grade |grad z| (rise over run, 0.35 = 35 %)."""
        gy, gx = np.gradient(self.heights, self.resolution)
        grade: NDArray[np.float64] = np.hypot(gx, gy)
        return grade

    def obstacle_mask(self, inflate: float = 0.0) -> NDArray[np.bool_]:
        """(ny, nx) True where a grid point lies within an obstacle footprint grown by ``inflate`` [m]."""
        ny, nx = self.heights.shape
        xs = self.x_min + np.arange(nx) * self.resolution
        ys = self.y_min + np.arange(ny) * self.resolution
        mask = np.zeros((ny, nx), dtype=bool)
        for ob in self.obstacles:
            r = ob.radius + inflate
            i0, i1 = np.searchsorted(xs, [ob.x - r, ob.x + r])
            j0, j1 = np.searchsorted(ys, [ob.y - r, ob.y + r])
            sub_x, sub_y = np.meshgrid(xs[i0:i1], ys[j0:j1])
            mask[j0:j1, i0:i1] |= (sub_x - ob.x) ** 2 + (sub_y - ob.y) ** 2 <= r * r
        return mask

    def stats(self, max_grade: float) -> dict[str, float]:
        """Figures that tell the kinds apart: slope distribution and obstacle density."""
        g = self.grade()
        sx, sy = self.size
        return {
            "height_range_m": float(self.heights.max() - self.heights.min()),
            "grade_mean": float(g.mean()),
            "grade_p95": float(np.percentile(g, 95)),
            "grade_max": float(g.max()),
            "frac_over_max_grade": float((g > max_grade).mean()),
            "obstacles": float(len(self.obstacles)),
            "obstacles_per_100m2": 100.0 * len(self.obstacles) / (sx * sy),
            "obstacle_cover": float(self.obstacle_mask().mean()),
            "start_goal_m": math.dist(self.start, self.goal),
        }
