"""The DQN-family agent: its variants, hyperparameters, Q-networks and greedy policy.

| algo          | double | dueling | attention | prioritised |
|---------------|--------|---------|-----------|-------------|
| dqn           |        |         |           |             |
| ddqn          | x      |         |           |             |
| dueling       | x      | x       |           |             |
| attn-dueling  | x      | x       | x         |             |
| per-dueling   | x      | x       |           | x           |
| ad-dueling    | x      | x       | x         | x           |

The dueling variants use Double-DQN targets, as the dueling paper did; the baselines DQN and
Double DQN differ only in that switch. The loop that trains them is :mod:`econav.training.dqn`.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
import torch
from torch import nn

from econav.controller.actions import N_ACTIONS
from econav.controller.state import OBS_SIZE
from econav.firmware_sim.worldgen import KINDS
from econav.tomlfile import SCHEMA, check_choice, check_range, check_seed
from econav.training.env import EnvConfig, check_overrides
from econav.training.networks import make_network
from econav.training.reward import RewardConfig

ALGOS: dict[str, dict[str, bool]] = {
    "dqn": {"double": False, "dueling": False, "attention": False, "prioritized": False},
    "ddqn": {"double": True, "dueling": False, "attention": False, "prioritized": False},
    "dueling": {"double": True, "dueling": True, "attention": False, "prioritized": False},
    "attn-dueling": {"double": True, "dueling": True, "attention": True, "prioritized": False},
    "per-dueling": {"double": True, "dueling": True, "attention": False, "prioritized": True},
    "ad-dueling": {"double": True, "dueling": True, "attention": True, "prioritized": True},
}

MAX_STEPS = 10**9
"""Most environment steps of a run (10^9 decisions: three years of driving)."""
MAX_BUFFER = 10**7
"""Largest replay buffer [transitions]: its arrays are allocated up front (~1 GB at 10^7)."""
MAX_WIDTH = 4096
"""Widest hidden layer or attention dimension."""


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
    :data:`econav.training.periodic_eval.EVAL_SEED`, disjoint from ``econav evaluate``'s), one row
    of eval.csv each, and the network with the best success rate so far (ties: the lower mean
    energy) kept as best.pt. DQN's greedy policy swings between updates; SB3's EvalCallback keeps
    the best model the same way."""
    eval_episodes: int = 20
    """Episodes per greedy evaluation."""
    env: dict[str, Any] = field(default_factory=dict, metadata={SCHEMA: EnvConfig})
    """Overrides of :class:`econav.training.env.EnvConfig` fields."""
    reward: dict[str, Any] = field(default_factory=dict, metadata={SCHEMA: RewardConfig})
    """Overrides of :class:`econav.training.reward.RewardConfig` fields (default: the paper's)."""

    def __post_init__(self) -> None:
        if self.algo not in ALGOS:
            raise ValueError(f"algo: unknown algo {self.algo!r}; choose one of {', '.join(ALGOS)}")
        check_choice(self.world, "world", KINDS)
        check_seed(self.world_seed, "world_seed")
        check_seed(self.seed, "seed")
        check_range(self.total_steps, "total_steps", 1, MAX_STEPS)
        check_range(self.buffer_size, "buffer_size", 1, MAX_BUFFER)
        for name in (
            "batch_size",
            "train_freq",
            "target_update",
            "checkpoint_every",
            "n_step",
            "eval_episodes",
        ):
            check_range(getattr(self, name), name, 1)
        for name in ("hidden", "d_attn", "heads"):
            check_range(getattr(self, name), name, 1, MAX_WIDTH)
        check_range(self.learning_starts, "learning_starts", 0)
        check_range(self.eval_every, "eval_every", 0)  # 0 = no evaluation
        if self.eval_every and self.world_seed is not None:
            raise ValueError("eval_every: evaluates on the kind's default world; it needs world_seed unset")
        check_range(self.lr, "lr", 0, 1, lo_open=True)
        check_range(self.gamma, "gamma", 0, 1, lo_open=True)
        for name in ("eps_start", "eps_end", "eps_fraction", "per_beta0"):
            check_range(getattr(self, name), name, 0, 1)
        check_range(self.per_alpha, "per_alpha", 0)
        for name in ("per_eps", "reward_scale", "max_grad_norm"):
            check_range(getattr(self, name), name, 0, lo_open=True)
        if self.switches["attention"]:  # the input attention splits d_attn, the branch one hidden
            for name in ("d_attn", "hidden"):
                if getattr(self, name) % self.heads:
                    raise ValueError(
                        f"{name}: must be a multiple of heads ({self.heads}), got {getattr(self, name)}"
                    )
        check_overrides(self.env, self.reward)

    @property
    def switches(self) -> dict[str, bool]:
        return ALGOS[self.algo]

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def build(cfg: DQNConfig, obs_size: int = OBS_SIZE) -> tuple[nn.Module, nn.Module]:
    """The online and target Q-networks of ``cfg`` for states of ``obs_size`` (the paper's Eq 11
    by default; torch seeded with cfg.seed), target = online."""
    s = cfg.switches
    torch.manual_seed(cfg.seed)
    online = make_network(
        obs_size, N_ACTIONS, s["dueling"], s["attention"], cfg.hidden, cfg.d_attn, cfg.heads
    )
    target = make_network(
        obs_size, N_ACTIONS, s["dueling"], s["attention"], cfg.hidden, cfg.d_attn, cfg.heads
    )
    target.load_state_dict(online.state_dict())
    return online, target


def greedy_action(net: nn.Module, obs: np.ndarray) -> int:
    """argmax_a Q(obs, a) of ``net``."""
    return greedy_with_q(net, obs)[0]


def greedy_with_q(net: nn.Module, obs: np.ndarray) -> tuple[int, np.ndarray]:
    """(argmax_a Q(obs, a), Q(obs, .)) of ``net``."""
    with torch.no_grad():
        q = net(torch.from_numpy(np.asarray(obs, np.float32)).unsqueeze(0))[0].numpy()
    return int(q.argmax()), q
