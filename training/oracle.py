"""The energy-optimal reference planner: Dijkstra on the world's grid with ECEM edge costs.

The graph has a node per grid point the rover may occupy (outside every obstacle footprint
grown by the rover's circumscribed radius, and no steeper than its rated 35 % grade in any
direction: :func:`econav.firmware_sim.worldgen.drivable_mask`, the rule the world generator checks)
and a directed edge to each neighbour in a
16-neighbourhood (the 8 king moves and the 8 knight moves, so routes are not bound to
multiples of 45 degrees). An edge is dropped when its grade |dz| / planar exceeds the rover's
rated climb (35 %), in either direction.

* Minimum-energy route: edge cost = ECEM energy E (Eqs 6-10) + TIE_BREAK * D. Level ground
  costs 0 in the literal model, so many routes tie; the tiny length term picks the shortest of
  them and changes the energy optimum by at most TIE_BREAK * (route length), < 1e-4 u here.
* Shortest route: edge cost = D, the 3-D length.

Both routes are reported with their ECEM energy and 3-D length, recomputed along the route.
Note that the true continuous optimum can only be lower than a grid route's energy, and that
on a steady climb the optimum zig-zags: ECEM per metre of height, (beta / sin beta) * eta_us /
(pi/4), falls as the slope flattens, so switchbacks save energy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Final

import numpy as np
from numpy.typing import NDArray
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from econav.controller.energy import PAPER, EcemParams, energy_from_deltas, segment_energies
from econav.errors import NoRouteError
from econav.firmware_sim.rover import PIONEER_3AT, RoverParams
from econav.firmware_sim.world import World
from econav.firmware_sim.worldgen import drivable_mask

KING: Final[tuple[tuple[int, int], ...]] = (
    (1, 0),
    (0, 1),
    (-1, 0),
    (0, -1),
    (1, 1),
    (1, -1),
    (-1, 1),
    (-1, -1),
)
KNIGHT: Final[tuple[tuple[int, int], ...]] = (
    (2, 1),
    (1, 2),
    (-1, 2),
    (-2, 1),
    (-2, -1),
    (-1, -2),
    (1, -2),
    (2, -1),
)
NEIGHBOURS_16: Final = KING + KNIGHT
TIE_BREAK: Final[float] = 1e-6
"""Length term of the minimum-energy edge cost [u/m]."""


@dataclass(frozen=True)
class Route:
    """A planned route."""

    points: NDArray[np.float64]
    """(N, 3) grid points x, y, z [m] from start to goal."""
    energy: float
    """ECEM energy along the route [u]."""
    length: float
    """3-D length [m]."""

    @property
    def planar_length(self) -> float:
        """Length projected on the ground plane [m]."""
        return float(np.hypot(*np.diff(self.points[:, :2], axis=0).T).sum())


@dataclass(frozen=True)
class OracleResult:
    """The two reference routes for one start and goal."""

    min_energy: Route
    shortest: Route


@dataclass(frozen=True)
class GridGraph:
    """Directed edges of the drivable grid (node = j * nx + i)."""

    src: NDArray[np.int64]
    dst: NDArray[np.int64]
    length: NDArray[np.float64]
    """D per edge [m]."""
    energy: NDArray[np.float64]
    """ECEM E per edge [u]."""
    n_nodes: int
    free: NDArray[np.bool_]
    """(ny, nx) the grid points the rover may occupy (:func:`econav.firmware_sim.worldgen.drivable_mask`)."""


def build_graph(
    world: World,
    rover: RoverParams = PIONEER_3AT,
    params: EcemParams = PAPER,
    neighbours: tuple[tuple[int, int], ...] = NEIGHBOURS_16,
) -> GridGraph:
    """Every drivable edge of ``world``'s grid with its length and ECEM energy (vectorised)."""
    h = world.heights
    ny, nx = h.shape
    free = drivable_mask(world, rover)
    jj, ii = np.mgrid[0:ny, 0:nx]
    srcs, dsts, lengths, energies = [], [], [], []
    for di, dj in neighbours:
        i2, j2 = ii + di, jj + dj
        ok = (i2 >= 0) & (i2 < nx) & (j2 >= 0) & (j2 < ny)
        i1, j1, i2, j2 = ii[ok], jj[ok], i2[ok], j2[ok]
        keep = free[j1, i1] & free[j2, i2]
        i1, j1, i2, j2 = i1[keep], j1[keep], i2[keep], j2[keep]
        planar = np.full(i1.shape, math.hypot(di, dj) * world.resolution)
        dz = h[j2, i2] - h[j1, i1]
        drivable = np.abs(dz) <= rover.max_grade * planar
        planar, dz = planar[drivable], dz[drivable]
        length, _, energy = energy_from_deltas(planar, dz, params)
        srcs.append((j1 * nx + i1)[drivable])
        dsts.append((j2 * nx + i2)[drivable])
        lengths.append(length)
        energies.append(energy)
    return GridGraph(
        src=np.concatenate(srcs),
        dst=np.concatenate(dsts),
        length=np.concatenate(lengths),
        energy=np.concatenate(energies),
        n_nodes=nx * ny,
        free=free,
    )


