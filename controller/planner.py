"""The battery-optimal planner: Dijkstra over a lattice of position and heading.

A state is a grid point of the :class:`~econav.controller.terrain_map.TerrainMap` and one of
16 headings, the directions of the 16-neighbourhood (the 8 king moves and the 8 knight moves;
consecutive headings are 18.4-26.6 degrees apart). From state (p, h) the rover may

* move one edge to p + offset(h') for h' in {h - 1, h, h + 1}: turning from h to h' first,
  then driving straight (the grid points the move passes beside must be drivable too); or
* turn in place to (p, h - 1) or (p, h + 1).

Costs are the fitted battery model's (:class:`~econav.controller.battery_model.BatteryModel`):
a move of planar length L and height change dz costs ``model.energy(L, dz, 0, L / cruise,
C_rr)``, times a clearance factor near undrivable ground (below); a heading change dpsi costs
``k_turn * |dpsi| + p_time * |dpsi| / turn_rate``. A move
needs both ends drivable, its grade |dz| / L within ``max_grade`` (either direction) and the
terrain's grade across it, at both ends, within ``max_cross_grade``: the defaults are the grades
the rover climbs and holds (:attr:`econav.protocol.vehicle.VehicleSpec.held_grade`), steeper
than which it stalls or slides off the route. The route starts in the start heading nearest
``start_yaw`` (or any heading) and ends at the goal in any heading, so turning is charged where
the ECEM oracle makes it free.

**Clearance.** A route the battery alone prices grazes the grown obstacles wherever that is
shorter, and a rover that tracks it a few tenths of a metre off (corner cutting, slip) touches
them. As Nav2's inflation layer does, the search charges a move near undrivable ground more: its
energy times ``1 + clearance_weight * max(0, 1 - (d - h) / clearance_m)`` at each end, where d
is the grid point's distance to the nearest undrivable one (or to the first point beyond the
map's edge) and h the grid spacing (so the factor
is 1 + clearance_weight beside it and 1 from ``clearance_m`` further on). The factor steers the
search and the shortcuts only: :attr:`BatteryRoute.energy_j` is the model's energy of the route.

A lattice route can only bend by whole heading steps, so it holds small zigzags a tracker
would never drive. The route is then shortened by line of sight (:meth:`BatteryPlanner.shortcut`,
as Theta*-style post-smoothing does): a run of lattice points is replaced by the straight line
between its ends where that line is drivable (every point along it at half the grid spacing,
no step steeper than ``max_grade``) and costs no more under the model, turns at its ends
included. The reported energy is the model's for the final polyline.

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
from scipy import ndimage
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from econav.controller.angles import wrap
from econav.controller.battery_model import BatteryModel
from econav.controller.terrain_map import TerrainMap
from econav.errors import NoRouteError
from econav.protocol.vehicle import VEHICLE

_OFFSETS = [(1, 0), (0, 1), (-1, 0), (0, -1), (1, 1), (1, -1), (-1, 1), (-1, -1)]
_OFFSETS += [(2, 1), (1, 2), (-1, 2), (-2, 1), (-2, -1), (-1, -2), (1, -2), (2, -1)]
DIRECTIONS: Final[tuple[tuple[int, int], ...]] = tuple(
    sorted(_OFFSETS, key=lambda d: math.atan2(d[1], d[0]) % (2 * math.pi))
)
"""The 16 (di, dj) grid offsets in order of heading, 0 = east, counter-clockwise."""
N_HEADINGS: Final = len(DIRECTIONS)
HEADINGS: Final[NDArray[np.float64]] = np.array([math.atan2(dj, di) for di, dj in DIRECTIONS])
"""Heading of each direction [rad]."""
MAX_GRADE: Final = VEHICLE.held_grade
"""Steepest grade a move may have by default [-]."""
MAX_CROSS_GRADE: Final = VEHICLE.held_cross_grade
"""Steepest grade across a move by default [-]."""
CLEARANCE_M: Final = 0.5
"""Width of the band beside undrivable ground where moves cost more by default [m]."""
CLEARANCE_WEIGHT: Final = 1.0
"""Extra cost, as a share of a move's energy, of a move beside undrivable ground by default [-]."""
ROUGH_RADIUS_M: Final = 0.3
"""Half-width of the square round a grid point whose steepest grade rates its roughness [m]
(the wheels stand 0.19-0.2 m from the chassis centre)."""
ROUGH_GRADES: Final = (0.30, 0.45)
"""Steepest grade within ROUGH_RADIUS_M at which the roughness factor starts to rise, and at
which it reaches 1 + rough_weight [-]."""
ROUGH_WEIGHT: Final = 1.0
"""Extra cost, as a share of a move's energy, of a move on the roughest ground by default [-]."""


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


