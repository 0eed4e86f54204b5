"""Start/goal pairs with their battery-optimal routes, for training and judging goal-conditioned
policies on generated worlds.

A pair's start and goal are drivable grid points of the world's planner map
(:func:`econav.firmware_sim.maps.terrain_map`) in one connected region, at least MIN_PAIR_DIST_M
apart and EDGE_MARGIN_M inside the world; the start heading is uniform; the route is the
battery planner's (:class:`econav.controller.planner.BatteryPlanner`) from the start in that
heading. Pairs are drawn from a generator seeded by (kind, world seed, pair index), so a bank
repeats, and planned once: :func:`bank` caches each world's pairs as ``.npz`` in a folder.

Worlds for training and for judging never share a seed (:data:`TRAIN_SEEDS`,
:data:`HELD_OUT_SEEDS`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Final

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from econav.controller.battery_model import BatteryModel
from econav.controller.battery_model import load as load_model
from econav.controller.planner import BatteryPlanner
from econav.errors import NoRouteError
from econav.firmware_sim.maps import terrain_map
from econav.firmware_sim.worldgen import KINDS, make_world

MIN_PAIR_DIST_M: Final = 10.0
"""Least planar distance between a pair's start and goal [m]."""
EDGE_MARGIN_M: Final = 1.0
"""Least distance of a start or goal from the world's edge [m]."""
TRAIN_SEEDS: Final[dict[str, range]] = {kind: range(1000, 1020) for kind in KINDS}
"""World seeds per kind that goal-conditioned policies train on."""
HELD_OUT_SEEDS: Final[range] = range(5000, 5010)
"""World seeds per kind that goal-conditioned policies are judged on (never trained on)."""
BANK_VERSION: Final = 6
"""Part of a cached bank's file name: bump it when pairs would be drawn or planned differently."""
MAX_DRAWS: Final = 50
"""Draws per pair before a world is declared to have no such pair."""


@dataclass(frozen=True)
class GoalPair:
    """One start and goal on one world, with its planned route."""

    kind: str
    seed: int
    start: tuple[float, float]
    """[m]"""
    start_yaw: float
    """[rad]"""
    goal: tuple[float, float]
    """[m]"""
    route: NDArray[np.float64]
    """(N, 2) the planned route's points from start to goal [m]."""
    energy_j: float
    """The planner's predicted battery energy of the route [J]."""


def draw_pairs(
    kind: str, seed: int, n: int, model: BatteryModel | None = None, planner: BatteryPlanner | None = None
) -> list[GoalPair]:
    """``n`` pairs on world (kind, seed), pair i drawn from a generator seeded (kind, seed, i).

    Raises:
        NoRouteError: no pair found in MAX_DRAWS draws (a world with no two drivable points
            MIN_PAIR_DIST_M apart that a route joins).
    """
    world = make_world(kind, seed)
    if planner is None:
        planner = BatteryPlanner(terrain_map(world), model or load_model())
    tm = planner.map
    labels, _ = ndimage.label(tm.drivable)
    ny, nx = tm.shape
    xs = tm.x_min + np.arange(nx) * tm.resolution
    ys = tm.y_min + np.arange(ny) * tm.resolution
    x0, x1, y0, y1 = world.bounds
    inside = np.zeros_like(tm.drivable)
    inside[np.ix_((ys >= y0 + EDGE_MARGIN_M) & (ys <= y1 - EDGE_MARGIN_M),
                  (xs >= x0 + EDGE_MARGIN_M) & (xs <= x1 - EDGE_MARGIN_M))] = True  # fmt: skip
    jj, ii = np.nonzero((labels > 0) & inside)
    pairs = []
    for i in range(n):
        rng = np.random.default_rng([seed, KINDS.index(kind), i, 7919])
        for _ in range(MAX_DRAWS):
            a, b = rng.integers(len(jj), size=2)
            if labels[jj[a], ii[a]] != labels[jj[b], ii[b]]:
                continue
            start = (float(xs[ii[a]]), float(ys[jj[a]]))
            goal = (float(xs[ii[b]]), float(ys[jj[b]]))
            if math.dist(start, goal) < MIN_PAIR_DIST_M:
                continue
            yaw = float(rng.uniform(-math.pi, math.pi))
            try:
                route = planner.plan(start, goal, yaw)
            except NoRouteError:
                continue  # joined on the grid, but only over a step steeper than the planner allows
            pairs.append(GoalPair(kind, seed, start, yaw, goal, route.points[:, :2].copy(), route.energy_j))
            break
        else:
            raise NoRouteError(f"{kind} world {seed}: no start/goal pair found in {MAX_DRAWS} draws")
    return pairs


def _path(cache: Path, kind: str, seed: int, n: int) -> Path:
    return cache / f"{kind}-{seed}-n{n}-v{BANK_VERSION}.npz"


def save_pairs(path: Path, pairs: Sequence[GoalPair]) -> None:
    """Write one world's pairs (written to a temporary name, then renamed)."""
    lengths = [len(p.route) for p in pairs]
    tmp = path.with_suffix(".tmp.npz")
    np.savez(
        tmp,
        kind=np.array(pairs[0].kind),
        seed=np.array(pairs[0].seed),
        starts=np.array([p.start for p in pairs]),
        yaws=np.array([p.start_yaw for p in pairs]),
        goals=np.array([p.goal for p in pairs]),
        energy=np.array([p.energy_j for p in pairs]),
        offsets=np.concatenate([[0], np.cumsum(lengths)]),
        routes=np.concatenate([p.route for p in pairs]),
    )
    tmp.replace(path)


def load_pairs(path: Path) -> list[GoalPair]:
    """One world's pairs as :func:`save_pairs` wrote them."""
    with np.load(path) as z:
        kind, seed, off = str(z["kind"]), int(z["seed"]), z["offsets"]
        return [
            GoalPair(
                kind,
                seed,
                (float(s[0]), float(s[1])),
                float(yaw),
                (float(g[0]), float(g[1])),
                z["routes"][off[i] : off[i + 1]],
                float(e),
            )
            for i, (s, yaw, g, e) in enumerate(
                zip(z["starts"], z["yaws"], z["goals"], z["energy"], strict=True)
            )
        ]


def _world_bank(args: tuple[str, int, int, str]) -> str:
    kind, seed, n, cache = args
    path = _path(Path(cache), kind, seed, n)
    if not path.exists():
        save_pairs(path, draw_pairs(kind, seed, n))
    return str(path)


def bank(
    worlds: Sequence[tuple[str, int]], n: int, cache: str | Path, jobs: int = 1
) -> dict[tuple[str, int], list[GoalPair]]:
    """``n`` pairs on each (kind, seed) of ``worlds``, planned with ``jobs`` processes where the
    cache folder lacks them."""
    folder = Path(cache)
    folder.mkdir(parents=True, exist_ok=True)
    todo = [(k, s, n, str(folder)) for k, s in worlds if not _path(folder, k, s, n).exists()]
    if todo:
        if jobs > 1 and len(todo) > 1:
            with ProcessPoolExecutor(max_workers=jobs) as pool:
                list(pool.map(_world_bank, todo))
        else:
            for t in todo:
                _world_bank(t)
    return {(k, s): load_pairs(_path(folder, k, s, n)) for k, s in worlds}


def train_worlds(kinds: Sequence[str] = KINDS, per_kind: int | None = None) -> list[tuple[str, int]]:
    """(kind, seed) of the training pool: the first ``per_kind`` TRAIN_SEEDS of each kind."""
    return [(k, s) for k in kinds for s in list(TRAIN_SEEDS[k])[:per_kind]]
