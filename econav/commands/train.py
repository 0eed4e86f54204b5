"""``econav train``: train one value-based agent on one world."""

from __future__ import annotations

import argparse
from typing import Any

HELP = "train DQN / Double DQN / the dueling variants (AD-Dueling DQN) on a world; resumable"


def add_arguments(p: argparse.ArgumentParser) -> None:
    from econav.commands.terrain import add_world_choice

    p.add_argument(
        "--algo", default="ad-dueling", help="dqn, ddqn, dueling, attn-dueling, per-dueling, ad-dueling"
    )
    add_world_choice(p, default="desert")
    p.add_argument("--steps", type=int, help="environment steps (default: the config's, 150000)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--out", required=True, metavar="DIR", help="run folder: checkpoint, metrics.csv, summary.json"
    )
    p.add_argument("--config", metavar="FILE.toml", help="hyperparameters (DQNConfig fields); flags override")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


FLAGS = {"algo": "--algo", "world": "--world", "seed": "--seed", "total_steps": "--steps"}
"""DQNConfig field -> the flag that sets it."""


def run(args: argparse.Namespace) -> int:
    import json

    from econav.errors import CommandError
    from econav.tomlfile import from_table, read_toml
    from econav.training.agent import DQNConfig
    from econav.training.dqn import train

    flags: dict[str, Any] = {"algo": args.algo, "world": args.world, "seed": args.seed}
    if args.steps is not None:
        flags["total_steps"] = args.steps
    try:
        DQNConfig(**flags)  # the flags alone, so that a refusal names the flag; then the file
    except ValueError as e:
        field, _, problem = str(e).partition(":")
        raise CommandError(f"{FLAGS.get(field, field)}:{problem}") from None
    values: dict[str, Any] = {}
    if args.config:
        values = read_toml(args.config, label="--config")
        # the file's own values (those the flags override included) with the flags' algorithm
        from_table(DQNConfig, {**values, "algo": args.algo}, f"--config {args.config}")
    cfg = from_table(DQNConfig, {**values, **flags}, f"--config {args.config}" if args.config else "train")
    summary = train(cfg, args.out, progress=not args.no_progress)
    print(json.dumps({k: v for k, v in summary.items() if k != "config"}, indent=2, allow_nan=False))
    return 0
