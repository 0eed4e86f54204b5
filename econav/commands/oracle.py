"""``econav oracle``: the reference routes of a world: battery-optimal (default) or minimum-ECEM,
with the shortest route beside it."""

from __future__ import annotations

import argparse
import json

from econav.commands.terrain import add_world_arguments, load_world, png_path

HELP = (
    "the battery-optimal (lattice over position and heading, fitted battery model) or minimum-ECEM"
    " route and the shortest drivable route from start to goal"
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_world_arguments(p)
    p.add_argument(
        "--objective",
        choices=("battery", "ecem"),
        default="battery",
        help="what the optimal route minimises: the fitted battery energy (default) or the paper's ECEM",
    )
    p.add_argument(
        "--model",
        metavar="FILE",
        help="battery model JSON (default: the shipped fit, controller/battery_model.json)",
    )
    p.add_argument("--png", metavar="FILE", help="draw both routes over the terrain here")
    p.add_argument("--json", action="store_true", help="print machine-readable JSON")
    p.add_argument(
        "--csv",
        metavar="PREFIX",
        help="write PREFIX_<route>.csv (x,y,z) for each route (battery or min_energy, and shortest)",
    )


def run(args: argparse.Namespace) -> int:
    import time

    import numpy as np

    from econav.controller.battery_model import load
    from econav.controller.energy import path_energy
    from econav.controller.planner import BatteryPlanner
    from econav.firmware_sim.maps import terrain_map
    from econav.firmware_sim.plot import Overlay, draw_world
    from econav.training.oracle import plan

    png_path(args.png)
    model = load(args.model)
    world = load_world(args)
    result = plan(world)
    points = {"min_energy": result.min_energy.points, "shortest": result.shortest.points}
    t0 = t1 = t2 = time.perf_counter()
    if args.objective == "battery":
        planner = BatteryPlanner(terrain_map(world), model)
        t1 = time.perf_counter()
        points["battery"] = planner.plan(world.start, world.goal, world.start_yaw).points
        t2 = time.perf_counter()
    crr = world.rolling_resistance
    names = ["battery" if args.objective == "battery" else "min_energy", "shortest"]
    report: dict[str, object] = {
        "world": world.kind,
        "seed": world.seed,
        "start": world.start,
        "goal": world.goal,
        "objective": args.objective,
        "rolling_resistance": crr,
    }
    for name in names:
        pts = points[name]
        seg = np.diff(pts, axis=0)
        report[name] = {
            "battery_j": model.route_energy(pts, crr, world.start_yaw),
            "energy_u": path_energy(pts),
            "length_m": float(np.linalg.norm(seg, axis=1).sum()),
            "planar_length_m": float(np.hypot(seg[:, 0], seg[:, 1]).sum()),
        }
    if args.objective == "battery":
        report["planning_s"] = {"lattice": t1 - t0, "search": t2 - t1}
    if args.csv:
        for name in names:
            path = f"{args.csv}_{name}.csv"
            np.savetxt(path, points[name], delimiter=",", header="x,y,z", comments="", fmt="%.4f")
    if args.png:
        first = report[names[0]]
        assert isinstance(first, dict)
        overlays = [
            Overlay(points[names[0]], f"{names[0]} {first['battery_j']:.0f} J", "white"),
            Overlay(points["shortest"], "shortest", "magenta", "--"),
        ]
        report["png"] = str(
            draw_world(world, args.png, overlays, f"{world.kind} (seed {world.seed}): oracle")
        )
    if args.json:
        print(json.dumps(report, indent=2, allow_nan=False))
        return 0
    print(f"world {world.kind} seed {world.seed}: start {world.start} -> goal {world.goal}")
    for name in names:
        r = report[name]
        assert isinstance(r, dict)
        print(
            f"  {name:<10}  battery {r['battery_j']:7.0f} J (fitted model)   ECEM {r['energy_u']:8.3f} u"
            f"   length {r['length_m']:6.2f} m"
        )
    if args.objective == "battery":
        print(f"  planned in {t1 - t0:.2f} s (lattice) + {t2 - t1:.2f} s (search)")
    if args.png:
        print(f"  wrote {report['png']}")
    return 0