def _node(world: World, xy: tuple[float, float]) -> int:
    nx = world.heights.shape[1]
    if not world.contains(*xy):
        raise NoRouteError(f"point {xy} lies outside the world {world.bounds}")
    i = round((xy[0] - world.x_min) / world.resolution)
    j = round((xy[1] - world.y_min) / world.resolution)
    return int(j * nx + i)


def _route(
    world: World, graph: GridGraph, cost: NDArray[np.float64], start: int, goal: int, params: EcemParams
) -> Route:
    matrix = csr_matrix((cost, (graph.src, graph.dst)), shape=(graph.n_nodes, graph.n_nodes))
    dist, pred = dijkstra(matrix, directed=True, indices=start, return_predecessors=True)
    if not math.isfinite(dist[goal]):
        raise NoRouteError("no drivable route joins the start and the goal")
    nodes = [goal]
    while nodes[-1] != start:
        nodes.append(int(pred[nodes[-1]]))
    nodes.reverse()
    nx = world.heights.shape[1]
    idx = np.array(nodes)
    j, i = idx // nx, idx % nx
    points = np.column_stack(
        [world.x_min + i * world.resolution, world.y_min + j * world.resolution, world.heights[j, i]]
    )
    seg = segment_energies(points, params)
    return Route(points=points, energy=seg.total_energy, length=seg.total_length)


def plan(
    world: World,
    start: tuple[float, float] | None = None,
    goal: tuple[float, float] | None = None,
    rover: RoverParams = PIONEER_3AT,
    params: EcemParams = PAPER,
    neighbours: tuple[tuple[int, int], ...] = NEIGHBOURS_16,
    graph: GridGraph | None = None,
) -> OracleResult:
    """Minimum-energy and shortest routes from ``start`` to ``goal`` (default: the world's), on
    ``graph`` when given (:func:`build_graph` of this world, rover, params and neighbours: many
    start/goal pairs on one world build it once).

    Raises:
        NoRouteError: the start or goal is not drivable, or no drivable route joins them.
    """
    graph = graph or build_graph(world, rover, params, neighbours)
    s = _node(world, start or world.start)
    g = _node(world, goal or world.goal)
    for name, node in (("start", s), ("goal", g)):
        if not np.any(graph.src == node):
            raise NoRouteError(
                f"the {name} is not drivable (inside an inflated obstacle or on a too-steep cell)"
            )
    return OracleResult(
        min_energy=_route(world, graph, graph.energy + TIE_BREAK * graph.length, s, g, params),
        shortest=_route(world, graph, graph.length, s, g, params),
    )


