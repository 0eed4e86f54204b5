"""``econav evaluate``: success, collisions and energy of a policy, against the oracle."""

from __future__ import annotations

import argparse
from typing import Any

HELP = (
    "evaluate a trained policy on a world: success, collisions, energy vs the oracle; a goal-conditioned "
    "one on start/goal pairs of held-out worlds, beside pure-pursuit drives of the battery-optimal and "
    "shortest routes"
)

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
    p.add_argument(
        "--world-seeds",
        metavar="A-B",
        help="goal-conditioned policy: world seeds A..B (inclusive) of --world (default: every kind); "
        "default 5000-5009, outside the training pool",
    )
    p.add_argument("--pairs", type=int, default=5, help="goal-conditioned policy: start/goal pairs per world")
    p.add_argument(
        "--no-replan",
        action="store_true",
        help="goal-conditioned policy: a drive that strays 2 m off its route fails, instead of being "
        "given a new route from where the rover is (as the onboard navigator does)",
    )
    p.add_argument(
        "--jobs",
        type=int,
        default=1,
        help="goal-conditioned policy: worker processes, one world each at a time (default 1)",
    )
    p.add_argument(
        "--no-recovery",
        action="store_true",
        help="goal-conditioned policy: a stuck rover is left stuck (it times out), instead of being "
        "driven free by the recovery manoeuvres the onboard controller drives",
    )
    p.add_argument(
        "--no-guard",
        action="store_true",
        help="goal-conditioned policy: every action is driven as given, instead of the collision "
        "guard replacing one that would drive into a mapped obstacle with a spin (as the onboard "
        "controller does)",
    )
    p.add_argument(
        "--hold-margin",
        type=float,
        metavar="Q",
        help="goal-conditioned policy: keep the last action while its Q-value is within Q of the greedy "
        "one's, as the onboard controller does (default: the controller's, econav.controller.hold; "
        "0: greedy)",
    )
    p.add_argument(
        "--rows", metavar="FILE.json", help="goal-conditioned policy: write every pair's drives here"
    )
    p.add_argument(
        "--png-dir",
        metavar="DIR",
        help="goal-conditioned policy: draw each world's first pair's routes and drives",
    )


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
    goal_policy = _goal_policy(args.policy)
    if goal_policy is not None:
        return _evaluate_goal(args, *goal_policy)
    if args.world_seeds is not None:
        raise CommandError("--world-seeds: only a goal-conditioned policy is judged on other worlds")
    if args.hold_margin is not None:
        raise CommandError("--hold-margin: a fixed-goal policy is driven greedily, as the paper drives it")
    if args.policy.endswith(".onnx"):
        from econav.controller.policy import OnnxPolicy
        from econav.errors import PolicyError

        try:
            onnx_policy = OnnxPolicy(args.policy)
        except PolicyError as e:
            raise CommandError(f"{e} (check it with: econav validate {args.policy})") from e
        meta = onnx_policy.metadata
        trained = meta.training.get("config", {})
        assert meta.world is not None  # a goal-conditioned policy went to _evaluate_goal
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


def load_goal_policy(path: str) -> Any:
    """act(obs) -> (action, Q-values) of the goal-conditioned policy file ``path`` (a worker's loader)."""
    loaded = _goal_policy(path)
    assert loaded is not None, f"{path} was a goal-conditioned policy in the parent process"
    return loaded[0]


def _goal_policy(path: str) -> tuple[Any, str] | None:
    """(act(obs) -> (action, Q-values), label) of a goal-conditioned policy file (.onnx or network .pt);
    None for a fixed-goal one."""
    from econav.errors import CommandError

    if path.endswith(".onnx"):
        from econav.controller.policy import OnnxPolicy
        from econav.errors import PolicyError

        try:
            onnx_policy = OnnxPolicy(path)
        except PolicyError as e:
            raise CommandError(f"{e} (check it with: econav validate {path})") from e
        if not onnx_policy.metadata.goal_conditioned:
            return None
        algo = onnx_policy.metadata.training.get("config", {}).get("agent", {}).get("algo", "?")
        return onnx_policy.act, f"{algo}, goal-conditioned, ONNX"
    from econav.training.agent import greedy_with_q
    from econav.training.checkpoint import load_checkpoint, policy_from_checkpoint
    from econav.training.goal_dqn import GOAL_CONFIG

    if GOAL_CONFIG not in load_checkpoint(path):
        return None
    cfg, net = policy_from_checkpoint(path)
    return (lambda obs: greedy_with_q(net, obs)), f"{cfg.algo}, goal-conditioned"


