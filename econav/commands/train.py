"""``econav train``: train one value-based agent on one world."""

from __future__ import annotations

import argparse
from typing import Any

HELP = (
    "train DQN / Double DQN / the dueling variants (AD-Dueling DQN) on a world (resumable), or with "
    "--goal a goal-conditioned policy on a pool of worlds"
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    from econav.commands.terrain import add_world_choice

    p.add_argument(
        "--algo", default="ad-dueling", help="dqn, ddqn, dueling, attn-dueling, per-dueling, ad-dueling"
    )
    add_world_choice(p, note=" (default: desert; not with --goal)")
    p.add_argument("--steps", type=int, help="environment steps (default: the config's, 150000)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--out", required=True, metavar="DIR", help="run folder: checkpoint, metrics.csv, summary.json"
    )
    p.add_argument("--config", metavar="FILE.toml", help="hyperparameters (DQNConfig fields); flags override")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument(
        "--goal",
        action="store_true",
        help="train a goal-conditioned policy on random start/goal pairs of a pool of worlds of every "
        "kind (--config: GoalTrainConfig fields, the agent's in [agent]; see configs/goal.toml)",
    )


FLAGS = {"algo": "--algo", "world": "--world", "seed": "--seed", "total_steps": "--steps"}
"""DQNConfig field -> the flag that sets it."""


def run(args: argparse.Namespace) -> int:
    import json

    from econav.errors import CommandError
    from econav.tomlfile import from_table, read_toml
    from econav.training.agent import DQNConfig
    from econav.training.dqn import train

    if args.goal:
        return _train_goal(args)
    flags: dict[str, Any] = {"algo": args.algo, "world": args.world or "desert", "seed": args.seed}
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


def _train_goal(args: argparse.Namespace) -> int:
    import json

    from econav.errors import CommandError
    from econav.tomlfile import from_table, read_toml
    from econav.training.goal_dqn import GoalTrainConfig, train_goal

    if args.world is not None:
        raise CommandError("--world: a goal-conditioned policy trains on every kind (set kinds in --config)")
    values: dict[str, Any] = read_toml(args.config, label="--config") if args.config else {}
    agent = dict(values.get("agent", {}))
    agent.update({"algo": args.algo, "seed": args.seed})
    if args.steps is not None:
        agent["total_steps"] = args.steps
    where = f"--config {args.config}" if args.config else "train --goal"
    cfg = from_table(GoalTrainConfig, {**values, "agent": agent}, where)
    summary = train_goal(cfg, args.out, progress=not args.no_progress)
    print(json.dumps(summary, indent=2, allow_nan=False))
    return 0
