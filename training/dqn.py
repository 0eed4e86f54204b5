"""One value-based training loop for DQN, Double DQN and the dueling variants (Dopamine-style
switches, CleanRL-style readability), so the paper's ablation compares like with like.

| algo          | double | dueling | attention | prioritised |
|---------------|--------|---------|-----------|-------------|
| dqn           |        |         |           |             |
| ddqn          | x      |         |           |             |
| dueling       | x      | x       |           |             |
| attn-dueling  | x      | x       | x         |             |
| per-dueling   | x      | x       |           | x           |
| ad-dueling    | x      | x       | x         | x           |

The dueling variants use Double-DQN targets, as the dueling paper did; the baselines DQN and
Double DQN differ only in that switch.

    target  y = R + g Q_target(s', argmax_a Q_online(s', a))   (double)
            y = R + g max_a Q_target(s', a)                     (plain)
            R = sum_{i<k} gamma^i r_{t+i}, s' = s_{t+k}, g = gamma^k (0 if the episode terminated)
    loss      = mean_i w_i * Huber(Q_online(s_i, a_i) - y_i)      w_i = IS weights (Eq 25), 1 if uniform
    priority  = |delta_i| + eps                                   (Eq 5)

Checkpoints are written at episode ends; each episode's reset seed is derived from the run's
seed and the episode index, so a resumed run continues exactly as an uninterrupted one would.
"""

from __future__ import annotations

import csv
import json
import math
import time
from collections import deque
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from econav.controller.actions import N_ACTIONS
from econav.controller.state import OBS_SIZE
from econav.errors import CheckpointError
from econav.training.env import EconavEnv, EnvConfig, check_overrides
from econav.training.networks import make_network
from econav.training.replay import NStepAccumulator, PrioritizedReplayBuffer, ReplayBuffer, beta_schedule
from econav.training.reward import RewardConfig

ALGOS: dict[str, dict[str, bool]] = {
    "dqn": {"double": False, "dueling": False, "attention": False, "prioritized": False},
    "ddqn": {"double": True, "dueling": False, "attention": False, "prioritized": False},
    "dueling": {"double": True, "dueling": True, "attention": False, "prioritized": False},
    "attn-dueling": {"double": True, "dueling": True, "attention": True, "prioritized": False},
    "per-dueling": {"double": True, "dueling": True, "attention": False, "prioritized": True},
    "ad-dueling": {"double": True, "dueling": True, "attention": True, "prioritized": True},
}
CHECKPOINT = "checkpoint.pt"
BEST = "best.pt"
METRICS = "metrics.csv"
EVALS = "eval.csv"
EVAL_COLUMNS = (
    "step", "wall_s", "episodes", "success_rate", "collision_rate", "energy_mean", "energy_ratio", "best",
)  # fmt: skip
EVAL_SEED = 1_000_000
"""First reset seed of the in-training evaluations (``econav evaluate`` starts at 0)."""
METRIC_COLUMNS = (
    "episode", "step", "return", "length", "outcome", "energy", "path_length", "success_rate_100", "epsilon",
)  # fmt: skip


