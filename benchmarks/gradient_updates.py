"""Gradient updates per second of each network, batch 64, on one CPU core.

    python benchmarks/gradient_updates.py [--updates 2000]

Times the full update of training/dqn.py (TD targets, weighted Huber loss, backward, gradient
clipping, Adam step) on random batches, pinned to one core with one torch thread.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
import torch
from torch import nn

from econav.controller.actions import N_ACTIONS
from econav.controller.state import OBS_SIZE
from econav.training.agent import ALGOS, DQNConfig, build
from econav.training.dqn import td_loss
from econav.training.replay import Batch


def main() -> None:
    parser = argparse.ArgumentParser(description="gradient updates per second per network")
    parser.add_argument("--updates", type=int, default=2000)
    args = parser.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    torch.set_num_threads(1)
    rng = np.random.default_rng(0)
    print(f"{'algo':<14} {'parameters':>10} {'updates/s':>10}")
    for algo in ALGOS:
        cfg = DQNConfig(algo=algo)
        online, target = build(cfg)
        opt = torch.optim.Adam(online.parameters(), lr=cfg.lr)
        batch = Batch(
            rng.random((64, OBS_SIZE), dtype=np.float32),
            rng.integers(0, N_ACTIONS, 64),
            rng.normal(size=64).astype(np.float32),
            rng.random((64, OBS_SIZE), dtype=np.float32),
            np.zeros(64, np.float32),
            np.arange(64),
            np.ones(64, np.float32),
        )
        for _ in range(50):  # warm-up
            loss, _ = td_loss(cfg, online, target, batch)
        t = time.perf_counter()
        for _ in range(args.updates):
            loss, _ = td_loss(cfg, online, target, batch)
            opt.zero_grad()
            loss.backward()
            nn.utils.clip_grad_norm_(online.parameters(), cfg.max_grad_norm)
            opt.step()
        rate = args.updates / (time.perf_counter() - t)
        params = sum(p.numel() for p in online.parameters())
        print(f"{algo:<14} {params:>10,} {rate:>10,.0f}")


if __name__ == "__main__":
    main()
