"""``econav oracle``: the minimum-energy and the shortest route of a world."""

from __future__ import annotations

import argparse
import json

from econav.commands.terrain import add_world_arguments, load_world, png_path

HELP = "minimum-energy and shortest drivable routes (Dijkstra, ECEM edge costs) from start to goal"


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_world_arguments(p)
    p.add_argument("--png", metavar="FILE", help="draw both routes over the terrain here")
    p.add_argument("--json", action="store_true", help="print machine-readable JSON")
    p.add_argument(
        "--csv", metavar="PREFIX", help="write PREFIX_min_energy.csv and PREFIX_shortest.csv (x,y,z)"
    )


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from econav.firmware_sim.plot import Overlay, draw_world
    from econav.training.oracle import plan

    png_path(args.png)
    world = load_world(args)
    result = plan(world)
    routes = {"min_energy": result.min_energy, "shortest": result.shortest}
    report = {
        "world": world.kind,
        "seed": world.seed,
        "start": world.start,
        "goal": world.goal,
        **{
            name: {"energy_u": r.energy, "length_m": r.length, "planar_length_m": r.planar_length}
            for name, r in routes.items()
        },
    }
    if args.csv:
        for name, r in routes.items():
            path = f"{args.csv}_{name}.csv"
            np.savetxt(path, r.points, delimiter=",", header="x,y,z", comments="", fmt="%.4f")
    if args.png:
        overlays = [
            Overlay(result.min_energy.points, f"min energy {result.min_energy.energy:.2f} u", "white"),
            Overlay(result.shortest.points, f"shortest {result.shortest.energy:.2f} u", "magenta", "--"),
        ]
        report["png"] = str(
            draw_world(world, args.png, overlays, f"{world.kind} (seed {world.seed}): oracle")
        )
    if args.json:
        print(json.dumps(report, indent=2, allow_nan=False))
        return 0
    print(f"world {world.kind} seed {world.seed}: start {world.start} -> goal {world.goal}")
    for name, r in routes.items():
        print(f"  {name:<10}  energy {r.energy:8.3f} u   length {r.length:6.2f} m")
    if args.png:
        print(f"  wrote {report['png']}")
    return 0
