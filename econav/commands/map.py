"""``econav map``: write the terrain map file of a generated world, or check one."""

from __future__ import annotations

import argparse

from econav.commands.terrain import add_world_choice

HELP = "write the terrain map file (.npz: heights, obstacles, origin, resolution) of a world, or check one"


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_world_choice(p, note="; with --out, the world to write")
    p.add_argument("--seed", type=int, default=None, help="world seed (default: the kind's default world)")
    p.add_argument("--out", metavar="FILE", help="write the map here (.npz)")
    p.add_argument(
        "--check", metavar="FILE", help="load a map file and describe it (refused with the reason if bad)"
    )


def run(args: argparse.Namespace) -> int:
    from econav.controller.map_file import load_map, save_map
    from econav.errors import CommandError

    if (args.out is None) == (args.check is None):
        raise CommandError("give --world W --out FILE to write a map, or --check FILE to read one")
    if args.out is not None:
        from econav.commands.terrain import load_world
        from econav.firmware_sim.maps import survey

        if args.world is None:
            raise CommandError("--out needs --world (and optionally --seed)")
        if not args.out.endswith(".npz"):
            raise CommandError(f"--out {args.out}: the file name must end in .npz")
        world = load_world(args)
        save_map(args.out, survey(world))
        path = args.out
    else:
        path = args.check
    m = load_map(path)
    ny, nx = m.heights.shape
    x0, x1, y0, y1 = m.bounds
    print(
        f"{path}: {nx} x {ny} points at {m.resolution:g} m, x {x0:g}..{x1:g} m, y {y0:g}..{y1:g} m, "
        f"heights {m.heights.min():.2f}..{m.heights.max():.2f} m, {int(m.obstacles.sum())} obstacle points, "
        f"rolling resistance {m.rolling_resistance:g}"
    )
    return 0
