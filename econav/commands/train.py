"""``econav train``: train one value-based agent on one world."""

from __future__ import annotations

import argparse

HELP = "train DQN / Double DQN / the dueling variants (AD-Dueling DQN) on a world; resumable"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--algo", default="ad-dueling", help="dqn, ddqn, dueling, attn-dueling, per-dueling, ad-dueling"
    )
    p.add_argument("--world", default="desert", choices=("desert", "forest", "rocky"))
    p.add_argument("--steps", type=int, help="environment steps (default: the config's, 150000)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--out", required=True, metavar="DIR", help="run folder: checkpoint, metrics.csv, summary.json"
    )
    p.add_argument("--config", metavar="FILE.toml", help="hyperparameters (DQNConfig fields); flags override")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    import json
    import tomllib

    from econav.cli import CommandError
    from econav.training.dqn import CheckpointError, DQNConfig, train

    values: dict[str, object] = {}
    if args.config:
        try:
            with open(args.config, "rb") as f:
                values = tomllib.load(f)
        except (OSError, tomllib.TOMLDecodeError) as e:
            raise CommandError(f"--config {args.config}: {e}") from e
    values.update({"algo": args.algo, "world": args.world, "seed": args.seed})
    if args.steps is not None:
        values["total_steps"] = args.steps
    try:
        cfg = DQNConfig(**values)  # type: ignore[arg-type]
    except TypeError as e:
        raise CommandError(f"bad config field: {e}") from e
    except ValueError as e:
        raise CommandError(str(e)) from e
    try:
        summary = train(cfg, args.out, progress=not args.no_progress)
    except CheckpointError as e:
        raise CommandError(str(e)) from e
    print(json.dumps({k: v for k, v in summary.items() if k != "config"}, indent=2))
    return 0
