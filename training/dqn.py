"""One value-based training loop for DQN, Double DQN and the dueling variants (Dopamine-style
switches, CleanRL-style readability), so the paper's ablation compares like with like. The
variants differ by the switches of :data:`econav.training.agent.ALGOS`: ``double`` (the target
below), ``dueling`` and ``attention`` (the network), ``prioritized`` (the replay buffer).

    target  y = R + g Q_target(s', argmax_a Q_online(s', a))   (double)
            y = R + g max_a Q_target(s', a)                     (plain)
            R = sum_{i<k} gamma^i r_{t+i}, s' = s_{t+k}, g = gamma^k (0 if the episode terminated)
    loss      = mean_i w_i * Huber(Q_online(s_i, a_i) - y_i)      w_i = IS weights (Eq 25), 1 if uniform
    priority  = |delta_i| + eps                                   (Eq 5)

Checkpoints (:mod:`econav.training.checkpoint`) and the greedy evaluations
(:mod:`econav.training.periodic_eval`) are taken at episode ends; each episode's reset seed is
derived from the run's seed and the episode index, so a resumed run continues exactly as an
uninterrupted one would. metrics.csv gets one row per episode.
"""

from __future__ import annotations

import csv
import time
from pathlib import Path
from typing import Any, TextIO

import numpy as np
import torch
from torch import nn

from econav.controller.actions import N_ACTIONS
from econav.controller.state import OBS_SIZE
from econav.jsonout import dumps as json_dumps
from econav.training.agent import DQNConfig, build, greedy_action
from econav.training.checkpoint import (
    CHECKPOINT,
    TrainState,
    restore_checkpoint,
    save_checkpoint,
    truncate_csv,
)
from econav.training.env import EconavEnv, EnvConfig
from econav.training.periodic_eval import PeriodicEval
from econav.training.replay import NStepAccumulator, PrioritizedReplayBuffer, ReplayBuffer, beta_schedule
from econav.training.reward import RewardConfig

METRICS = "metrics.csv"
METRIC_COLUMNS = (
    "episode", "step", "return", "length", "outcome", "energy", "path_length", "success_rate_100", "epsilon",
)  # fmt: skip


def epsilon(cfg: DQNConfig, step: int) -> float:
    """Linear epsilon decay from eps_start to eps_end over eps_fraction of the run."""
    span = max(1, int(cfg.eps_fraction * cfg.total_steps))
    return cfg.eps_end + (cfg.eps_start - cfg.eps_end) * max(0.0, 1.0 - step / span)


def episode_seed(cfg: DQNConfig, episode: int) -> int:
    """Reset seed of episode ``episode`` (from 0) of the run."""
    return (cfg.seed * 1_000_003 + episode) % (2**31)


def td_loss(
    cfg: DQNConfig, online: nn.Module, target: nn.Module, batch: Any
) -> tuple[torch.Tensor, np.ndarray]:
    """Weighted Huber TD loss of a batch and the TD errors |delta| for the priorities."""
    obs = torch.from_numpy(batch.obs)
    next_obs = torch.from_numpy(batch.next_obs)
    actions = torch.from_numpy(batch.actions)
    rewards = torch.from_numpy(batch.rewards)
    discounts = torch.from_numpy(batch.discounts)
    weights = torch.from_numpy(batch.weights)
    with torch.no_grad():
        next_target = target(next_obs)
        if cfg.switches["double"]:
            best = online(next_obs).argmax(dim=1, keepdim=True)
            next_q = next_target.gather(1, best).squeeze(1)
        else:
            next_q = next_target.max(dim=1).values
        y = rewards + discounts * next_q
    q = online(obs).gather(1, actions.unsqueeze(1)).squeeze(1)
    delta = q - y
    loss = (weights * nn.functional.smooth_l1_loss(q, y, reduction="none")).mean()
    return loss, delta.detach().abs().numpy()


