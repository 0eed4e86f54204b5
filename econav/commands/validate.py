"""``econav validate``: check a policy file (graph, metadata, and against its checkpoint)."""

from __future__ import annotations

import argparse
from pathlib import Path

HELP = "check an ONNX policy: graph, opset, metadata, and (with --checkpoint) outputs against torch"

MAX_STATES = 1_000_000
"""Most random states of the Q-value comparison (both networks' outputs are held in memory)."""
MAX_EPISODES = 10_000
"""Most closed-loop episodes."""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("policy", metavar="POLICY.onnx")
    p.add_argument("--checkpoint", metavar="CKPT", help="compare with the checkpoint it was exported from")
    p.add_argument(
        "--trusted-key",
        metavar="PUB.pem",
        help="require an Ed25519 signature by this public key (PEM); unsigned or wrongly signed files fail",
    )
    p.add_argument("--states", type=int, default=10_000, help="random states for the Q-value comparison")
    p.add_argument("--episodes", type=int, default=2, help="closed-loop episodes with both networks")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", action="store_true", help="print machine-readable JSON")


def run(args: argparse.Namespace) -> int:
    import json

    from econav.errors import CommandError
    from econav.export.validate import validate
    from econav.tomlfile import check_range, check_seed

    check_range(args.states, "--states", 1, MAX_STATES, error=CommandError)
    check_range(args.episodes, "--episodes", 0, MAX_EPISODES, error=CommandError)
    check_seed(args.seed, "--seed", error=CommandError)
    for flag, path in (("POLICY.onnx", args.policy), ("--checkpoint", args.checkpoint)):
        if path is not None and not Path(path).is_file():
            raise CommandError(f"{flag} {path}: {'a directory' if Path(path).is_dir() else 'no such file'}")
    report = validate(
        args.policy, args.checkpoint, args.states, args.episodes, args.seed, trusted_key=args.trusted_key
    )
    if args.json:
        print(json.dumps(report.to_dict(), indent=2, allow_nan=False))
    else:
        for c in report.checks:
            print(f"{'ok  ' if c.ok else 'FAIL'} {c.name:<12} {c.detail}")
        if report.latency_us:
            lat = report.latency_us
            print(
                f"     latency      batch 1, 1 thread: median {lat['median']:.1f} us, p99 {lat['p99']:.1f} us"
            )
        print("valid" if report.ok else "INVALID")
    return 0 if report.ok else 1
