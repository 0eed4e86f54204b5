"""Wall time to convergence: AD-Dueling DQN until >= 95 % success over 100 evaluation episodes.

    python benchmarks/convergence.py --world desert [--config configs/ship.toml] [--max-steps 150000]

Trains in chunks of ``--every`` env steps (the run is extended chunk by chunk, which is the same
run as one long one only up to the epsilon and beta schedules, which follow ``--max-steps``:
the run's total_steps is --max-steps from the start); after each chunk 20 greedy episodes from
the default start are run, and when all of them succeed, 100. Prints the training wall time
(evaluation excluded) at the first chunk whose 100-episode success is >= 95 %, or that it did
not converge within --max-steps. Target: <= 30 min on this 2-core machine.
"""

from __future__ import annotations

import argparse
import tempfile
import time

from econav.tomlfile import read_toml
from econav.training.agent import DQNConfig, greedy_action
from econav.training.checkpoint import policy_from_checkpoint
from econav.training.dqn import train
from econav.training.env import EnvConfig
from econav.training.evaluate import evaluate


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--world", default="desert", choices=("desert", "forest", "rocky"))
    p.add_argument("--config", default="configs/ship.toml")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--every", type=int, default=10_000)
    p.add_argument("--max-steps", type=int, default=150_000)
    args = p.parse_args()
    values = read_toml(args.config)
    # eval_every off: this benchmark evaluates itself, and its training time excludes evaluation
    cfg = DQNConfig(**{**values, "algo": "ad-dueling", "world": args.world, "seed": args.seed,
                       "total_steps": args.max_steps, "eval_every": 0})  # fmt: skip
    train_s = 0.0
    with tempfile.TemporaryDirectory() as out:
        for steps in range(args.every, args.max_steps + 1, args.every):
            t0 = time.monotonic()
            train(cfg, out, progress=False, stop_after=steps)
            train_s += time.monotonic() - t0
            _, net = policy_from_checkpoint(f"{out}/checkpoint.pt")
            env = EnvConfig(**cfg.env)

            def policy(obs, net=net):  # type: ignore[no-untyped-def]
                return greedy_action(net, obs)

            quick = evaluate(policy, args.world, 20, seed=20_000, env_config=env)
            line = f"{steps:>7} steps  {train_s / 60:5.1f} min training  20 episodes {quick.success_rate:.0%}"
            if quick.success_rate == 1.0:
                full = evaluate(policy, args.world, 100, seed=10_000, env_config=env)
                line += (
                    f"  100-episode success {full.success_rate:.0%}, energy x{full.energy_ratio:.2f} oracle"
                )
                print(line, flush=True)
                if full.success_rate >= 0.95:
                    print(f"converged: {args.world}, {steps} steps, {train_s / 60:.1f} min of training")
                    return
            else:
                print(line, flush=True)
    print(f"not converged within {args.max_steps} steps ({train_s / 60:.1f} min)")


if __name__ == "__main__":
    main()
