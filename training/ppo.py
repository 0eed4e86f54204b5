"""PPO, the policy-gradient baseline: Stable-Baselines3's implementation on the same env.

The env, its reward settings (the same ``env`` / ``reward`` overrides as the DQN runs, so the
comparison is like with like) and the reward scale into the learner match
:mod:`econav.training.dqn`; the run folder holds ``ppo.zip`` (the SB3 model, saved every
``checkpoint_every`` steps and at the end), ``metrics.csv`` (the DQN runs' columns) and
``summary.json``. Resuming continues from the last saved model; unlike the DQN loop it is not
bit-exact (SB3 does not save its rollout buffer or the env's state).
"""

from __future__ import annotations

import csv
import json
import time
from collections import deque
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from econav.jsonout import dumps as json_dumps
from econav.training.dqn import METRIC_COLUMNS, METRICS
from econav.training.env import EconavEnv, EnvConfig, check_overrides
from econav.training.reward import RewardConfig

MODEL = "ppo.zip"


@dataclass(frozen=True)
class PPOConfig:
    """SB3 PPO hyperparameters (its defaults, which suit a discrete 8-dimensional task)."""

    world: str = "desert"
    world_seed: int | None = None
    seed: int = 0
    total_steps: int = 150_000
    lr: float = 3e-4
    n_steps: int = 2048
    """Env steps per rollout."""
    batch_size: int = 64
    n_epochs: int = 10
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_range: float = 0.2
    ent_coef: float = 0.01
    """Entropy bonus: keeps the six-way policy exploring early on."""
    hidden: int = 128
    reward_scale: float = 0.01
    checkpoint_every: int = 10_000
    env: dict[str, Any] = field(default_factory=dict)
    reward: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for name in ("total_steps", "n_steps", "batch_size", "checkpoint_every"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        check_overrides(self.env, self.reward)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


class _Recorder(gym.Wrapper[Any, Any, Any, Any]):
    """Scales rewards for the learner and writes one metrics.csv row per finished episode."""

    def __init__(self, env: EconavEnv, scale: float, writer: Any, file: Any, episode: int, step: int) -> None:
        super().__init__(env)
        self.scale, self.writer, self.file = scale, writer, file
        self.episode, self.step_count = episode, step
        self.ret = 0.0
        self.recent: deque[float] = deque(maxlen=100)

    def reset(self, **kw: Any) -> Any:
        self.ret = 0.0
        return self.env.reset(**kw)

    def step(self, action: Any) -> Any:
        obs, r, term, trunc, info = self.env.step(int(action))
        r = float(r)
        self.ret += r
        self.step_count += 1
        if term or trunc:
            self.episode += 1
            self.recent.append(float(info["outcome"] == "goal"))
            row = [self.episode, self.step_count, f"{self.ret:.3f}", info["steps"], info["outcome"]]
            row += [
                f"{info['energy_total']:.4f}",
                f"{info['path_length']:.3f}",
                f"{np.mean(self.recent):.3f}",
                "",
            ]
            self.writer.writerow(row)
            self.file.flush()
        return obs, r * self.scale, term, trunc, info


def train_ppo(cfg: PPOConfig, out_dir: str | Path, threads: int = 1) -> dict[str, Any]:
    """Train (or resume) PPO in ``out_dir`` with torch on ``threads`` threads; returns the summary
    also written to summary.json."""
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback

    torch.set_num_threads(threads)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    model_path = out / MODEL
    metrics_path = out / METRICS
    resumed = model_path.exists()
    episode, step = 0, 0
    if resumed and metrics_path.exists():
        rows = [r for r in csv.reader(metrics_path.open()) if r and r[0].isdigit()]
        if rows:
            episode, step = int(rows[-1][0]), int(rows[-1][1])
    f = metrics_path.open("a" if resumed else "w", newline="")
    writer = csv.writer(f)
    if not resumed:
        writer.writerow(METRIC_COLUMNS)
    env = EconavEnv(cfg.world, cfg.world_seed, config=EnvConfig(**cfg.env), reward=RewardConfig(**cfg.reward))
    wrapped = _Recorder(env, cfg.reward_scale, writer, f, episode, step)

    class Save(BaseCallback):
        def _on_step(self) -> bool:
            if self.num_timesteps % cfg.checkpoint_every == 0:
                self.model.save(model_path)
                (out / "ppo-config.json").write_text(json_dumps(cfg.to_dict()))
            return True

    start = time.monotonic()
    if resumed:
        saved = json.loads((out / "ppo-config.json").read_text())
        if saved != cfg.to_dict():
            raise ValueError(f"{model_path} belongs to another run; use another --out")
        model = PPO.load(model_path, env=wrapped, device="cpu")
    else:
        model = PPO(
            "MlpPolicy", wrapped, learning_rate=cfg.lr, n_steps=cfg.n_steps, batch_size=cfg.batch_size,
            n_epochs=cfg.n_epochs, gamma=cfg.gamma, gae_lambda=cfg.gae_lambda, clip_range=cfg.clip_range,
            ent_coef=cfg.ent_coef, seed=cfg.seed, device="cpu",
            policy_kwargs={"net_arch": [cfg.hidden, cfg.hidden]},
        )  # fmt: skip
    try:
        left = cfg.total_steps - model.num_timesteps
        if left > 0:
            model.learn(left, callback=Save(), reset_num_timesteps=not resumed)
        model.save(model_path)
        (out / "ppo-config.json").write_text(json_dumps(cfg.to_dict()))
    finally:
        f.close()
        env.close()
    summary = {
        "config": cfg.to_dict(),
        "steps": int(model.num_timesteps),
        "episodes": wrapped.episode,
        "wall_s": time.monotonic() - start,
        "success_rate_last_100": float(np.mean(wrapped.recent)) if wrapped.recent else 0.0,
    }
    (out / "summary.json").write_text(json_dumps(summary, indent=2))
    return summary


def ppo_policy(path: str | Path) -> Any:
    """A greedy (deterministic) policy callable obs -> action from a saved ppo.zip."""
    from stable_baselines3 import PPO

    model = PPO.load(path, device="cpu")
    return lambda obs: int(model.predict(obs, deterministic=True)[0])
