"""Evaluation of a policy on a world: success, collisions, ECEM energy against the oracle's
minimum, and the battery energy the plant metered."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass

import numpy as np
from numpy.typing import NDArray

from econav.training.env import EconavEnv, EnvConfig
from econav.training.oracle import plan

Policy = Callable[[NDArray[np.float32]], int]


@dataclass(frozen=True)
class EvalResult:
    """Figures over ``episodes`` greedy episodes."""

    world: str
    episodes: int
    success_rate: float
    collision_rate: float
    outcomes: dict[str, int]
    energy_mean: float
    """Mean ECEM energy of the successful episodes [u] (nan if none)."""
    energy_std: float
    path_length_mean: float
    """Mean 3-D path length of the successful episodes [m]."""
    steps_mean: float
    """Mean decisions per successful episode."""
    oracle_min_energy: float
    """The oracle's minimum-energy route from the default start [u]."""
    energy_ratio: float
    """energy_mean / oracle_min_energy."""
    battery_mean_j: float = math.nan
    """Mean metered battery energy of the successful episodes [J] (nan if none)."""
    battery_std_j: float = math.nan

    def to_dict(self) -> dict[str, object]:
        """The figures as JSON values: a mean over no successful episode (NaN) is None."""
        return {k: None if isinstance(v, float) and math.isnan(v) else v for k, v in asdict(self).items()}


def evaluate(
    policy: Policy, world: str, episodes: int, seed: int = 0, env_config: EnvConfig | None = None
) -> EvalResult:
    """Run ``episodes`` episodes of ``policy`` on ``world`` (reset seeds seed, seed + 1, ...).

    Every episode starts from the world's default start: the training aids that start elsewhere
    (``random_start_prob``, ``route_start_prob``) are switched off here whatever the config says.
    """
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    config = (env_config or EnvConfig()).without_training_aids()
    env = EconavEnv(world, config=config)
    outcomes: dict[str, int] = {}
    energy, battery, length, steps = [], [], [], []
    try:
        for e in range(episodes):
            obs, _ = env.reset(seed=seed + e)
            done = False
            while not done:
                obs, _, terminated, truncated, info = env.step(policy(obs))
                done = terminated or truncated
            outcomes[info["outcome"]] = outcomes.get(info["outcome"], 0) + 1
            if info["outcome"] == "goal":
                energy.append(info["energy_total"])
                battery.append(info["battery_total_j"])
                length.append(info["path_length"])
                steps.append(info["steps"])
        oracle = plan(env.world).min_energy.energy
    finally:
        env.close()
    mean = float(np.mean(energy)) if energy else float("nan")
    return EvalResult(
        world=world,
        episodes=episodes,
        success_rate=outcomes.get("goal", 0) / episodes,
        collision_rate=outcomes.get("collision", 0) / episodes,
        outcomes=outcomes,
        energy_mean=mean,
        energy_std=float(np.std(energy)) if energy else float("nan"),
        battery_mean_j=float(np.mean(battery)) if battery else float("nan"),
        battery_std_j=float(np.std(battery)) if battery else float("nan"),
        path_length_mean=float(np.mean(length)) if length else float("nan"),
        steps_mean=float(np.mean(steps)) if steps else float("nan"),
        oracle_min_energy=oracle,
        energy_ratio=mean / oracle if energy and oracle > 0 else float("nan"),
    )
