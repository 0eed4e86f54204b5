"""Batch-1 inference latency of each network: onnxruntime (the onboard runtime) vs torch eager.

    python benchmarks/policy_inference.py [--runs 5000]

Each network (freshly initialised; latency does not depend on the weights) is exported with
the project's exporter, loaded through the controller's validating loader, and timed on one
core with one thread in each runtime, alternating blocks of runs so both see the same machine
state. Prints median and p99 [us] and the torch / onnxruntime ratio of medians.
Target: onnxruntime median <= 50 us and >= 5x faster than torch.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from econav.controller.policy import OnnxPolicy, PolicyWorld, current_metadata
from econav.controller.state import DEFAULT_SPEC, OBS_SIZE
from econav.export.onnx_export import attach_metadata, to_onnx_bytes
from econav.training.agent import ALGOS, DQNConfig, build


def timed(fn, runs: int) -> np.ndarray:
    t = np.empty(runs)
    for i in range(runs):
        t0 = time.perf_counter()
        fn()
        t[i] = time.perf_counter() - t0
    return t * 1e6


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=5000)
    args = parser.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    torch.set_num_threads(1)
    world = PolicyWorld("desert", 0, (0.0, 0.0), 0.0, (1.0, 1.0), 0.5)
    x_np = np.full(OBS_SIZE, 0.5, np.float32)
    x_t = torch.from_numpy(x_np).unsqueeze(0)
    print(
        f"{'algo':<14} {'ort median':>10} {'ort p99':>8} {'torch median':>12} {'torch p99':>9} {'ratio':>6}"
    )
    with tempfile.TemporaryDirectory() as d:
        for algo in ALGOS:
            cfg = DQNConfig(algo=algo)
            net, _ = build(cfg)
            net.eval()
            path = Path(d) / f"{algo}.onnx"
            meta = current_metadata(world, DEFAULT_SPEC, {"config": cfg.to_dict(), "steps": 0}, "bench")
            path.write_bytes(attach_metadata(to_onnx_bytes(net), meta))
            policy = OnnxPolicy(path)

            def torch_q(net: torch.nn.Module = net) -> None:
                with torch.no_grad():
                    net(x_t)

            def ort_q(policy: OnnxPolicy = policy) -> None:
                policy.q_values(x_np)

            ort, eager = [], []
            for _ in range(10):  # alternate blocks
                ort.append(timed(ort_q, args.runs // 10))
                eager.append(timed(torch_q, args.runs // 10))
            o, t = np.concatenate(ort), np.concatenate(eager)
            om, tm = np.median(o), np.median(t)
            print(
                f"{algo:<14} {om:>10.1f} {np.percentile(o, 99):>8.1f} {tm:>12.1f} "
                f"{np.percentile(t, 99):>9.1f} {tm / om:>5.1f}x"
            )


if __name__ == "__main__":
    main()
