"""The map the onboard planner reads: terrain heights, where the rover may drive, and the
ground's rolling resistance. numpy only; :func:`econav.firmware_sim.maps.terrain_map` makes one
from a simulated world."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from econav.errors import ConfigError


def bilinear(
    heights: NDArray[np.float64],
    x_min: float,
    y_min: float,
    resolution: float,
    x: float | NDArray[np.float64],
    y: float | NDArray[np.float64],
) -> NDArray[np.float64]:
    """Bilinearly interpolated ``heights[j, i]`` (at x_min + i * resolution, y_min + j *
    resolution) at (x, y) [m], clamped to the grid: the one interpolation of a height grid,
    :meth:`econav.firmware_sim.world.World.height_at`'s and :meth:`TerrainMap.height_at`'s."""
    ny, nx = heights.shape
    fi = np.clip((np.asarray(x, float) - x_min) / resolution, 0.0, nx - 1.000001)
    fj = np.clip((np.asarray(y, float) - y_min) / resolution, 0.0, ny - 1.000001)
    i0 = np.floor(fi).astype(int)
    j0 = np.floor(fj).astype(int)
    tx = fi - i0
    ty = fj - j0
    h = heights
    z: NDArray[np.float64] = (
        h[j0, i0] * (1 - tx) * (1 - ty)
        + h[j0, i0 + 1] * tx * (1 - ty)
        + h[j0 + 1, i0] * (1 - tx) * ty
        + h[j0 + 1, i0 + 1] * tx * ty
    )
    return z


@dataclass(frozen=True)
class TerrainMap:
    """A gridded map. ``heights[j, i]`` is the height at x = x_min + i * resolution,
    y = y_min + j * resolution (ENU metres, as :class:`econav.firmware_sim.world.World`)."""

    heights: NDArray[np.float64]
    """(ny, nx) terrain heights [m]."""
    drivable: NDArray[np.bool_]
    """(ny, nx) grid points the rover may occupy (grade within its rating, clear of obstacles
    grown by its footprint radius)."""
    resolution: float
    """Grid spacing [m]."""
    x_min: float
    """x of column 0 [m]."""
    y_min: float
    """y of row 0 [m]."""
    rolling_resistance: float
    """Coefficient of rolling resistance of the ground [-]."""

    def __post_init__(self) -> None:
        h, d = np.asarray(self.heights), np.asarray(self.drivable)
        if h.ndim != 2 or min(h.shape) < 2:
            raise ConfigError(
                f"terrain map: heights must be a 2-D grid of at least 2 x 2, got shape {h.shape}"
            )
        if d.shape != h.shape or d.dtype != np.bool_:
            raise ConfigError(f"terrain map: drivable must be a boolean grid of shape {h.shape}")
        if not np.all(np.isfinite(h)):
            raise ConfigError("terrain map: heights must be finite")
        if not (np.isfinite(self.resolution) and self.resolution > 0):
            raise ConfigError(f"terrain map: resolution must be > 0 m, got {self.resolution}")
        if not (np.isfinite(self.x_min) and np.isfinite(self.y_min)):
            raise ConfigError("terrain map: x_min and y_min must be finite")
        if not (np.isfinite(self.rolling_resistance) and 0 <= self.rolling_resistance < 1):
            raise ConfigError(
                f"terrain map: rolling_resistance must be in [0, 1), got {self.rolling_resistance}"
            )

    @property
    def shape(self) -> tuple[int, int]:
        ny, nx = self.heights.shape
        return ny, nx

    def cell(self, x: float, y: float) -> tuple[int, int] | None:
        """(j, i) of the grid point nearest (x, y), None outside the map."""
        ny, nx = self.heights.shape
        fi, fj = (x - self.x_min) / self.resolution, (y - self.y_min) / self.resolution
        if not (-0.5 <= fi < nx - 0.5 and -0.5 <= fj < ny - 0.5):  # NaN and inf fail too
            return None
        i, j = round(fi), round(fj)
        return (j, i) if 0 <= i < nx and 0 <= j < ny else None

    def height_at(self, x: NDArray[np.float64], y: NDArray[np.float64]) -> NDArray[np.float64]:
        """Bilinearly interpolated heights [m] at points (x, y) [m], clamped to the grid."""
        return bilinear(self.heights, self.x_min, self.y_min, self.resolution, x, y)

    def drivable_at(self, x: NDArray[np.float64], y: NDArray[np.float64]) -> NDArray[np.bool_]:
        """Whether the grid point nearest each (x, y) is drivable (False outside the map)."""
        ny, nx = self.heights.shape
        i = np.round((np.asarray(x, float) - self.x_min) / self.resolution).astype(int)
        j = np.round((np.asarray(y, float) - self.y_min) / self.resolution).astype(int)
        inside = (i >= 0) & (i < nx) & (j >= 0) & (j < ny)
        out: NDArray[np.bool_] = inside & self.drivable[np.clip(j, 0, ny - 1), np.clip(i, 0, nx - 1)]
        return out
