"""``econav demo``: bus, simulated rover and controller with the shipped policy, start to goal."""

from __future__ import annotations

import argparse
from typing import Any

HELP = (
    "drive the simulated rover from start to goal with the shipped policy over CAN (with --goal: the "
    "goal-conditioned policy to any goal on any world seed); writes a run folder"
)


DRIVE_BUS_TITLE = (
    "CAN bus (default: the drive's own loopback hub; naming a bus, e.g. --can-interface socketcan "
    "--can-channel vcan0, starts no hub and logs that bus to can.log)"
)
"""The help title of the CAN options of a command that starts a drive (demo, sil)."""


def add_arguments(p: argparse.ArgumentParser) -> None:
    from econav.commands.canbus import add_can_arguments
    from econav.commands.realtime import add_realtime_arguments
    from econav.commands.terrain import add_world_choice

    add_world_choice(p, default="desert")
    p.add_argument(
        "--policy",
        metavar="FILE.onnx",
        help="default: policies/goal.onnx with --goal, else policies/<world>.onnx",
    )
    p.add_argument("--world-seed", type=int, help="world seed (default: the kind's default world)")
    p.add_argument(
        "--goal",
        nargs=2,
        type=float,
        metavar=("X", "Y"),
        help="drive here [m] with a goal-conditioned policy on the battery-optimal route it plans",
    )
    p.add_argument(
        "--start", nargs=2, type=float, metavar=("X", "Y"), help="start here [m] (default: the world's)"
    )
    p.add_argument("--out", metavar="DIR", help="run folder (default: runs/demo-<world>-<time>)")
    p.add_argument("--realtime", action="store_true", help="pace the sim at 50 Hz instead of lockstep")
    p.add_argument("--max-seconds", type=float, default=120.0, help="wall-time limit of the drive")
    p.add_argument(
        "--start-timeout",
        type=float,
        default=30.0,
        metavar="S",
        help="how long each process may take to join the bus [s] (raise it on a slow or emulated machine)",
    )
    add_realtime_arguments(p)
    add_can_arguments(p, DRIVE_BUS_TITLE)


def run(args: argparse.Namespace) -> int:
    import math
    import time
    from pathlib import Path

    from econav.commands.sil import print_summary
    from econav.errors import CommandError
    from econav.sil import Scenario, run_scenario
    from econav.tomlfile import check_range, check_seed

    check_range(args.max_seconds, "--max-seconds", 0, lo_open=True, error=CommandError)
    check_range(args.start_timeout, "--start-timeout", 0, lo_open=True, error=CommandError)
    bus = drive_bus(args)
    from econav.commands.realtime import realtime_request

    rt = realtime_request(args, probe=True)
    if args.policy is not None and not args.policy.strip():
        raise CommandError("--policy: must be an ONNX policy file, got ''")
    check_seed(args.world_seed, "--world-seed", error=CommandError)
    for flag, xy in (("--goal", args.goal), ("--start", args.start)):
        if xy is not None and not all(math.isfinite(v) for v in xy):
            raise CommandError(f"{flag} must be finite, got {xy}")
    if args.goal is not None or args.start is not None:
        from econav.commands.sim import check_placement
        from econav.firmware_sim.worldgen import make_world

        world = make_world(args.world, args.world_seed)
        for flag, xy in (("--goal", args.goal), ("--start", args.start)):
            check_placement(world, flag, xy)  # the sim's own rule, checked before anything starts
    if args.start is not None and args.goal is None:
        raise CommandError("--start needs --goal (a fixed-goal policy starts where it was trained)")
    try:
        scn = Scenario(
            name=f"demo-{args.world}", world=args.world, world_seed=args.world_seed, policy=args.policy,
            realtime=args.realtime, max_seconds=args.max_seconds, rt_priority=rt.priority, cpu=rt.cpu,
            start_timeout_s=args.start_timeout,
            goal=None if args.goal is None else (args.goal[0], args.goal[1]),
            start=None if args.start is None else (args.start[0], args.start[1]),
        )  # fmt: skip
        policy = scn.policy_path
    except FileNotFoundError as e:
        raise CommandError(f"{e} (train and export one, or pass --policy)") from None
    if not policy.is_file():
        raise CommandError(f"no policy {policy} (train and export one, or pass --policy)")
    out = Path(args.out or f"runs/demo-{args.world}-{time.strftime('%Y%m%d-%H%M%S')}")
    from econav.errors import PolicyError, ScenarioError

    try:
        summary = run_scenario(scn, out, bus=bus)
    except ScenarioError as e:
        raise CommandError(str(e)) from e
    except RuntimeError as e:  # a process of the run exited at once (its own message says why)
        raise CommandError(f"{e} (see {out})") from e
    except PolicyError as e:
        raise CommandError(f"refusing to drive: {e}") from e
    print_summary(summary, out)
    return 0 if summary["outcome"] == "goal" and summary["passed"] else 1


def drive_bus(args: argparse.Namespace) -> dict[str, Any] | None:
    """The bus a drive's CAN flags name (None: none given, the drive starts its own hub); the
    CommandError of a malformed flag."""
    from econav.commands.canbus import explicit_bus_config
    from econav.errors import CommandError

    try:
        return explicit_bus_config(args)
    except ValueError as e:
        raise CommandError(str(e)) from e
