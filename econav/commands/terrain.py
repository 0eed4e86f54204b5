"""``econav terrain``: describe a world and draw its height map."""

from __future__ import annotations

import argparse
import json
from collections.abc import Iterator
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from econav.firmware_sim.world import World

HELP = "describe a world (slopes, obstacles) and draw its height map with start and goal"


class WorldKinds:
    """The ``--world`` choices: :data:`econav.firmware_sim.worldgen.KINDS`, imported only when
    argparse checks a value or prints a command's help, so that building the parser stays
    standard-library only (:mod:`econav.cli`) and ``econav --help`` loads no numpy or scipy.
    Give the argument a ``metavar``: without one argparse lists the choices as it adds it."""

    @staticmethod
    def _kinds() -> tuple[str, ...]:
        from econav.firmware_sim.worldgen import KINDS

        return KINDS

    def __contains__(self, kind: object) -> bool:
        return kind in self._kinds()

    def __iter__(self) -> Iterator[str]:
        return iter(self._kinds())


WORLD_KINDS = WorldKinds()
"""Every world kind, for ``choices=``."""


def add_world_choice(
    p: argparse.ArgumentParser, *, required: bool = False, default: str | None = None, note: str = ""
) -> None:
    """--world KIND among every world kind; ``note`` ends its help."""
    shown = f" (default: {default})" if default is not None else ""
    p.add_argument(
        "--world",
        required=required,
        default=default,
        choices=WORLD_KINDS,
        metavar="KIND",
        help=f"%(choices)s{shown}{note}",
    )


def add_world_arguments(p: argparse.ArgumentParser) -> None:
    """--world and --seed, shared by the commands that build a world."""
    add_world_choice(p, required=True)
    p.add_argument("--seed", type=int, default=None, help="world seed (default: the kind's default world)")


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_world_arguments(p)
    p.add_argument("--png", metavar="FILE", help="write the height map with obstacles, start and goal here")
    p.add_argument("--json", action="store_true", help="print machine-readable JSON")


def png_path(text: str | None) -> str | None:
    """Validate a --png argument: it must end in .png."""
    from econav.errors import CommandError

    if text is not None and not text.lower().endswith(".png"):
        raise CommandError(f"--png {text}: the file name must end in .png")
    return text


def load_world(args: argparse.Namespace) -> World:
    from econav.errors import CommandError
    from econav.firmware_sim.worldgen import make_world
    from econav.tomlfile import check_seed

    check_seed(args.seed, "--seed", error=CommandError)
    try:
        return make_world(args.world, args.seed)
    except ValueError as e:
        raise CommandError(str(e)) from e


def run(args: argparse.Namespace) -> int:
    from econav.firmware_sim.plot import draw_world
    from econav.firmware_sim.rover import PIONEER_3AT

    png_path(args.png)
    world = load_world(args)
    stats = world.stats(PIONEER_3AT.max_grade)
    report = {"world": world.kind, "seed": world.seed, "start": world.start, "goal": world.goal, **stats}
    if args.png:
        report["png"] = str(draw_world(world, args.png))
    if args.json:
        print(json.dumps(report, indent=2, allow_nan=False))
        return 0
    print(f"world {world.kind} seed {world.seed}: {world.size[0]:.0f} m x {world.size[1]:.0f} m")
    print(f"  start {world.start}  goal {world.goal}  ({stats['start_goal_m']:.2f} m apart)")
    print(f"  height range {stats['height_range_m']:.2f} m")
    print(
        f"  grade mean {stats['grade_mean']:.3f}  p95 {stats['grade_p95']:.3f}  "
        f"max {stats['grade_max']:.3f}  "
        f"over {PIONEER_3AT.max_grade:.0%}: {stats['frac_over_max_grade']:.1%} of the ground"
    )
    print(
        f"  obstacles {int(stats['obstacles'])} ({stats['obstacles_per_100m2']:.1f} per 100 m2, "
        f"{stats['obstacle_cover']:.1%} of the ground)"
    )
    if args.png:
        print(f"  wrote {report['png']}")
    return 0
