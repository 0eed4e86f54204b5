"""What a viewer draws under the rover: the terrain, its obstacles, the start, the goal and the
oracle's route, as one JSON document that the SIL's recorder serves on Zenoh
(``econav/<robot>/sil/world``, a queryable) and the viewer asks for.

| key         | value                                                                  |
|-------------|------------------------------------------------------------------------|
| run         | an id of the drive (a new drive on the same endpoint has a new one)    |
| name        | the world, e.g. "desert seed 3"                                        |
| resolution  | grid spacing [m]                                                       |
| x_min, y_min| the position of grid point (0, 0) [m] (ENU)                            |
| nx, ny      | grid points per row and per column                                     |
| heights     | ny * nx terrain heights [m], row j at y = y_min + j * resolution       |
| obstacles   | [[x, y, radius, height], ...] [m]                                      |
| start, goal | [x, y] [m] (goal: null when the drive has none yet)                    |
| oracle      | the oracle's minimum-energy route [[x, y], ...] [m], null until planned |

A world's grid is thinned to at most :data:`MAX_SIDE` points a side (every 2nd or 3rd point of
the 501-point hills), which is finer than anything a screen or a 3D panel shows of it.
numpy only.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any, Final

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from econav.firmware_sim.world import World

WORLD_TOPIC: Final = "sil/world"
"""The key, below econav/<robot>/, of the SIL's world queryable."""
TRUTH_TOPIC: Final = "sil/truth"
"""The key, below econav/<robot>/, on which the SIL republishes the plant's truth each cycle."""
MAX_SIDE: Final = 201
"""Most grid points a side of the terrain a viewer is sent."""
MAX_WORLD_BYTES: Final = 8_000_000
"""Largest world document a viewer reads [bytes]."""


@dataclass(frozen=True)
class WorldView:
    """A world as a viewer draws it (see the module docstring)."""

    name: str
    heights: NDArray[np.float64] = field(repr=False)
    """(ny, nx) terrain heights [m]."""
    resolution: float
    """Grid spacing [m]."""
    x_min: float
    y_min: float
    obstacles: tuple[tuple[float, float, float, float], ...]
    """(x, y, radius, height) of each obstacle [m]."""
    start: tuple[float, float]
    goal: tuple[float, float] | None
    oracle: tuple[tuple[float, float], ...] | None = None
    """The oracle's minimum-energy route [m]; None until planned (or when there is none)."""
    run: str = ""

    @property
    def x_max(self) -> float:
        return float(self.x_min + (self.heights.shape[1] - 1) * self.resolution)

    @property
    def y_max(self) -> float:
        return float(self.y_min + (self.heights.shape[0] - 1) * self.resolution)

    def height(self, x: float, y: float) -> float:
        """Terrain height at (x, y) [m], bilinear between grid points, clamped to the grid."""
        ny, nx = self.heights.shape
        fx = min(max((x - self.x_min) / self.resolution, 0.0), nx - 1.0)
        fy = min(max((y - self.y_min) / self.resolution, 0.0), ny - 1.0)
        if not (math.isfinite(fx) and math.isfinite(fy)):
            return 0.0
        i, j = min(int(fx), nx - 2), min(int(fy), ny - 2)
        ax, ay = fx - i, fy - j
        h = self.heights
        return float(
            (1 - ay) * ((1 - ax) * h[j, i] + ax * h[j, i + 1])
            + ay * ((1 - ax) * h[j + 1, i] + ax * h[j + 1, i + 1])
        )

    def to_json(self) -> str:
        ny, nx = self.heights.shape
        doc: dict[str, Any] = {
            "run": self.run,
            "name": self.name,
            "resolution": self.resolution,
            "x_min": self.x_min,
            "y_min": self.y_min,
            "nx": nx,
            "ny": ny,
            "heights": [round(float(v), 3) for v in self.heights.ravel()],
            "obstacles": [list(o) for o in self.obstacles],
            "start": list(self.start),
            "goal": None if self.goal is None else list(self.goal),
            "oracle": None if self.oracle is None else [[round(x, 3), round(y, 3)] for x, y in self.oracle],
        }
        return json.dumps(doc, allow_nan=False)

    @classmethod
    def from_json(cls, text: str | bytes) -> WorldView:
        """The world a document describes; ValueError naming what is wrong with it."""
        if len(text) > MAX_WORLD_BYTES:
            raise ValueError(f"world document of {len(text)} bytes; at most {MAX_WORLD_BYTES}")
        try:
            d = json.loads(text)
            nx, ny = int(d["nx"]), int(d["ny"])
            heights = np.asarray(d["heights"], dtype=np.float64)
            if nx < 2 or ny < 2 or heights.shape != (nx * ny,) or not np.isfinite(heights).all():
                raise ValueError(f"heights: {heights.shape[0]} finite values expected as {ny} x {nx}")
            resolution = float(d["resolution"])
            if not (math.isfinite(resolution) and resolution > 0):
                raise ValueError(f"resolution {resolution}")
            obstacles = tuple((float(x), float(y), float(r), float(h)) for x, y, r, h in d["obstacles"])
            oracle = d.get("oracle")
            goal = d.get("goal")
            return cls(
                name=str(d["name"]),
                heights=heights.reshape(ny, nx),
                resolution=resolution,
                x_min=float(d["x_min"]),
                y_min=float(d["y_min"]),
                obstacles=obstacles,
                start=(float(d["start"][0]), float(d["start"][1])),
                goal=None if goal is None else (float(goal[0]), float(goal[1])),
                oracle=None if oracle is None else tuple((float(x), float(y)) for x, y in oracle),
                run=str(d.get("run", "")),
            )
        except (KeyError, TypeError, IndexError, json.JSONDecodeError) as e:
            raise ValueError(f"not a world document ({type(e).__name__}: {e})") from None

    @classmethod
    def from_world(
        cls,
        world: World,
        start: tuple[float, float] | None = None,
        goal: tuple[float, float] | None = None,
        extra_obstacles: tuple[tuple[float, float, float, float], ...] = (),
        run: str = "",
    ) -> WorldView:
        """``world`` thinned to :data:`MAX_SIDE` points a side; ``start`` and ``goal`` default to
        the world's, ``extra_obstacles`` (x, y, radius, height) are added to its own."""
        h = world.heights
        step = max(1, math.ceil((max(h.shape) - 1) / (MAX_SIDE - 1)))
        return cls(
            name=f"{world.kind} seed {world.seed}",
            heights=np.ascontiguousarray(h[::step, ::step], dtype=np.float64),
            resolution=world.resolution * step,
            x_min=world.x_min,
            y_min=world.y_min,
            obstacles=tuple((o.x, o.y, o.radius, o.height) for o in world.obstacles) + extra_obstacles,
            start=start or world.start,
            goal=goal if goal is not None else world.goal,
            run=run,
        )

    def with_oracle(self, route: tuple[tuple[float, float], ...] | None) -> WorldView:
        return replace(self, oracle=route)
