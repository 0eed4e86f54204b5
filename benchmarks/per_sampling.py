"""Prioritised replay: sampling a batch of 256 from 1,000,000 transitions plus the priority update.

    python benchmarks/per_sampling.py [--capacity 1000000] [--batch 256] [--reps 2000]

Fills the buffer's trees with random priorities, then times sample(batch) + update_priorities
(the work one gradient step does on the buffer) on one core. Target: <= 1 ms.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from econav.training.replay import PrioritizedReplayBuffer


def main() -> None:
    parser = argparse.ArgumentParser(description="PER sampling + update time")
    parser.add_argument("--capacity", type=int, default=1_000_000)
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--reps", type=int, default=2000)
    args = parser.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    rng = np.random.default_rng(0)
    buf = PrioritizedReplayBuffer(args.capacity, 8, rng)
    buf.size = args.capacity  # a full buffer: the trees are what is timed, not the payload copy
    buf._set(np.arange(args.capacity), rng.uniform(0.01, 10.0, args.capacity) ** buf.alpha)
    times = []
    for _ in range(args.reps):
        t = time.perf_counter()
        batch = buf.sample(args.batch, beta=0.5)
        buf.update_priorities(batch.indices, rng.normal(0.0, 2.0, args.batch))
        times.append(time.perf_counter() - t)
    us = np.array(times) * 1e6
    print(
        f"sample {args.batch} of {args.capacity:,} + update: median {np.median(us):.0f} us, "
        f"p99 {np.percentile(us, 99):.0f} us, max {us.max():.0f} us (target <= 1,000 us)"
    )


if __name__ == "__main__":
    main()
