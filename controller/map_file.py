"""The terrain map file a user supplies: a surveyed height grid and obstacle mask (``.npz``).

| key                | value                                                        |
|--------------------|--------------------------------------------------------------|
| format             | the string "econav-map"                                      |
| version            | 1                                                            |
| heights            | (ny, nx) float, terrain height [m]: row j at y = y_min + j * res, |
|                    | column i at x = x_min + i * res (ENU)                        |
| obstacles          | (ny, nx) bool, True where a grid point lies inside an obstacle (not grown) |
| origin             | (2,) float, (x_min, y_min) of grid point (0, 0) [m]          |
| resolution         | float, grid spacing [m], 0.01-10                             |
| rolling_resistance | float, the ground's coefficient of rolling resistance [-], 0-1 |

``numpy.savez`` writes one (:func:`save_map`); ``econav map --world W --seed N --out F`` writes
the map of a generated world. :func:`load_map` refuses a file that is not such a map with a
MapError naming the key and the fault (shape, type, NaN heights, resolution), reading it with
``allow_pickle=False``.

The planner does not read obstacles as they are: :meth:`SurveyMap.planner_map` marks where the
rover may stand, every grid point whose grade is within the rover's rating and whose distance
to the nearest obstacle point (a Euclidean distance transform) exceeds its footprint radius plus
a clearance plus half a grid spacing (an obstacle point stands for its cell), and whose
distance to the map's edge is at least the radius plus the clearance: no route leaves the
rover's grown footprint off the map. On the default
worlds this marks 0.2-2 % of the points otherwise than the planner map made from the exact
obstacle circles (:func:`econav.firmware_sim.maps.terrain_map`), all on the grown rims.
numpy/scipy only: the onboard controller loads maps.
"""

from __future__ import annotations

import math
import os
import stat
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Final

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from econav.controller.terrain_map import TerrainMap
from econav.errors import MapError

FORMAT: Final = "econav-map"
VERSION: Final = 1
KEYS: Final[tuple[str, ...]] = (
    "format", "version", "heights", "obstacles", "origin", "resolution", "rolling_resistance",
)  # fmt: skip
MAX_CELLS: Final = 300_000
"""Largest grid a map may have [points]: a 50 m square at 0.1 m has 251,001, and the planner's
lattice takes ~2.6 kB and ~10 us to build per point (0.8 GB, ~4 s at this bound)."""
MAX_MEMBER_BYTES: Final = 8 * MAX_CELLS + 4096
"""Largest uncompressed member of a map file (float64 heights of MAX_CELLS points and a header)."""
MAX_COORDINATE_M: Final = 1e7
"""Largest |origin| [m]: a local frame (beyond it the grid's spacing is lost to rounding)."""
RESOLUTION_RANGE: Final = (0.01, 10.0)
"""Allowed grid spacing [m]."""
PLANNING_CLEARANCE_M: Final = 0.25
"""Margin beyond the rover's footprint radius by which obstacles are grown for planning [m]: a
tracker aiming 0.6-1.5 m ahead cuts corners, and routes that graze the bare inflated footprint
collided on the rocky world's boulders (oracle_drive --battery)."""


