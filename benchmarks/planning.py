"""How long the battery planner takes: building the lattice of a map, and one search.

    python benchmarks/planning.py [--worlds desert forest rocky hills] [--repeats 5]

Per world (its default seed): the lattice build (econav.controller.planner.BatteryPlanner:
every move's and turn's cost from the shipped battery model, as a sparse matrix) and one
search from the default start to the default goal (Dijkstra, line-of-sight shortening), the
median of ``--repeats`` runs each. Target: planning (build + search) <= 0.5 s for a 20 x 20 m map
at 0.1 m on this machine.
"""

from __future__ import annotations

import argparse
import statistics
import time

from econav.controller.battery_model import load
from econav.controller.planner import BatteryPlanner
from econav.firmware_sim.maps import terrain_map
from econav.firmware_sim.worldgen import make_world


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--worlds", nargs="+", default=["desert", "forest", "rocky", "hills"])
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    model = load()
    head = ("world", "grid", "states", "edges", "build s", "search s", "total s")
    print("{:<7} {:>9} {:>9} {:>9} {:>8} {:>8} {:>8}".format(*head))
    for kind in args.worlds:
        world = make_world(kind)
        terrain = terrain_map(world)
        builds, searches = [], []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            planner = BatteryPlanner(terrain, model)
            t1 = time.perf_counter()
            planner.plan(world.start, world.goal, world.start_yaw)
            t2 = time.perf_counter()
            builds.append(t1 - t0)
            searches.append(t2 - t1)
        b, s = statistics.median(builds), statistics.median(searches)
        ny, nx = terrain.shape
        g = planner.graph
        print(f"{kind:<7} {nx:>4}x{ny:<4} {g.shape[0]:>9,} {g.nnz:>9,} {b:>8.3f} {s:>8.3f} {b + s:>8.3f}")


if __name__ == "__main__":
    main()