@dataclass(frozen=True)
class CostToGo:
    """The oracle's cost from every grid point to the goal, E + length_cost * D along the cheapest route.

    Grid points with no route (obstacles, steep cells, cut-off pockets) take the value of the
    nearest point that has one plus the distance to it times ``fill_slope``, so the field is
    finite everywhere and still rises into obstacles. :meth:`at` interpolates bilinearly.
    """

    world: World
    values: NDArray[np.float64]
    """(ny, nx) cost to go [u]."""
    next_node: NDArray[np.int32]
    """(ny * nx,) the next grid node on the cheapest route to the goal (-9999: none)."""

    def route(self, start: tuple[float, float]) -> NDArray[np.float64]:
        """(N, 2) grid points [m] of the cheapest route from ``start`` to the goal under this field's
        edge costs. Raises NoRouteError where the start has none."""
        w = self.world
        nx = self.values.shape[1]
        n = _node(w, start)
        nodes = [n]
        while self.next_node[n] >= 0:
            n = int(self.next_node[n])
            nodes.append(n)
        if len(nodes) < 2:
            raise NoRouteError(f"no route from {start} under this field")
        idx = np.array(nodes)
        return np.column_stack([w.x_min + (idx % nx) * w.resolution, w.y_min + (idx // nx) * w.resolution])

    def at(self, x: float, y: float) -> float:
        w = self.world
        ny, nx = self.values.shape
        fi = min(max((x - w.x_min) / w.resolution, 0.0), nx - 1.000001)
        fj = min(max((y - w.y_min) / w.resolution, 0.0), ny - 1.000001)
        i, j = int(fi), int(fj)
        a, b = fi - i, fj - j
        v = self.values
        return float(
            (1 - a) * (1 - b) * v[j, i]
            + a * (1 - b) * v[j, i + 1]
            + (1 - a) * b * v[j + 1, i]
            + a * b * v[j + 1, i + 1]
        )


def cost_to_go(
    world: World,
    length_cost: float = 0.1,
    goal: tuple[float, float] | None = None,
    fill_slope: float = 1.0,
    rover: RoverParams = PIONEER_3AT,
    params: EcemParams = PAPER,
    clearance_m: float = 0.0,
    clearance_cost: float = 0.0,
) -> CostToGo:
    """Dijkstra from the goal over the reversed graph with edge cost
    E + length_cost * D + clearance_cost * D * w [u], w = max(0, 1 - c / clearance_m) averaged
    over the edge's two ends, c = the distance from a grid point to the nearest undrivable one
    (an obstacle grown by the rover's radius, or a too-steep cell) [m].

    ``length_cost`` [u/m] prices distance where ECEM prices none (level ground and descents cost
    0 in the literal model), so the field slopes towards the goal everywhere. The clearance term
    [u/m] (off by default) makes the field's valleys run down the middle of gaps between trees
    instead of grazing them.
    """
    from scipy import ndimage

    if clearance_m < 0 or clearance_cost < 0:
        raise ValueError("clearance_m and clearance_cost must be >= 0")
    graph = build_graph(world, rover, params)
    g = _node(world, goal or world.goal)
    cost = graph.energy + length_cost * graph.length
    if clearance_m > 0 and clearance_cost > 0 and not graph.free.all():  # else nothing to clear
        c = ndimage.distance_transform_edt(graph.free).ravel() * world.resolution
        w = np.clip(1.0 - c / clearance_m, 0.0, 1.0)
        cost = cost + clearance_cost * graph.length * 0.5 * (w[graph.src] + w[graph.dst])
    reverse = csr_matrix((cost, (graph.dst, graph.src)), shape=(graph.n_nodes, graph.n_nodes))
    dist, pred = dijkstra(reverse, directed=True, indices=g, return_predecessors=True)
    dist = dist.reshape(world.heights.shape)
    finite = np.isfinite(dist)
    if not finite.any():
        raise NoRouteError("the goal is not drivable")
    gap, (jj, ii) = ndimage.distance_transform_edt(~finite, return_indices=True)
    filled = np.where(finite, dist, dist[jj, ii] + fill_slope * gap * world.resolution)
    return CostToGo(world, filled, pred.astype(np.int32))  # a predecessor from the goal = the next node