@dataclass(frozen=True)
class SurveyMap:
    """A map as surveyed: heights and obstacles, before the planner grows anything."""

    heights: NDArray[np.float64]
    obstacles: NDArray[np.bool_]
    x_min: float
    y_min: float
    resolution: float
    rolling_resistance: float

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """(x_min, x_max, y_min, y_max) [m] of the grid."""
        ny, nx = self.heights.shape
        return (
            self.x_min, self.x_min + (nx - 1) * self.resolution,
            self.y_min, self.y_min + (ny - 1) * self.resolution,
        )  # fmt: skip

    def contains(self, x: float, y: float) -> bool:
        x0, x1, y0, y1 = self.bounds
        return x0 <= x <= x1 and y0 <= y <= y1

    def grade(self) -> NDArray[np.float64]:
        """(ny, nx) terrain grade |grad z| (rise over run)."""
        gy, gx = np.gradient(self.heights, self.resolution)
        out: NDArray[np.float64] = np.hypot(gx, gy)
        return out

    def planner_map(self, radius_m: float, max_grade: float) -> TerrainMap:
        """Where a rover of footprint radius ``radius_m`` (clearance included) [m] rated for
        ``max_grade`` may stand, with these heights (the planner's map)."""
        return TerrainMap(
            heights=self.heights,
            drivable=(self.grade() <= max_grade) & clear_of(self.obstacles, self.resolution, radius_m),
            resolution=self.resolution,
            x_min=self.x_min,
            y_min=self.y_min,
            rolling_resistance=self.rolling_resistance,
        )


def clear_of(obstacles: NDArray[np.bool_], resolution: float, radius_m: float) -> NDArray[np.bool_]:
    """(ny, nx) grid points farther than ``radius_m`` + half a spacing [m] from every obstacle
    point of ``obstacles`` (an obstacle point stands for its cell) and at least ``radius_m`` from
    the map's edge (its outermost grid points): nothing is known beyond it, so a rover's
    footprint stays on the map."""
    if obstacles.any():
        dist = ndimage.distance_transform_edt(~obstacles) * resolution
        clear: NDArray[np.bool_] = dist > radius_m + resolution / 2
    else:
        clear = np.ones(obstacles.shape, np.bool_)
    ny, nx = obstacles.shape
    rows, cols = np.arange(ny), np.arange(nx)
    steps = np.minimum.outer(np.minimum(rows, ny - 1 - rows), np.minimum(cols, nx - 1 - cols))
    # a grid point's distance to the edge is a whole number of spacings: no rounding moves it
    inside: NDArray[np.bool_] = steps >= math.ceil(radius_m / resolution - 1e-9)
    return clear & inside


def save_map(path: str | Path, m: SurveyMap) -> None:
    """Write ``m`` as a map file (a temporary name, then renamed); MapError if ``path`` is a folder."""
    path = Path(path)
    if path.is_dir():
        raise MapError(f"{path}: is a folder; give the map file's name")
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez_compressed(
        tmp,
        format=np.array(FORMAT),
        version=np.array(VERSION),
        heights=np.asarray(m.heights, np.float64),
        obstacles=np.asarray(m.obstacles, bool),
        origin=np.array([m.x_min, m.y_min]),
        resolution=np.array(m.resolution),
        rolling_resistance=np.array(m.rolling_resistance),
    )
    tmp.replace(path)


