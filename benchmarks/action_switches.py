"""How the goal-conditioned policy and the pure-pursuit tracker drive the same route: metered
battery energy, decisions, path length and how often each changes its action.

    python benchmarks/action_switches.py [--policy policies/goal.onnx] [--kind desert]
        [--seeds 5000 5002] [--pairs 5] [--hold-margin Q]

For each start/goal pair of each held-out world (the pairs ``econav evaluate`` draws), the
policy (ONNX; its last action held within ``--hold-margin`` of the greedy one's Q-value, as the
onboard controller holds it, :mod:`econav.controller.hold`; 0: greedy) and the tracker (true
pose) drive the pair's battery-optimal route in one goal env with the recovery and the
collision guard, as ``econav evaluate`` does, without replanning. Prints, for the pairs both
complete, each drive's figures and the policy's per-pair ratios to the tracker's (means): the
energy a policy spends over the tracker's on the same route is what a cleaner drive would save.
"""

from __future__ import annotations

import argparse
import statistics
from typing import Any

import numpy as np

from econav.controller.hold import HOLD_MARGIN, ActionHold, range_clear
from econav.controller.policy import OnnxPolicy
from econav.controller.recovery import RecoveryConfig
from econav.training.goal_env import GoalEnv
from econav.training.goal_pairs import bank

CACHE = "runs/goal-pairs"
"""Where ``econav evaluate`` keeps the pairs it draws (the same banks)."""


def drive(
    env: GoalEnv, world: tuple[str, int], pair: int, policy: OnnxPolicy | None, margin: float = 0.0
) -> dict[str, Any]:
    """One drive of ``pair`` by ``policy`` (None: the tracker, true pose)."""
    obs, info = env.reset(seed=0, options={"world": world, "pair": pair})
    hold = ActionHold(margin)
    actions, clear, done = [], 0, False
    while not done:
        if policy is None:
            t = env.plant.truth()
            action = env.tracker.act(float(t.position[0]), float(t.position[1]), t.yaw)
        else:
            clear += range_clear(obs)
            action = hold.choose(*policy.act(obs), obs, env.last_action)
        obs, _, term, trunc, info = env.step(action)
        actions.append(int(info["action"]))  # what was driven (the guard's or a manoeuvre's too)
        done = term or trunc
    switches = int(np.count_nonzero(np.diff(actions)))
    return {"outcome": info["outcome"], "battery_j": info["battery_total_j"], "steps": info["steps"],
            "length_m": info["path_length"], "switches": switches, "held": hold.held,
            "clear": clear}  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--policy", default="policies/goal.onnx")
    ap.add_argument("--kind", default="desert")
    ap.add_argument("--seeds", type=int, nargs="+", default=[5000, 5002])
    ap.add_argument("--pairs", type=int, default=5)
    ap.add_argument("--hold-margin", type=float, default=HOLD_MARGIN)
    args = ap.parse_args()
    policy = OnnxPolicy(args.policy)
    worlds = [(args.kind, s) for s in args.seeds]
    banks = bank(worlds, args.pairs, CACHE, jobs=1)
    ratios: dict[str, list[float]] = {k: [] for k in ("battery_j", "steps", "length_m", "switches")}
    for world in worlds:
        env = GoalEnv({world: banks[world]}, recovery=RecoveryConfig())
        try:
            for pair in range(len(banks[world])):
                p, t = drive(env, world, pair, policy, args.hold_margin), drive(env, world, pair, None)
                figures = [
                    f"{name} {d['outcome']} {d['battery_j']:.0f} J {d['steps']} decisions "
                    f"{d['length_m']:.2f} m {d['switches']} switches"
                    for name, d in (("policy", p), ("tracker", t))
                ]
                figures[0] += f" ({p['held']} held, {p['clear']} decisions with nothing in range)"
                print(f"{world[0]} {world[1]} pair {pair}: " + "  ".join(figures), flush=True)
                if p["outcome"] == t["outcome"] == "goal":
                    for k in ratios:
                        ratios[k].append(p[k] / max(t[k], 1))
        finally:
            env.close()
    n = len(ratios["battery_j"])
    if n == 0:
        print("no pair that both completed")
        return
    print(f"over {n} pairs both completed, policy / tracker (mean of per-pair ratios): "
          + ", ".join(f"{k} {statistics.mean(v):.3f}x" for k, v in ratios.items()))  # fmt: skip


if __name__ == "__main__":
    main()