@dataclass(frozen=True)
class DQNConfig:
    """Hyperparameters of one training run (the paper's Table 2 is not in the text we have)."""

    algo: str = "ad-dueling"
    """One of ALGOS."""
    world: str = "desert"
    """World kind; the paper trains one policy per world."""
    world_seed: int | None = None
    """None = the kind's default world."""
    seed: int = 0
    """Seed of the network init, exploration, replay sampling and episode resets."""
    total_steps: int = 150_000
    """Environment steps (0.1 s decisions)."""
    lr: float = 5e-4
    """Adam learning rate."""
    gamma: float = 0.99
    """Discount: a horizon of ~100 decisions (10 s), a third of a start-goal drive."""
    n_step: int = 10
    """Steps k of the n-step return R (1 = plain one-step DQN). With one-step targets and hard
    target updates, value moves back about one decision per target update; a drive to the goal
    is ~250 decisions (docs/design-notes.md)."""
    batch_size: int = 64
    buffer_size: int = 200_000
    """Replay capacity [transitions]."""
    learning_starts: int = 2_000
    """Steps of random play before the first update."""
    train_freq: int = 2
    """Environment steps per gradient update."""
    target_update: int = 1_000
    """Steps between hard copies of the online network into the target network."""
    eps_start: float = 1.0
    eps_end: float = 0.05
    eps_fraction: float = 0.3
    """Share of total_steps over which epsilon decays linearly."""
    per_alpha: float = 0.6
    """Prioritisation exponent alpha (Eq 4)."""
    per_beta0: float = 0.4
    """Initial IS exponent beta, annealed to 1 over total_steps (Eq 26)."""
    per_eps: float = 1e-6
    """eps of Eq 5."""
    hidden: int = 128
    """Width of the hidden layers."""
    d_attn: int = 32
    """d_attn of the input attention (Eq 21); the branch attention uses ``hidden``."""
    heads: int = 4
    """Attention heads h (Eq 22)."""
    reward_scale: float = 0.01
    """Rewards are multiplied by this before they enter the replay buffer: the paper's rewards
    reach +1000, and a Huber loss (slope 1 beyond |delta| = 1) learns Q-values of that size only
    slowly. Metrics report the unscaled returns."""
    max_grad_norm: float = 10.0
    checkpoint_every: int = 10_000
    """Steps between checkpoints (taken at the next episode end)."""
    eval_every: int = 0
    """Steps between greedy evaluations (taken at the next episode end; 0 = none): eval_episodes
    episodes from the default start (:func:`econav.training.evaluate.evaluate`, reset seeds from
    EVAL_SEED, disjoint from ``econav evaluate``'s), one row of eval.csv each, and the network
    with the best success rate so far (ties: the lower mean energy) kept as best.pt. DQN's greedy
    policy swings between updates; SB3's EvalCallback keeps the best model the same way."""
    eval_episodes: int = 20
    """Episodes per greedy evaluation."""
    env: dict[str, Any] = field(default_factory=dict)
    """Overrides of :class:`econav.training.env.EnvConfig` fields."""
    reward: dict[str, Any] = field(default_factory=dict)
    """Overrides of :class:`econav.training.reward.RewardConfig` fields (default: the paper's)."""

    def __post_init__(self) -> None:
        if self.algo not in ALGOS:
            raise ValueError(f"unknown algo {self.algo!r}; choose one of {', '.join(ALGOS)}")
        for name in (
            "total_steps",
            "batch_size",
            "buffer_size",
            "train_freq",
            "target_update",
            "checkpoint_every",
            "n_step",
            "eval_episodes",
        ):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if self.eval_every < 0:
            raise ValueError(f"eval_every must be >= 0 (0 = no evaluation), got {self.eval_every}")
        if self.eval_every and self.world_seed is not None:
            raise ValueError("eval_every evaluates on the kind's default world; it needs world_seed None")
        if not self.reward_scale > 0:
            raise ValueError(f"reward_scale must be > 0, got {self.reward_scale}")
        if not 0 < self.gamma <= 1:
            raise ValueError(f"gamma must be in (0, 1], got {self.gamma}")
        check_overrides(self.env, self.reward)

    @property
    def switches(self) -> dict[str, bool]:
        return ALGOS[self.algo]

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def epsilon(cfg: DQNConfig, step: int) -> float:
    """Linear epsilon decay from eps_start to eps_end over eps_fraction of the run."""
    span = max(1, int(cfg.eps_fraction * cfg.total_steps))
    return cfg.eps_end + (cfg.eps_start - cfg.eps_end) * max(0.0, 1.0 - step / span)


def episode_seed(cfg: DQNConfig, episode: int) -> int:
    return (cfg.seed * 1_000_003 + episode) % (2**31)


def build(cfg: DQNConfig) -> tuple[nn.Module, nn.Module]:
    s = cfg.switches
    torch.manual_seed(cfg.seed)
    online = make_network(
        OBS_SIZE, N_ACTIONS, s["dueling"], s["attention"], cfg.hidden, cfg.d_attn, cfg.heads
    )
    target = make_network(
        OBS_SIZE, N_ACTIONS, s["dueling"], s["attention"], cfg.hidden, cfg.d_attn, cfg.heads
    )
    target.load_state_dict(online.state_dict())
    return online, target