def load_map(path: str | Path) -> SurveyMap:
    """Read and check a map file.

    Raises:
        MapError: unreadable, not a map, or a key missing or wrong (the message names it).
    """
    where = str(path)
    data = _read_members(path, where)
    missing = [k for k in KEYS if k not in data]
    if missing:
        raise MapError(
            f"{where}: not an econav map: key {missing[0]!r} is missing (a map has {', '.join(KEYS)})"
        )
    fmt = data["format"]
    if fmt.shape != () or fmt.dtype.kind != "U" or str(fmt) != FORMAT:
        raise MapError(f"{where}: key 'format' is {fmt!r}; expected {FORMAT!r}")
    version = data["version"]
    if version.shape != () or version.dtype.kind not in "iu" or int(version) != VERSION:
        raise MapError(
            f"{where}: key 'version' is {version!r}; this econav reads version {VERSION} (an integer)"
        )
    h, ob = data["heights"], data["obstacles"]
    if h.ndim != 2 or min(h.shape) < 2 or h.dtype.kind != "f":
        raise MapError(
            f"{where}: key 'heights' must be a 2-D float grid of at least 2 x 2, got {h.dtype} {h.shape}"
        )
    if h.size > MAX_CELLS:
        raise MapError(f"{where}: key 'heights' has {h.size:,} points; at most {MAX_CELLS:,}")
    with np.errstate(over="ignore"):  # a longdouble beyond float64's range becomes inf: checked next
        h = h.astype(np.float64)
    bad = ~np.isfinite(h)
    if bad.any():
        j, i = np.argwhere(bad)[0]
        raise MapError(
            f"{where}: key 'heights' has {int(bad.sum())} non-finite values (first at row {j}, column {i})"
        )
    if ob.shape != h.shape or ob.dtype != np.bool_:
        raise MapError(
            f"{where}: key 'obstacles' must be a bool grid of shape {h.shape}, got {ob.dtype} {ob.shape}"
        )
    origin = data["origin"]
    if origin.shape != (2,) or origin.dtype.kind not in "iuf":
        raise MapError(f"{where}: key 'origin' must be two real numbers (x_min, y_min) [m], got {origin!r}")
    with np.errstate(over="ignore"):
        origin = origin.astype(np.float64)
    if not np.all(np.isfinite(origin)) or np.abs(origin).max() > MAX_COORDINATE_M:
        raise MapError(
            f"{where}: key 'origin' must be finite and within {MAX_COORDINATE_M:g} m of 0 (a local frame), "
            f"got {origin.tolist()}"
        )
    res = _scalar(data, "resolution", where)
    lo, hi = RESOLUTION_RANGE
    if not lo <= res <= hi:
        raise MapError(f"{where}: key 'resolution' is {res!r} m; it must be {lo:g}-{hi:g} m")
    crr = _scalar(data, "rolling_resistance", where)
    if not 0 <= crr < 1:
        raise MapError(f"{where}: key 'rolling_resistance' is {crr!r}; it must be in [0, 1)")
    return SurveyMap(
        heights=np.asarray(h, np.float64),
        obstacles=np.asarray(ob, np.bool_),
        x_min=float(origin[0]),
        y_min=float(origin[1]),
        resolution=res,
        rolling_resistance=crr,
    )


def _scalar(data: dict[str, NDArray[np.generic]], key: str, where: str) -> float:
    v = data[key]
    if v.shape != () or v.dtype.kind not in "iuf" or not math.isfinite(float(v)):
        raise MapError(f"{where}: key {key!r} must be one finite real number, got {v!r}")
    return float(v)


def _read_members(path: str | Path, where: str) -> dict[str, NDArray[np.generic]]:
    """The map's keys (only those of :data:`KEYS`) as arrays, each member's size checked before
    it is read; MapError for anything that is not a regular, readable .npz file."""
    try:
        if not stat.S_ISREG(os.stat(path).st_mode):
            raise MapError(f"{where}: is a folder or a device, not a map file")
        with open(path, "rb") as f:
            magic = f.read(4)
        if magic != b"PK\x03\x04":
            raise MapError(f"{where}: not an .npz map (no zip header; save one with numpy.savez)")
        with np.load(path, allow_pickle=False) as z:
            data = {}
            for key in KEYS:
                if key not in z.files:
                    continue
                size = z.zip.getinfo(f"{key}.npy").file_size
                if size > MAX_MEMBER_BYTES:
                    raise MapError(
                        f"{where}: key {key!r} holds {size:,} bytes; a map's largest is {MAX_MEMBER_BYTES:,}"
                    )
                value = z[key]
                if not isinstance(value, np.ndarray):
                    raise MapError(f"{where}: key {key!r} is not an array")
                data[key] = value
            return data
    except MapError:
        raise
    except FileNotFoundError:
        raise MapError(f"{where}: no such map file") from None
    except IsADirectoryError:
        raise MapError(f"{where}: is a folder, not a map file") from None
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile, RuntimeError, NotImplementedError,
            MemoryError) as e:  # fmt: skip
        raise MapError(f"{where}: not a readable .npz map ({type(e).__name__}: {e})") from None
