"""Env steps per second on one core for each world, and what limits them.

    python benchmarks/env_steps.py [--steps 3000] [--worlds desert forest rocky]

Pins itself to one CPU core and runs random actions (seeded) with resets at episode ends.
It times the PyBullet steps within those env steps (24 per env step: 240 Hz physics,
0.1 s per step), then one set of sensor reads alone (ground truth, two ray casts, contact query, noise);
"other" is the rest of the step (observation, ECEM, reward, Python). Target: >= 300 env
steps/s per core.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from econav.protocol.timing import PHYSICS_STEPS_PER_DECISION
from econav.training.env import EconavEnv


def bench(world: str, steps: int) -> dict[str, float]:
    env = EconavEnv(world)
    plant = env.plant
    physics = {"s": 0.0, "n": 0}
    untimed_step = plant.step

    def timed_step(n: int = 1) -> None:
        t = time.perf_counter()
        untimed_step(n)
        physics["s"] += time.perf_counter() - t
        physics["n"] += n

    plant.step = timed_step  # type: ignore[method-assign]
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    physics.update(s=0.0, n=0)
    t = time.perf_counter()
    for _ in range(steps):
        _, _, term, trunc, _ = env.step(int(rng.integers(6)))
        if term or trunc:
            env.reset()
    env_step = (time.perf_counter() - t) / steps
    physics_step = physics["s"] / physics["n"]

    sensors = env._sensors
    assert sensors is not None
    reps = 2000
    t = time.perf_counter()
    for _ in range(reps):
        env.plant.truth()
        sensors.gps()
        sensors.compass()
        sensors.ranges()
        sensors.bumper()
    sensor_read = (time.perf_counter() - t) / reps
    env.close()
    physics_per_env_step = physics_step * PHYSICS_STEPS_PER_DECISION
    return {
        "env_steps_per_s": 1.0 / env_step,
        "physics_steps_per_s": 1.0 / physics_step,
        "share_physics": physics_per_env_step / env_step,
        "share_sensors": sensor_read / env_step,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description="env and physics steps per second on one core")
    parser.add_argument("--steps", type=int, default=3000, help="env steps per world")
    parser.add_argument("--worlds", nargs="+", default=["desert", "forest", "rocky"])
    args = parser.parse_args()
    if hasattr(os, "sched_setaffinity"):
        core = sorted(os.sched_getaffinity(0))[0]
        os.sched_setaffinity(0, {core})
        print(f"pinned to CPU core {core}")
    print(
        f"{'world':<8} {'env steps/s':>12} {'physics steps/s':>16} {'physics':>8} {'sensors':>8} {'other':>6}"
    )
    for world in args.worlds:
        r = bench(world, args.steps)
        other = 1 - r["share_physics"] - r["share_sensors"]
        print(
            f"{world:<8} {r['env_steps_per_s']:>12.0f} {r['physics_steps_per_s']:>16.0f} "
            f"{r['share_physics']:>8.0%} {r['share_sensors']:>8.0%} {other:>6.0%}"
        )


if __name__ == "__main__":
    main()
