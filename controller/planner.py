"""The battery-optimal planner: Dijkstra over a lattice of position and heading.

A state is a grid point of the :class:`~econav.controller.terrain_map.TerrainMap` and one of
16 headings, the directions of the 16-neighbourhood (the 8 king moves and the 8 knight moves;
consecutive headings are 18.4-26.6 degrees apart). From state (p, h) the rover may

* move one edge to p + offset(h') for h' in {h - 1, h, h + 1}: turning from h to h' first,
  then driving straight (the grid points the move passes beside must be drivable too); or
* turn in place to (p, h - 1) or (p, h + 1).

Costs are the fitted battery model's (:class:`~econav.controller.battery_model.BatteryModel`):
a move of planar length L and height change dz costs ``model.energy(L, dz, 0, L / cruise,
C_rr)``; a heading change dpsi costs ``k_turn * |dpsi| + p_time * |dpsi| / turn_rate``. A move
needs both ends drivable and its grade |dz| / L within ``max_grade`` (either direction, as the
ECEM oracle). The route starts in the start heading nearest ``start_yaw`` (or any heading) and
ends at the goal in any heading, so turning is charged where the ECEM oracle makes it free.

:class:`BatteryPlanner` builds the lattice once per map and model (vectorised, no Python loop
over cells) and answers each start and goal with one Dijkstra run (scipy's, in C).
numpy/scipy only: the onboard controller plans with it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Final

import numpy as np
from numpy.typing import NDArray
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from econav.controller.angles import wrap
from econav.controller.battery_model import BatteryModel
from econav.controller.terrain_map import TerrainMap
from econav.errors import NoRouteError

_OFFSETS = [(1, 0), (0, 1), (-1, 0), (0, -1), (1, 1), (1, -1), (-1, 1), (-1, -1)]
_OFFSETS += [(2, 1), (1, 2), (-1, 2), (-2, 1), (-2, -1), (-1, -2), (1, -2), (2, -1)]
DIRECTIONS: Final[tuple[tuple[int, int], ...]] = tuple(
    sorted(_OFFSETS, key=lambda d: math.atan2(d[1], d[0]) % (2 * math.pi))
)
"""The 16 (di, dj) grid offsets in order of heading, 0 = east, counter-clockwise."""
N_HEADINGS: Final = len(DIRECTIONS)
HEADINGS: Final[NDArray[np.float64]] = np.array([math.atan2(dj, di) for di, dj in DIRECTIONS])
"""Heading of each direction [rad]."""
MAX_GRADE: Final = 0.35
"""Steepest grade a move may have (the Pioneer 3-AT's rating) [-]."""


def _swept(di: int, dj: int) -> tuple[tuple[int, int], ...]:
    """The grid points a move (di, dj) passes beside, which must be drivable too: a diagonal
    may not cut an undrivable corner, a knight move may not hop over a one-cell wall."""
    if abs(di) == 2:
        return ((di // 2, 0), (di // 2, dj))
    if abs(dj) == 2:
        return ((0, dj // 2), (di, dj // 2))
    if di and dj:
        return ((di, 0), (0, dj))
    return ()


SLOTS: Final = 5
"""Successors per state: three moves (h - 1, h, h + 1) and two turns in place."""


@dataclass(frozen=True)
class BatteryRoute:
    """A planned route."""

    points: NDArray[np.float64]
    """(N, 3) grid points x, y, z [m] from start to goal (a turn in place repeats no point)."""
    headings: NDArray[np.float64]
    """(N,) heading on arrival at each point [rad] (the start's: the start state's)."""
    energy_j: float
    """Predicted battery energy [J] of the lattice moves and turns."""

    @property
    def planar_length(self) -> float:
        """[m]"""
        return float(np.hypot(*np.diff(self.points[:, :2], axis=0).T).sum())


class BatteryPlanner:
    """The lattice of one map under one battery model; :meth:`plan` answers a start and goal."""

    def __init__(self, terrain: TerrainMap, model: BatteryModel, max_grade: float = MAX_GRADE) -> None:
        self.map = terrain
        self.model = model
        self.max_grade = max_grade
        self.graph = self._build()

    def _turn_cost(self, dpsi: NDArray[np.float64] | float) -> NDArray[np.float64]:
        m = self.model
        a = np.abs(np.asarray(dpsi, dtype=np.float64))
        cost: NDArray[np.float64] = m.k_turn * a + m.p_time * a / m.turn_rate
        return cost

    def _build(self) -> csr_matrix:
        t, m = self.map, self.model
        h, free = t.heights, t.drivable
        ny, nx = h.shape
        n = nx * ny
        jj, ii = np.divmod(np.arange(n), nx)
        # per direction d: the move from every node, its target node and its cost (inf: none)
        target = np.full((N_HEADINGS, n), -1, dtype=np.int64)
        move = np.full((N_HEADINGS, n), np.inf)
        flat_free, flat_h = free.ravel(), h.ravel()
        for d, (di, dj) in enumerate(DIRECTIONS):
            i2, j2 = ii + di, jj + dj
            ok = (i2 >= 0) & (i2 < nx) & (j2 >= 0) & (j2 < ny) & flat_free
            dst = np.where(ok, j2 * nx + i2, 0)
            ok &= flat_free[dst]
            for si, sj in _swept(di, dj):  # inside the grid whenever the move's end is
                ok &= flat_free[np.where(ok, (jj + sj) * nx + ii + si, 0)]
            planar = math.hypot(di, dj) * t.resolution
            dz = flat_h[dst] - flat_h
            ok &= np.abs(dz) <= self.max_grade * planar
            cost = m.energy(planar, dz, 0.0, planar / m.cruise_speed, t.rolling_resistance)
            target[d] = np.where(ok, dst, -1)
            move[d] = np.where(ok, cost, np.inf)
        # successors of state (node, h): slot k = 0, 1, 2 move along h - 1, h, h + 1; 3, 4 turn in place
        dst = np.empty((n, N_HEADINGS, SLOTS), dtype=np.int64)
        cost = np.empty((n, N_HEADINGS, SLOTS))
        nodes = np.arange(n)
        for hd in range(N_HEADINGS):
            for k, step in enumerate((-1, 0, 1)):
                d = (hd + step) % N_HEADINGS
                turn = self._turn_cost(wrap(float(HEADINGS[d] - HEADINGS[hd])))
                dst[:, hd, k] = target[d] * N_HEADINGS + d
                cost[:, hd, k] = move[d] + turn
            for k, step in ((3, -1), (4, 1)):
                d = (hd + step) % N_HEADINGS
                dst[:, hd, k] = nodes * N_HEADINGS + d
                cost[:, hd, k] = np.where(
                    flat_free, self._turn_cost(wrap(float(HEADINGS[d] - HEADINGS[hd]))), np.inf
                )
        dst, cost = dst.reshape(-1, SLOTS), cost.reshape(-1, SLOTS)
        valid = np.isfinite(cost)
        indptr = np.concatenate([[0], np.cumsum(valid.sum(axis=1))])
        # a zero-cost edge would vanish from a sparse matrix: no move or turn is free (p_time > 0
        # or the turn/length terms); keep a floor anyway
        data = np.maximum(cost[valid], 1e-9)
        states = n * N_HEADINGS
        return csr_matrix((data, dst[valid], indptr), shape=(states, states))

    def plan(
        self, start: tuple[float, float], goal: tuple[float, float], start_yaw: float | None = None
    ) -> BatteryRoute:
        """The cheapest route from ``start`` (heading ``start_yaw``, None: free) to ``goal``.

        Raises:
            NoRouteError: the start or goal lies off the map or on undrivable ground, or no
                drivable route joins them.
        """
        t = self.map
        nx = t.shape[1]
        ends = []
        for name, xy in (("start", start), ("goal", goal)):
            cell = t.cell(*xy)
            if cell is None:
                raise NoRouteError(f"the {name} {xy} lies outside the map")
            if not t.drivable[cell]:
                raise NoRouteError(f"the {name} {xy} is not drivable (an obstacle or too steep)")
            ends.append(cell[0] * nx + cell[1])
        s_node, g_node = ends
        if start_yaw is None:
            sources = [s_node * N_HEADINGS + hd for hd in range(N_HEADINGS)]
        else:
            nearest = int(np.argmin([abs(wrap(float(a - start_yaw))) for a in HEADINGS]))
            sources = [s_node * N_HEADINGS + nearest]
        dist, pred, _ = dijkstra(
            self.graph, directed=True, indices=sources, return_predecessors=True, min_only=True
        )
        goal_states = g_node * N_HEADINGS + np.arange(N_HEADINGS)
        best = int(goal_states[np.argmin(dist[goal_states])])
        if not math.isfinite(dist[best]):
            raise NoRouteError("no drivable route joins the start and the goal")
        states = [best]
        while states[-1] not in sources:
            states.append(int(pred[states[-1]]))
        states.reverse()
        node = np.array(states) // N_HEADINGS
        heading = HEADINGS[np.array(states) % N_HEADINGS]
        moved = np.concatenate([[True], node[1:] != node[:-1]])
        node, heading = node[moved], heading[moved]
        j, i = np.divmod(node, nx)
        points = np.column_stack([t.x_min + i * t.resolution, t.y_min + j * t.resolution, t.heights[j, i]])
        return BatteryRoute(points=points, headings=heading, energy_j=float(dist[best]))


def plan_battery(
    terrain: TerrainMap,
    start: tuple[float, float],
    goal: tuple[float, float],
    model: BatteryModel,
    start_yaw: float | None = None,
) -> BatteryRoute:
    """One-off :meth:`BatteryPlanner.plan` (builds the lattice for this call)."""
    return BatteryPlanner(terrain, model).plan(start, goal, start_yaw)