@dataclass
class TrainState:
    """Everything a resumed run needs beyond the networks."""

    step: int = 0
    episode: int = 0
    updates: int = 0
    wall_s: float = 0.0
    recent: deque[dict[str, float]] = field(default_factory=lambda: deque(maxlen=100))
    last_eval: int = 0
    """Step of the last greedy evaluation."""
    best_payload: dict[str, Any] | None = None
    """best.pt's content (kept in the checkpoint, so a resumed run restores the best.pt that
    belongs to it)."""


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
    cfg: DQNConfig, out_dir: str | Path, progress: bool = True, stop_after: int | None = None
) -> dict[str, Any]:
    """Train (or resume) a run in ``out_dir``; returns the summary also written to summary.json.

    Resuming with a larger ``total_steps`` extends the run (epsilon and beta then follow the new
    length); any other difference from the checkpoint's config is refused.

    ``stop_after``: stop at the first episode end after this many steps, with a checkpoint, as an
    interruption would (tests use it to check that a resumed run equals an uninterrupted one).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(1)
    online, target = build(cfg)
    optimizer = torch.optim.Adam(online.parameters(), lr=cfg.lr)
    rng = np.random.default_rng(cfg.seed)  # exploration and replay sampling share it (and its checkpoint)
    buffer: ReplayBuffer
    if cfg.switches["prioritized"]:
        buffer = PrioritizedReplayBuffer(cfg.buffer_size, OBS_SIZE, rng, cfg.per_alpha, cfg.per_eps)
    else:
        buffer = ReplayBuffer(cfg.buffer_size, OBS_SIZE, rng)
    nstep = NStepAccumulator(cfg.n_step, cfg.gamma)
    state = TrainState()
    ckpt_path = out / CHECKPOINT
    resumed = ckpt_path.exists()
    if resumed:
        state = _restore(ckpt_path, cfg, online, target, optimizer, buffer)
        _truncate(out / METRICS, METRIC_COLUMNS, state.episode)
        _truncate(out / EVALS, EVAL_COLUMNS, state.step)
        if state.best_payload is not None:  # a best.pt written after the checkpoint is undone too
            _write_best(out, state.best_payload)
        else:
            (out / BEST).unlink(missing_ok=True)
    else:  # a fresh run: what a run that died before its first checkpoint evaluated goes
        (out / EVALS).unlink(missing_ok=True)
        (out / BEST).unlink(missing_ok=True)
    env = EconavEnv(cfg.world, cfg.world_seed, config=EnvConfig(**cfg.env), reward=RewardConfig(**cfg.reward))
    # no checkpoint: a fresh run (rows of a run that died before its first checkpoint go)
    metrics_path = out / METRICS
    fresh = not resumed or not metrics_path.exists() or metrics_path.stat().st_size == 0
    metrics_file = metrics_path.open("w" if not resumed else "a", newline="")
    writer = csv.writer(metrics_file)
    if fresh:
        writer.writerow(METRIC_COLUMNS)
    bar = _progress(cfg.total_steps, state.step, progress)
    last_ckpt = state.step
    start_wall = time.monotonic() - state.wall_s
    try:
        while state.step < cfg.total_steps:
            obs, _ = env.reset(seed=episode_seed(cfg, state.episode))
            nstep.clear()
            ep_return, done, info = 0.0, False, {}
            while not done and state.step < cfg.total_steps:
                eps = epsilon(cfg, state.step)
                action = int(rng.integers(N_ACTIONS)) if rng.random() < eps else greedy_action(online, obs)
                next_obs, reward, terminated, truncated, info = env.step(action)
                for transition in nstep.push(
                    obs, action, reward * cfg.reward_scale, next_obs, terminated, truncated
                ):
                    buffer.add(*transition)  # truncation is not a terminal state: it bootstraps
                obs, ep_return, done = next_obs, ep_return + reward, terminated or truncated
                state.step += 1
                if state.step >= cfg.learning_starts and state.step % cfg.train_freq == 0:
                    batch = buffer.sample(
                        cfg.batch_size, beta_schedule(state.step, cfg.per_beta0, cfg.total_steps)
                    )
                    loss, td = td_loss(cfg, online, target, batch)
                    optimizer.zero_grad()
                    loss.backward()
                    nn.utils.clip_grad_norm_(online.parameters(), cfg.max_grad_norm)
                    optimizer.step()
                    buffer.update_priorities(batch.indices, td)
                    state.updates += 1
                if state.step % cfg.target_update == 0:
                    target.load_state_dict(online.state_dict())
                bar.update(1)
            state.episode += 1
            outcome = info.get("outcome", "running")
            state.recent.append(
                {"success": float(outcome == "goal"), "return": ep_return, "energy": info["energy_total"]}
            )
            success = float(np.mean([r["success"] for r in state.recent]))
            row = [state.episode, state.step, f"{ep_return:.3f}", info["steps"], outcome]
            row += [f"{info['energy_total']:.4f}", f"{info['path_length']:.3f}", f"{success:.3f}"]
            writer.writerow([*row, f"{epsilon(cfg, state.step):.4f}"])
            metrics_file.flush()
            bar.set_postfix(
                ret=f"{ep_return:.0f}", success=f"{success:.0%}", energy=f"{info['energy_total']:.1f}"
            )
            if cfg.eval_every and state.step - state.last_eval >= cfg.eval_every:
                _evaluate_greedy(cfg, online, state, out, time.monotonic() - start_wall)
            stopping = stop_after is not None and state.step >= stop_after
            if state.step - last_ckpt >= cfg.checkpoint_every or state.step >= cfg.total_steps or stopping:
                state.wall_s = time.monotonic() - start_wall
                _save(ckpt_path, cfg, online, target, optimizer, buffer, state)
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
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    return summary


def _evaluate_greedy(cfg: DQNConfig, online: nn.Module, state: TrainState, out: Path, wall_s: float) -> None:
    """One in-training evaluation (DQNConfig.eval_every): a row of eval.csv, best.pt if better.
    ``wall_s``: the run's wall time so far [s], evaluations included."""
    from econav.training.evaluate import evaluate

    online.eval()
    try:
        r = evaluate(lambda obs: greedy_action(online, obs), cfg.world, cfg.eval_episodes, EVAL_SEED,
                     EnvConfig(**cfg.env))  # fmt: skip
    finally:
        online.train()
    figures = {"episodes": r.episodes, "seed": EVAL_SEED, "success_rate": r.success_rate,
               "energy_mean": r.energy_mean}  # fmt: skip
    best = state.best_payload
    better = best is None or _score(figures) > _score(best["eval"])
    if better:
        weights = {k: v.detach().clone() for k, v in online.state_dict().items()}
        state.best_payload = {"config": cfg.to_dict(), "online": weights, "step": state.step, "eval": figures}
        _write_best(out, state.best_payload)
    state.last_eval = state.step
    path = out / EVALS
    new = not path.exists()
    with path.open("a", newline="") as f:
        w = csv.writer(f)
        if new:
            w.writerow(EVAL_COLUMNS)
        rates = (r.success_rate, r.collision_rate, r.energy_mean, r.energy_ratio)
        w.writerow([state.step, f"{wall_s:.1f}", r.episodes, *(f"{v:.4f}" for v in rates), int(better)])


