"""``econav evaluate``: success, collisions and energy of a policy, against the oracle."""

from __future__ import annotations

import argparse

HELP = "evaluate a trained policy (checkpoint) on a world: success, collisions, energy vs the oracle"

MAX_EPISODES = 1_000_000
"""Most episodes one evaluation runs (a day of compute at ~0.1 s each)."""


def add_arguments(p: argparse.ArgumentParser) -> None:
    from econav.commands.terrain import add_world_choice

    p.add_argument(
        "--policy",
        required=True,
        metavar="FILE",
        help="a checkpoint.pt (econav train) or a policy .onnx (econav export)",
    )
    add_world_choice(p, note="; default: the world it was trained on")
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--seed", type=int, default=10_000, help="reset seed of the first episode")
    p.add_argument("--json", action="store_true", help="print machine-readable JSON")


def run(args: argparse.Namespace) -> int:
    import json

    from econav.errors import CommandError
    from econav.tomlfile import check_range, check_seed
    from econav.training.agent import greedy_action
    from econav.training.checkpoint import policy_from_checkpoint
    from econav.training.env import EnvConfig
    from econav.training.evaluate import evaluate

    check_range(args.episodes, "--episodes", 1, MAX_EPISODES, error=CommandError)
    check_seed(args.seed, "--seed", error=CommandError)
    if args.policy.endswith(".onnx"):
        from econav.controller.policy import OnnxPolicy
        from econav.errors import PolicyError

        try:
            onnx_policy = OnnxPolicy(args.policy)
        except PolicyError as e:
            raise CommandError(f"{e} (check it with: econav validate {args.policy})") from e
        meta = onnx_policy.metadata
        trained = meta.training.get("config", {})
        world, env = meta.world.kind, EnvConfig(**trained.get("env", {}))
        label = f"{trained.get('algo', '?')}, ONNX"
        policy = lambda obs: onnx_policy.act(obs)[0]  # noqa: E731
    else:
        cfg, net = policy_from_checkpoint(args.policy)
        world, env, label = cfg.world, EnvConfig(**cfg.env), cfg.algo
        policy = lambda obs: greedy_action(net, obs)  # noqa: E731
    result = evaluate(
        policy,
        args.world or world,
        args.episodes,
        args.seed,
        env,  # evaluate() starts at the default start
    )
    if args.json:
        print(json.dumps(result.to_dict(), indent=2, allow_nan=False))
        return 0
    r = result
    print(f"{args.policy} ({label}) on {r.world}, {r.episodes} episodes")
    print(f"  success {r.success_rate:.0%}  collisions {r.collision_rate:.0%}  outcomes {r.outcomes}")
    print(f"  energy {r.energy_mean:.3f} +- {r.energy_std:.3f} u", end="  ")
    print(f"(oracle minimum {r.oracle_min_energy:.3f} u, x{r.energy_ratio:.2f})")
    print(f"  battery {r.battery_mean_j:.1f} +- {r.battery_std_j:.1f} J (metered)")
    print(f"  path length {r.path_length_mean:.2f} m  steps {r.steps_mean:.0f}")
    return 0