SHORTCUT_MAX_POINTS: Final = 80
"""Longest run of lattice points one straight shortcut may replace."""


@dataclass(frozen=True)
class BatteryRoute:
    """A planned route."""

    vertices: NDArray[np.float64]
    """(M, 3) vertices x, y, z [m] of the polyline from start to goal."""
    points: NDArray[np.float64]
    """(N, 3) the polyline sampled at most half a grid spacing apart, heights from the map [m]
    (for measuring the route: ECEM, length, the model's energy)."""
    energy_j: float
    """Predicted battery energy [J] of driving the polyline (its turns included)."""
    lattice_energy_j: float
    """The lattice route's search cost before the shortcuts (its energy with the clearance
    factor) [J]."""

    @property
    def planar_length(self) -> float:
        """[m]"""
        return float(np.hypot(*np.diff(self.points[:, :2], axis=0).T).sum())


class BatteryPlanner:
    """The lattice of one map under one battery model; :meth:`plan` answers a start and goal."""

    def __init__(
        self,
        terrain: TerrainMap,
        model: BatteryModel,
        max_grade: float = MAX_GRADE,
        max_cross_grade: float = MAX_CROSS_GRADE,
        clearance_m: float = CLEARANCE_M,
        clearance_weight: float = CLEARANCE_WEIGHT,
        rough_weight: float = ROUGH_WEIGHT,
    ) -> None:
        if not (clearance_m > 0 and clearance_weight >= 0 and rough_weight >= 0):
            raise ValueError(
                "need clearance_m > 0, clearance_weight >= 0 and rough_weight >= 0, got "
                f"{clearance_m}, {clearance_weight}, {rough_weight}"
            )
        self.map = terrain
        self.model = model
        self.max_grade = max_grade
        self.max_cross_grade = max_cross_grade
        gy, gx = np.gradient(terrain.heights, terrain.resolution)
        self._gradient = (gx.ravel(), gy.ravel())
        """The terrain's slope d z / d x, d z / d y at each grid point [-], flat."""
        res = terrain.resolution
        # the map's edge counts as undrivable: nothing is known beyond it
        padded = np.pad(terrain.drivable, 1, constant_values=False)
        near = ndimage.distance_transform_edt(padded)[1:-1, 1:-1] * res - res
        clearance = 1.0 + clearance_weight * np.clip(1.0 - near / clearance_m, 0.0, 1.0)
        steepest = ndimage.maximum_filter(np.hypot(gx, gy), size=2 * round(ROUGH_RADIUS_M / res) + 1)
        g0, g1 = ROUGH_GRADES
        rough = 1.0 + rough_weight * np.clip((steepest - g0) / (g1 - g0), 0.0, 1.0)
        self.cost_factor: NDArray[np.float64] = clearance * rough
        """(ny, nx) the clearance factor times the roughness factor of each grid point
        (module docstring) [-]."""
        self._factor = self.cost_factor.ravel()
        self._free = terrain.drivable.ravel()
        self._fractions: dict[int, NDArray[np.float64]] = {}
        """np.linspace(0, 1, n + 1) by n, for the shortcut lines."""
        self.graph = self._build()

    def _cross(self, nodes: NDArray[np.int64], heading: float) -> NDArray[np.float64]:
        """|grade| across ``heading`` [rad] at grid points ``nodes`` (flat indices) [-]."""
        gx, gy = self._gradient
        cross: NDArray[np.float64] = np.abs(gy[nodes] * math.cos(heading) - gx[nodes] * math.sin(heading))
        return cross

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
            heading = math.atan2(dj, di)
            ok &= (self._cross(jj * nx + ii, heading) <= self.max_cross_grade) & (
                self._cross(dst, heading) <= self.max_cross_grade
            )
            cost = m.energy(planar, dz, 0.0, planar / m.cruise_speed, t.rolling_resistance)
            cost = cost * (self._factor + self._factor[dst]) / 2
            target[d] = np.where(ok, dst, -1)
            move[d] = np.where(ok, cost, np.inf)
        # successors of state (node, h): slot k = 0, 1, 2 move along h - 1, h, h + 1; 3, 4 turn in place
        dst = np.empty((n, N_HEADINGS, SLOTS), dtype=np.int32)  # csgraph indexes with int32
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
                raise NoRouteError(
                    f"the {name} {xy} is not drivable (an obstacle, too steep or too near the map's edge)"
                )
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
        moved = np.concatenate([[True], node[1:] != node[:-1]])
        j, i = np.divmod(node[moved], nx)
        grid_xy = np.column_stack([t.x_min + i * t.resolution, t.y_min + j * t.resolution])
        first = float(HEADINGS[states[0] % N_HEADINGS])
        vertices, energy = self.shortcut(grid_xy, first)
        return BatteryRoute(
            vertices=vertices, points=self.densify(vertices[:, :2]), energy_j=energy,
            lattice_energy_j=float(dist[best]),
        )  # fmt: skip

    def densify(self, xy: NDArray[np.float64]) -> NDArray[np.float64]:
        """(N, 3) points along the polyline ``xy`` at most half a grid spacing apart, on the map."""
        s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(xy, axis=0).T))])
        n = max(1, math.ceil(s[-1] / (self.map.resolution / 2)))
        ss = np.union1d(np.linspace(0.0, s[-1], n + 1), s)
        x, y = np.interp(ss, s, xy[:, 0]), np.interp(ss, s, xy[:, 1])
        return np.column_stack([x, y, self.map.height_at(x, y)])

    # ---- line-of-sight shortening ----------------------------------------------------------
    def _straight(self, a: NDArray[np.float64], b: NDArray[np.float64]) -> tuple[float, float]:
        """Model energy [J] of driving straight from a to b (turns excluded) and its search cost
        (with the clearance factor at the grid point nearest each point of the line) [J]; inf,
        inf where the line crosses undrivable ground, a step steeper than max_grade or ground
        steeper than max_cross_grade across it."""
        t, m = self.map, self.model
        dx, dy = float(b[0] - a[0]), float(b[1] - a[1])
        planar = math.hypot(dx, dy)
        n = max(1, math.ceil(planar / (t.resolution / 2)))
        f = self._fractions.get(n)
        if f is None:
            f = self._fractions[n] = np.linspace(0.0, 1.0, n + 1)
        x, y = a[0] + f * dx, a[1] + f * dy
        # a and b are grid points of the map, so every point between them rounds onto the grid
        flat = np.rint((y - t.y_min) / t.resolution).astype(np.int64) * t.shape[1]
        flat += np.rint((x - t.x_min) / t.resolution).astype(np.int64)
        if not self._free[flat].all():
            return math.inf, math.inf
        dz = np.diff(t.height_at(x, y))
        step = planar / n
        if np.any(np.abs(dz) > self.max_grade * step + 1e-12):
            return math.inf, math.inf
        if np.any(self._cross(flat, math.atan2(dy, dx)) > self.max_cross_grade + 1e-12):
            return math.inf, math.inf
        energy = m.energy(step, dz, 0.0, step / m.cruise_speed, t.rolling_resistance)
        factor = self._factor[flat]
        return float(energy.sum()), float((energy * (factor[:-1] + factor[1:]) / 2).sum())

    def _lattice_move(self, a: NDArray[np.float64], b: NDArray[np.float64]) -> tuple[float, float]:
        """Model energy and search cost [J] of the lattice move between neighbouring grid points
        a and b, as :meth:`_build` charges it (from the end heights): what the search paid, finite for every
        move of a route, where the finer line check of :meth:`_straight` can refuse a move the
        lattice allowed (a half-cell step steeper than the move's end-to-end grade)."""
        t, m = self.map, self.model
        planar = float(np.hypot(*(b - a)))
        x, y = np.array([a[0], b[0]]), np.array([a[1], b[1]])
        z = t.height_at(x, y)
        energy = float(m.energy(planar, z[1] - z[0], 0.0, planar / m.cruise_speed, t.rolling_resistance))
        i = np.rint((x - t.x_min) / t.resolution).astype(np.int64)
        j = np.rint((y - t.y_min) / t.resolution).astype(np.int64)
        return energy, energy * float(self._factor[j * t.shape[1] + i].mean())

    def _turn(self, a: float, b: float) -> float:
        return float(self._turn_cost(wrap(b - a)))

    def shortcut(self, xy: NDArray[np.float64], start_heading: float) -> tuple[NDArray[np.float64], float]:
        """Greedy line-of-sight shortening of the polyline ``xy`` (N, 2) [m] that starts in
        ``start_heading`` [rad]: a straight line replaces a run where its search cost is no
        more; returns the (M, 3) vertices and their model energy [J]."""
        n = len(xy)
        if n < 2:
            z = self.map.height_at(xy[:, 0], xy[:, 1])
            return np.column_stack([xy, z]), 0.0
        moves = np.array([self._lattice_move(xy[k], xy[k + 1]) for k in range(n - 1)])
        seg_energy, seg = moves[:, 0], moves[:, 1]
        head = np.arctan2(np.diff(xy[:, 1]), np.diff(xy[:, 0]))
        bend = np.array([self._turn(head[q], head[q + 1]) for q in range(n - 2)])  # each corner's, once
        # sums of the moves and turns of a run as differences of running totals
        seg_sum = np.concatenate([[0.0], np.cumsum(seg)])
        bend_sum = np.concatenate([[0.0], np.cumsum(bend)])
        keep, heading_in, total = [0], start_heading, 0.0
        k = 0
        while k < n - 1:
            chosen = k + 1
            line, h = float(seg_energy[k]), math.atan2(xy[k + 1, 1] - xy[k, 1], xy[k + 1, 0] - xy[k, 0])
            turn_in = self._turn(heading_in, head[k])
            for far in range(min(n - 1, k + SHORTCUT_MAX_POINTS), k + 1, -1):
                # the lattice sub-path's cost: its moves and its interior turns, with the turn
                # into it; the straight line's: one turn in, one move; both with the turn onto
                # the rest of the route
                old = seg_sum[far] - seg_sum[k] + turn_in + bend_sum[far - 1] - bend_sum[k]
                far_h = math.atan2(xy[far, 1] - xy[k, 1], xy[far, 0] - xy[k, 0])
                far_line, far_cost = self._straight(xy[k], xy[far])
                new = far_cost + self._turn(heading_in, far_h)
                if far < n - 1:
                    old += bend[far - 1]
                    new += self._turn(far_h, head[far])
                if new <= old:
                    chosen, line, h = far, far_line, far_h
                    break
            total += line + self._turn(heading_in, h)
            heading_in, k = h, chosen
            keep.append(k)
        pts = xy[keep]
        return np.column_stack([pts, self.map.height_at(pts[:, 0], pts[:, 1])]), total


def plan_battery(
    terrain: TerrainMap,
    start: tuple[float, float],
    goal: tuple[float, float],
    model: BatteryModel,
    start_yaw: float | None = None,
) -> BatteryRoute:
    """One-off :meth:`BatteryPlanner.plan` (builds the lattice for this call)."""
    return BatteryPlanner(terrain, model).plan(start, goal, start_yaw)
