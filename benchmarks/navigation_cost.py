"""What the navigator adds to a decision of the 50 Hz loop: route progress and the replan
checks (``Navigator.update``), the recovery and the collision guard (``Navigator.drive``).

    python benchmarks/navigation_cost.py [--worlds desert forest rocky] [--seed 5002] [--laps 3]

Per world (seed ``--seed``, its map file as ``econav map`` writes it): the navigator plans the
route between the world's default start and goal inline (not timed), then a rover walks it at
cruise speed, one decision (0.1 s) a step with the heading along the route, ``--laps`` times
(each from a fresh plan);
every decision calls ``update`` with the pose and open range readings (2 m), then ``drive``
with a forward action. Timed with time.perf_counter_ns, the garbage collector off; prints p50 /
p99 / max [us] of each call over the walk and how often the guard replaced the action (at sharp
turns beside obstacles the straight strip ahead clips them).
"""

from __future__ import annotations

import argparse
import gc
import math
import time

import numpy as np

from econav.controller.battery_model import load
from econav.controller.map_file import PLANNING_CLEARANCE_M
from econav.controller.navigator import InlinePlanner, Navigator, NavState
from econav.firmware_sim.maps import survey
from econav.firmware_sim.worldgen import make_world
from econav.protocol.timing import DECISION_HZ
from econav.protocol.vehicle import VEHICLE

CRUISE_M_S = 0.6
"""Walking speed along the route [m/s] (the rover's cruise speed)."""


def walk(points: np.ndarray, step_m: float) -> list[tuple[float, float, float]]:
    """Poses every ``step_m`` along the polyline ``points``, heading along it."""
    seg = np.diff(points, axis=0)
    length = np.hypot(seg[:, 0], seg[:, 1])
    keep = length > 1e-9
    seg, length, starts = seg[keep], length[keep], points[:-1][keep]
    cum = np.concatenate([[0.0], np.cumsum(length)])
    poses = []
    for s in np.arange(0.0, cum[-1], step_m):
        i = min(int(np.searchsorted(cum, s, side="right")) - 1, len(seg) - 1)
        f = (s - cum[i]) / length[i]
        x, y = starts[i] + f * seg[i]
        poses.append((float(x), float(y), math.atan2(seg[i, 1], seg[i, 0])))
    return poses


def pct(ns: list[int]) -> str:
    us = np.asarray(ns) / 1e3
    return f"{np.percentile(us, 50):7.1f} {np.percentile(us, 99):7.1f} {us.max():8.1f}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--worlds", nargs="+", default=["desert", "forest", "rocky"])
    ap.add_argument("--seed", type=int, default=5002)
    ap.add_argument("--laps", type=int, default=3)
    args = ap.parse_args()
    model = load()
    radius = VEHICLE.footprint_radius + PLANNING_CLEARANCE_M
    print(f"{'world':<7} {'decisions':>9}   update p50/p99/max [us]    drive p50/p99/max [us]   guarded")
    for kind in args.worlds:
        world = make_world(kind, args.seed)
        m = survey(world)
        nav = Navigator(m, InlinePlanner(m, model, radius, VEHICLE.max_grade), radius, VEHICLE.max_grade)
        sx, sy = float(world.start[0]), float(world.start[1])
        updates: list[int] = []
        drives: list[int] = []
        for _ in range(args.laps):  # each lap from a fresh plan, not timed
            if nav.set_goal((float(world.goal[0]), float(world.goal[1]))) is not None:
                break
            nav.update(sx, sy, world.start_yaw)  # submits
            nav.update(sx, sy, world.start_yaw)  # takes the route
            if nav.state is not NavState.FOLLOWING or nav.route is None:
                break
            poses = walk(nav.route.points[:, :2], CRUISE_M_S / DECISION_HZ)
            gc.collect()
            gc.disable()
            try:
                for x, y, h in poses:
                    t0 = time.perf_counter_ns()
                    nav.update(x, y, h, (2.0, 2.0))
                    t1 = time.perf_counter_ns()
                    nav.drive(0, x, y, h, 0, (2.0, 2.0))
                    t2 = time.perf_counter_ns()
                    updates.append(t1 - t0)
                    drives.append(t2 - t1)
            finally:
                gc.enable()
        if not updates:
            print(f"{kind:<7} no route: {nav.refusal}")
            continue
        print(f"{kind:<7} {len(updates):>9}   {pct(updates)}   {pct(drives)}   {nav.guard.replaced:>7}")


if __name__ == "__main__":
    main()