def _seed_range(text: str | None) -> range:
    from econav.errors import CommandError
    from econav.training.goal_pairs import HELD_OUT_SEEDS, TRAIN_SEEDS

    if text is None:
        return HELD_OUT_SEEDS
    a, sep, b = text.partition("-")
    try:
        lo, hi = int(a), int(b if sep else a)
    except ValueError:
        raise CommandError(f"--world-seeds {text}: expected A-B, two seeds (e.g. 5000-5009)") from None
    if not 0 <= lo <= hi or hi - lo >= 1000:
        raise CommandError(f"--world-seeds {text}: need 0 <= A <= B and at most 1000 seeds")
    pool = {s for seeds in TRAIN_SEEDS.values() for s in seeds}
    if overlap := sorted(pool & set(range(lo, hi + 1))):
        raise CommandError(
            f"--world-seeds {text}: seeds {overlap[0]}..{overlap[-1]} are in the training pool "
            f"({min(pool)}-{max(pool)}); judge on others"
        )
    return range(lo, hi + 1)


def _evaluate_goal(args: argparse.Namespace, policy: Any, label: str) -> int:
    import functools
    import json

    from econav.errors import CommandError
    from econav.firmware_sim.worldgen import KINDS
    from econav.jsonout import dumps as json_dumps
    from econav.tomlfile import check_range
    from econav.training.goal_eval import DRIVERS, evaluate_goal, evaluate_goal_parallel, summarise

    check_range(args.pairs, "--pairs", 1, 1000, error=CommandError)
    check_range(args.jobs, "--jobs", 1, 64, error=CommandError)
    kinds = [args.world] if args.world else list(KINDS)
    worlds = [(k, s) for k in kinds for s in _seed_range(args.world_seeds)]
    show = None if args.json else print
    from pathlib import Path

    figures = None if args.png_dir is None else Path(args.png_dir)
    cache, replan = "runs/goal-pairs", not args.no_replan
    from econav.controller.hold import HOLD_MARGIN

    margin = HOLD_MARGIN if args.hold_margin is None else args.hold_margin
    check_range(margin, "--hold-margin", 0.0, error=CommandError)
    options = {"pairs": args.pairs, "cache": cache, "figures": figures, "replan": replan,
               "recover": not args.no_recovery, "guard": not args.no_guard,
               "hold_margin": margin}  # fmt: skip
    if args.jobs > 1:
        rows = evaluate_goal_parallel(functools.partial(load_goal_policy, args.policy), worlds, args.jobs,
                                      progress=show, **options)  # fmt: skip
    else:
        rows = evaluate_goal(policy, worlds, progress=show, **options)
    summary = summarise(rows)
    if args.rows:
        with open(args.rows, "w") as f:
            f.write(json_dumps(rows, indent=1) + "\n")
    if args.json:
        print(json.dumps({"policy": args.policy, "summary": summary}, indent=2, allow_nan=True))
        return 0
    print(f"{args.policy} ({label}), {len(worlds)} worlds x {args.pairs} pairs")
    for kind, e in summary.items():
        rates = "  ".join(
            f"{d}: success {e[d]['success']:.0%} collisions {e[d]['collisions']:.0%}" for d in DRIVERS
        )
        print(f"  {kind}: {rates}")
        print("    replans a drive: " + "  ".join(f"{d} {e[d]['replans']:.2f}" for d in DRIVERS))
        print("    recoveries a drive: " + "  ".join(f"{d} {e[d]['recoveries']:.2f}" for d in DRIVERS))
        print("    guarded actions a drive: " + "  ".join(f"{d} {e[d]['guarded']:.2f}" for d in DRIVERS))
        b = {d: e[d]["battery_mean_j"] for d in DRIVERS}
        print(
            f"    paired over {e['paired']} pairs all three completed: battery policy {b['policy']:.0f} J, "
            f"battery route {b['battery_route']:.0f} J, shortest route {b['shortest_route']:.0f} J"
        )
        print(
            f"    policy / shortest x{e['policy/shortest_route']:.3f}, "
            f"policy / battery route x{e['policy/battery_route']:.3f}"
        )
    return 0