def train(
    cfg: DQNConfig,
    out_dir: str | Path,
    progress: bool = True,
    stop_after: int | None = None,
    threads: int = 1,
) -> dict[str, Any]:
    """Train (or resume) a run in ``out_dir``; returns the summary also written to summary.json.

    Resuming with a larger ``total_steps`` extends the run (epsilon and beta then follow the new
    length); any other difference from the checkpoint's config is refused.

    ``stop_after``: stop at the first episode end after this many steps, with a checkpoint, as an
    interruption would (tests use it to check that a resumed run equals an uninterrupted one).
    ``threads``: torch's intra-op threads (a run is bit-reproducible per seed at a given count).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(threads)
    online, target = build(cfg)
    optimizer = torch.optim.Adam(online.parameters(), lr=cfg.lr)
    rng = np.random.default_rng(cfg.seed)  # exploration and replay sampling share it (and its checkpoint)
    buffer: ReplayBuffer
    if cfg.switches["prioritized"]:
        buffer = PrioritizedReplayBuffer(cfg.buffer_size, OBS_SIZE, rng, cfg.per_alpha, cfg.per_eps)
    else:
        buffer = ReplayBuffer(cfg.buffer_size, OBS_SIZE, rng)
    nstep = NStepAccumulator(cfg.n_step, cfg.gamma)
    ckpt_path = out / CHECKPOINT
    resumed = ckpt_path.exists()
    state = restore_checkpoint(ckpt_path, cfg, online, target, optimizer, buffer) if resumed else TrainState()
    evals = PeriodicEval(cfg, out)
    evals.start(state if resumed else None)
    env = EconavEnv(cfg.world, cfg.world_seed, config=EnvConfig(**cfg.env), reward=RewardConfig(**cfg.reward))
    metrics_file = _open_metrics(out / METRICS, state.episode if resumed else None)
    bar = _progress(cfg.total_steps, state.step, progress)
    last_ckpt = state.step
    start_wall = time.monotonic() - state.wall_s
    try:
        while state.step < cfg.total_steps:
            obs, _ = env.reset(seed=episode_seed(cfg, state.episode))
            nstep.clear()
            ep_return, done = 0.0, False
            info: dict[str, Any] = {}
            while not done and state.step < cfg.total_steps:
                eps = epsilon(cfg, state.step)  # act: epsilon-greedy
                action = int(rng.integers(N_ACTIONS)) if rng.random() < eps else greedy_action(online, obs)
                next_obs, reward, terminated, truncated, info = env.step(action)
                for transition in nstep.push(
                    obs, action, reward * cfg.reward_scale, next_obs, terminated, truncated
                ):
                    buffer.add(*transition)  # store; truncation is not a terminal state: it bootstraps
                obs, ep_return, done = next_obs, ep_return + reward, terminated or truncated
                state.step += 1
                if (
                    state.step >= cfg.learning_starts and state.step % cfg.train_freq == 0
                ):  # sample, TD update
                    batch = buffer.sample(
                        cfg.batch_size, beta_schedule(state.step, cfg.per_beta0, cfg.total_steps)
                    )
                    loss, td = td_loss(cfg, online, target, batch)
                    optimizer.zero_grad()
                    loss.backward()  # type: ignore[no-untyped-call]  # torch leaves it unannotated
                    nn.utils.clip_grad_norm_(online.parameters(), cfg.max_grad_norm)
                    optimizer.step()
                    buffer.update_priorities(batch.indices, td)
                    state.updates += 1
                if state.step % cfg.target_update == 0:  # target sync
                    target.load_state_dict(online.state_dict())
                bar.update(1)
            state.episode += 1
            success = _log_episode(metrics_file, cfg, state, ep_return, info)
            bar.set_postfix(
                ret=f"{ep_return:.0f}", success=f"{success:.0%}", energy=f"{info['energy_total']:.1f}"
            )
            if evals.due(state):
                evals.evaluate(online, state, time.monotonic() - start_wall)
            stopping = stop_after is not None and state.step >= stop_after
            if state.step - last_ckpt >= cfg.checkpoint_every or state.step >= cfg.total_steps or stopping:
                state.wall_s = time.monotonic() - start_wall
                save_checkpoint(ckpt_path, cfg, online, target, optimizer, buffer, state)
                last_ckpt = state.step
            if stopping:
                break
    finally:
        bar.close()
        metrics_file.close()
        env.close()
    summary = {
        "config": cfg.to_dict(),
        "steps": state.step,
        "episodes": state.episode,
        "updates": state.updates,
        "wall_s": time.monotonic() - start_wall,
        "success_rate_last_100": float(np.mean([r["success"] for r in state.recent]))
        if state.recent
        else 0.0,
    }
    (out / "summary.json").write_text(json_dumps(summary, indent=2))
    return summary


def _open_metrics(path: Path, resumed_episode: int | None) -> TextIO:
    """metrics.csv, open for appending rows. Resuming after episode ``resumed_episode``: the rows
    after it go. A fresh run (None): the file starts anew (rows of a run that died before its
    first checkpoint go)."""
    if resumed_episode is not None:
        truncate_csv(path, METRIC_COLUMNS, resumed_episode)
    fresh = resumed_episode is None or not path.exists() or path.stat().st_size == 0
    f = path.open("w" if resumed_episode is None else "a", newline="")
    if fresh:
        csv.writer(f).writerow(METRIC_COLUMNS)
    return f


def _log_episode(
    metrics_file: TextIO, cfg: DQNConfig, state: TrainState, ep_return: float, info: dict[str, Any]
) -> float:
    """Add the episode that just ended to ``state.recent`` and a row to metrics.csv; returns the
    success rate over the last 100 episodes."""
    outcome = info.get("outcome", "running")
    state.recent.append(
        {"success": float(outcome == "goal"), "return": ep_return, "energy": info["energy_total"]}
    )
    success = float(np.mean([r["success"] for r in state.recent]))
    row = [state.episode, state.step, f"{ep_return:.3f}", info["steps"], outcome]
    row += [f"{info['energy_total']:.4f}", f"{info['path_length']:.3f}", f"{success:.3f}"]
    csv.writer(metrics_file).writerow([*row, f"{epsilon(cfg, state.step):.4f}"])
    metrics_file.flush()
    return success


def _progress(total: int, initial: int, enabled: bool) -> Any:
    from tqdm import tqdm  # type: ignore[import-untyped]  # tqdm ships no annotations

    return tqdm(total=total, initial=initial, disable=not enabled, unit="step", dynamic_ncols=True)
