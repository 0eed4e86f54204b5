"""``econav demo``: bus, simulated rover and controller with the shipped policy, start to goal."""

from __future__ import annotations

import argparse

HELP = "drive the simulated rover from start to goal with the shipped policy over CAN; writes a run folder"


def add_arguments(p: argparse.ArgumentParser) -> None:
    from econav.commands.terrain import add_world_choice

    add_world_choice(p, default="desert")
    p.add_argument("--policy", metavar="FILE.onnx", help="default: policies/<world>.onnx")
    p.add_argument("--out", metavar="DIR", help="run folder (default: runs/demo-<world>-<time>)")
    p.add_argument("--realtime", action="store_true", help="pace the sim at 50 Hz instead of lockstep")
    p.add_argument("--max-seconds", type=float, default=120.0, help="wall-time limit of the drive")


def run(args: argparse.Namespace) -> int:
    import time
    from pathlib import Path

    from econav.commands.sil import print_summary
    from econav.errors import CommandError
    from econav.sil import Scenario, run_scenario
    from econav.tomlfile import check_range

    check_range(args.max_seconds, "--max-seconds", 0, lo_open=True, error=CommandError)
    if args.policy is not None and not args.policy.strip():
        raise CommandError("--policy: must be an ONNX policy file, got ''")
    scn = Scenario(name=f"demo-{args.world}", world=args.world, policy=args.policy, realtime=args.realtime,
                   max_seconds=args.max_seconds)  # fmt: skip
    if not scn.policy_path.is_file():
        raise CommandError(f"no policy {scn.policy_path} (train and export one, or pass --policy)")
    out = Path(args.out or f"runs/demo-{args.world}-{time.strftime('%Y%m%d-%H%M%S')}")
    from econav.errors import PolicyError

    try:
        summary = run_scenario(scn, out)
    except PolicyError as e:
        raise CommandError(f"refusing to drive: {e}") from e
    print_summary(summary, out)
    return 0 if summary["outcome"] == "goal" and summary["passed"] else 1