def _score(figures: dict[str, Any]) -> tuple[float, float]:
    """Order of the evaluations: success rate first, then the lower mean energy."""
    success = figures["success_rate"]
    return success, -figures["energy_mean"] if success > 0 else -math.inf


def _write_best(out: Path, payload: dict[str, Any]) -> None:
    tmp = out / (BEST + ".tmp")
    torch.save(payload, tmp)
    tmp.replace(out / BEST)  # never a half-written best.pt


def _truncate(path: Path, columns: tuple[str, ...], last: int) -> None:
    """Keep the rows of a run's CSV whose first column (episode or step) is at most ``last``:
    what was logged after the checkpoint a run resumes from goes (so does a line cut off)."""
    if not path.exists():
        return
    with path.open(newline="") as f:
        rows = list(csv.reader(f))
    body = [r for r in rows if r and r[0].isdigit() and int(r[0]) <= last]
    with path.open("w", newline="") as f:
        csv.writer(f).writerows([list(columns), *body])


def _progress(total: int, initial: int, enabled: bool) -> Any:
    from tqdm import tqdm

    return tqdm(total=total, initial=initial, disable=not enabled, unit="step", dynamic_ncols=True)


def _save(
    path: Path,
    cfg: DQNConfig,
    online: nn.Module,
    target: nn.Module,
    optimizer: Any,
    buffer: ReplayBuffer,
    state: TrainState,
) -> None:
    n = len(buffer)
    payload = {
        "config": cfg.to_dict(),
        "online": online.state_dict(),
        "target": target.state_dict(),
        "optimizer": optimizer.state_dict(),
        "buffer": {
            "obs": buffer.obs[:n].copy(),
            "next_obs": buffer.next_obs[:n].copy(),
            "actions": buffer.actions[:n].copy(),
            "rewards": buffer.rewards[:n].copy(),
            "discounts": buffer.discounts[:n].copy(),
            "next_index": buffer.next_index,
            "priorities": buffer.sum_tree[buffer.leaves : buffer.leaves + n].copy()
            if isinstance(buffer, PrioritizedReplayBuffer)
            else None,
            "max_priority": getattr(buffer, "max_priority", None),
            "rng": buffer.rng.bit_generator.state,
        },
        "state": {
            "step": state.step,
            "episode": state.episode,
            "updates": state.updates,
            "wall_s": state.wall_s,
            "recent": list(state.recent),
            "last_eval": state.last_eval,
            "best_payload": state.best_payload,
        },
        "torch_rng": torch.get_rng_state(),
    }
    tmp = path.with_suffix(".tmp")
    torch.save(payload, tmp)
    tmp.replace(path)  # never a half-written checkpoint


