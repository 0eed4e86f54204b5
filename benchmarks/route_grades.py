"""The ground under the reference routes: length, climb and the terrain's grade beneath them.

    python benchmarks/route_grades.py [--kind hills] [--seeds 0 1 ... 9] [--max-grade 0.2]
        [--max-cross-grade 0.15]

Per world: the battery planner's route (the shipped model; ``--max-grade`` the steepest move it
may make, ``--max-cross-grade`` the steepest ground across one), the oracle's minimum-ECEM and
shortest routes: planar length, total climb, and the terrain's grade (|grad z|, in any
direction, so across the route as well as along it) at the route's points, mean and 90th
percentile. Figures of the planned routes, not of drives.
"""

from __future__ import annotations

import argparse

import numpy as np

from econav.controller.battery_model import load
from econav.controller.planner import MAX_CROSS_GRADE, MAX_GRADE, BatteryPlanner
from econav.firmware_sim.maps import terrain_map
from econav.firmware_sim.worldgen import make_world
from econav.training.oracle import plan


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kind", default="hills")
    ap.add_argument("--seeds", nargs="+", type=int, default=list(range(10)))
    ap.add_argument("--max-grade", type=float, default=MAX_GRADE)
    ap.add_argument("--max-cross-grade", type=float, default=MAX_CROSS_GRADE)
    args = ap.parse_args()
    model = load()
    print(f"{'seed':>4} {'route':<9} {'length m':>8} {'climb m':>7} {'grade mean':>10} {'grade p90':>9}")
    for seed in args.seeds:
        world = make_world(args.kind, seed)
        grade = world.grade()
        oracle = plan(world)
        planner = BatteryPlanner(terrain_map(world), model, args.max_grade, args.max_cross_grade)
        routes = {
            "battery": planner.plan(world.start, world.goal, world.start_yaw).points,
            "min_ecem": oracle.min_energy.points,
            "shortest": oracle.shortest.points,
        }
        for name, p in routes.items():
            i = np.round((p[:, 0] - world.x_min) / world.resolution).astype(int)
            j = np.round((p[:, 1] - world.y_min) / world.resolution).astype(int)
            under = grade[j, i]
            length = float(np.hypot(*np.diff(p[:, :2], axis=0).T).sum())
            climb = float(np.clip(np.diff(p[:, 2]), 0.0, None).sum())
            print(f"{seed:>4} {name:<9} {length:>8.1f} {climb:>7.2f} {under.mean():>10.3f} "
                  f"{np.percentile(under, 90):>9.3f}")  # fmt: skip


if __name__ == "__main__":
    main()
