"""Choosing the goal drive's action-hold margin (:mod:`econav.controller.hold`) on training-pool
worlds, never the held-out ones.

    python benchmarks/hold_margin.py [--policy policies/goal.onnx] [--seeds 1000 1001]
        [--margins 0 0.2 0.3 0.4 0.55] [--pairs 5] [--jobs 2]

For each margin, the drives ``econav evaluate`` makes (the same pairs, env, replanning, recovery
and guard) on the given training-pool seeds of every kind; prints per margin the policy's
outcomes, its collisions, and the mean over the pairs both complete of its metered battery
energy over the pure-pursuit tracker's on the same battery-optimal route.
"""

from __future__ import annotations

import argparse
import functools
import statistics
from collections import Counter

from econav.commands.evaluate import load_goal_policy
from econav.firmware_sim.worldgen import KINDS
from econav.training.goal_eval import evaluate_goal_parallel
from econav.training.goal_pairs import TRAIN_SEEDS

CACHE = "runs/goal-pairs"
"""Where ``econav evaluate`` keeps the pairs it draws (the same banks)."""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--policy", default="policies/goal.onnx")
    ap.add_argument("--seeds", type=int, nargs="+", default=[1000, 1001])
    ap.add_argument("--margins", type=float, nargs="+", default=[0.0, 0.2, 0.3, 0.4, 0.55])
    ap.add_argument("--pairs", type=int, default=5)
    ap.add_argument("--jobs", type=int, default=2)
    args = ap.parse_args()
    pool = {s for seeds in TRAIN_SEEDS.values() for s in seeds}
    if outside := sorted(set(args.seeds) - pool):
        ap.error(f"--seeds {outside}: not in the training pool ({min(pool)}-{max(pool)}); the margin is "
                 "chosen there, never on held-out worlds")  # fmt: skip
    worlds = [(k, s) for k in KINDS for s in args.seeds]
    load = functools.partial(load_goal_policy, args.policy)
    print(f"{args.policy} on {len(worlds)} training-pool worlds (seeds {args.seeds}) x {args.pairs} pairs")
    for margin in args.margins:
        opts = {"pairs": args.pairs, "cache": CACHE, "hold_margin": margin}
        rows = evaluate_goal_parallel(load, worlds, args.jobs, **opts)
        outcomes = Counter(r["policy"]["outcome"] for r in rows)
        ratios = [r["policy"]["battery_j"] / r["battery_route"]["battery_j"] for r in rows
                  if r["policy"]["outcome"] == r["battery_route"]["outcome"] == "goal"]  # fmt: skip
        ratio = f"{statistics.mean(ratios):.3f}x over {len(ratios)} pairs" if ratios else "no pair"
        print(f"margin {margin:g}: goal {outcomes['goal']}/{len(rows)}, collisions {outcomes['collision']}, "
              f"outcomes {dict(sorted(outcomes.items()))}; battery policy / tracker {ratio}",
              flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
