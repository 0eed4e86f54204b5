"""``econav demo``: bus, simulated rover and controller with the shipped policy, start to goal."""

from __future__ import annotations

import argparse

HELP = "drive the simulated rover from start to goal with the shipped policy over CAN; writes a run folder"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--world", default="desert", choices=("desert", "forest", "rocky"))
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

    if not args.max_seconds > 0:
        raise CommandError(f"--max-seconds must be > 0, got {args.max_seconds}")
    scn = Scenario(name=f"demo-{args.world}", world=args.world, policy=args.policy, realtime=args.realtime,
                   max_seconds=args.max_seconds)  # fmt: skip
    if not scn.policy_path.exists():
        raise CommandError(f"no policy {scn.policy_path} (train and export one, or pass --policy)")
    out = Path(args.out or f"runs/demo-{args.world}-{time.strftime('%Y%m%d-%H%M%S')}")
    from econav.errors import PolicyError

    try:
        summary = run_scenario(scn, out)
    except PolicyError as e:
        raise CommandError(f"refusing to drive: {e}") from e
    print_summary(summary, out)
    return 0 if summary["outcome"] == "goal" else 1