def load_checkpoint(path: str | Path) -> dict[str, Any]:
    """Read a checkpoint file; raises CheckpointError with the reason."""
    try:
        payload = torch.load(Path(path), map_location="cpu", weights_only=False)
    except FileNotFoundError:
        raise CheckpointError(f"{path}: no such checkpoint") from None
    except Exception as e:
        raise CheckpointError(f"{path}: not a readable econav checkpoint ({type(e).__name__}: {e})") from e
    if not isinstance(payload, dict) or "config" not in payload or "online" not in payload:
        raise CheckpointError(f"{path}: not an econav checkpoint (no config or network)")
    return payload


def policy_from_checkpoint(path: str | Path) -> tuple[DQNConfig, nn.Module]:
    """The config and the online Q-network of a checkpoint, in eval mode."""
    payload = load_checkpoint(path)
    cfg = DQNConfig(**payload["config"])
    online, _ = build(cfg)
    online.load_state_dict(payload["online"])
    online.eval()
    return cfg, online


def _restore(
    path: Path, cfg: DQNConfig, online: nn.Module, target: nn.Module, optimizer: Any, buffer: ReplayBuffer
) -> TrainState:
    payload = load_checkpoint(path)
    defaults = DQNConfig().to_dict()  # a field added since the checkpoint was written: its default
    diff = sorted(k for k in cfg.to_dict() if payload["config"].get(k, defaults[k]) != cfg.to_dict()[k])
    if diff == ["total_steps"] and cfg.total_steps >= payload["state"]["step"]:
        pass  # extending (or shortening to no less than done) a run: the schedules follow the new length
    elif diff:
        raise CheckpointError(
            f"{path} belongs to another run (differs in: {', '.join(diff)}); use another --out"
        )
    online.load_state_dict(payload["online"])
    target.load_state_dict(payload["target"])
    optimizer.load_state_dict(payload["optimizer"])
    b = payload["buffer"]
    n = len(b["actions"])
    buffer.obs[:n], buffer.next_obs[:n], buffer.actions[:n] = b["obs"], b["next_obs"], b["actions"]
    buffer.rewards[:n], buffer.discounts[:n] = b["rewards"], b["discounts"]
    buffer.size, buffer.next_index = n, b["next_index"]
    buffer.rng.bit_generator.state = b["rng"]
    if isinstance(buffer, PrioritizedReplayBuffer):
        buffer._set(np.arange(n), b["priorities"])
        buffer.max_priority = b["max_priority"]
    torch.set_rng_state(payload["torch_rng"])
    s = payload["state"]
    state = TrainState(s["step"], s["episode"], s["updates"], s["wall_s"])
    state.recent.extend(s["recent"])
    state.last_eval, state.best_payload = s.get("last_eval", 0), s.get("best_payload")
    return state


def greedy_action(net: nn.Module, obs: np.ndarray) -> int:
    with torch.no_grad():
        return int(net(torch.from_numpy(np.asarray(obs, np.float32)).unsqueeze(0)).argmax(dim=1))
