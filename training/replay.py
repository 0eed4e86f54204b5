"""Experience replay: uniform, and prioritised (paper Eqs 4, 5, 25, 26), vectorised in numpy.

Prioritised replay (Schaul et al. 2016, as the paper uses it):

    priority(i) = |delta_i| + eps                                          (Eq 5)
    P(i)        = priority(i)^alpha / sum_k priority(k)^alpha               (Eq 4)
    w_i         = (N * P(i))^-beta / max_j w_j                              (Eq 25)
    beta_{t+1}  = min(1, beta_t + d_beta)                                   (Eq 26)

New transitions enter at the largest priority seen so far, so each is replayed at least once
soon. ``p^alpha`` lives in a sum tree (sampling in O(log N)) and a min tree (the largest IS
weight belongs to the smallest probability, over the whole buffer, not just the batch). Both
trees are complete binary trees in flat arrays (node i has children 2i and 2i+1, leaves from
``capacity``); sampling and updates walk all batch items down or up one level at a time, so a
batch costs O(log N) numpy operations, not O(B log N) Python steps.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray


@dataclass
class Batch:
    """A sampled batch; ``weights`` are 1 for uniform replay."""

    obs: NDArray[np.float32]
    actions: NDArray[np.int64]
    rewards: NDArray[np.float32]
    next_obs: NDArray[np.float32]
    discounts: NDArray[np.float32]
    """Bootstrap factor of each target: gamma^k after k reward steps, 0 after a terminal state."""
    indices: NDArray[np.int64]
    weights: NDArray[np.float32]


class ReplayBuffer:
    """Uniform replay over a ring buffer of transitions (s, a, r, s', discount).

    ``discount`` is the factor of the bootstrap term in the TD target y = r + discount * Q(s'):
    gamma^k for a k-step transition, 0 when the episode terminated within it.
    """

    def __init__(self, capacity: int, obs_size: int, rng: np.random.Generator) -> None:
        if capacity < 1:
            raise ValueError(f"capacity must be >= 1, got {capacity}")
        self.capacity = capacity
        self.rng = rng
        self.obs = np.zeros((capacity, obs_size), np.float32)
        self.next_obs = np.zeros((capacity, obs_size), np.float32)
        self.actions = np.zeros(capacity, np.int64)
        self.rewards = np.zeros(capacity, np.float32)
        self.discounts = np.zeros(capacity, np.float32)
        self.size = 0
        self.next_index = 0

    def __len__(self) -> int:
        return self.size

    def add(
        self,
        obs: NDArray[np.float32],
        action: int,
        reward: float,
        next_obs: NDArray[np.float32],
        discount: float,
    ) -> int:
        """Store one transition; returns its slot."""
        i = self.next_index
        self.obs[i], self.actions[i], self.rewards[i] = obs, action, reward
        self.next_obs[i], self.discounts[i] = next_obs, discount
        self.next_index = (i + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)
        return i

    def _batch(self, idx: NDArray[np.int64], weights: NDArray[np.float32]) -> Batch:
        return Batch(
            self.obs[idx],
            self.actions[idx],
            self.rewards[idx],
            self.next_obs[idx],
            self.discounts[idx],
            idx,
            weights,
        )

    def sample(self, batch_size: int, beta: float = 1.0) -> Batch:
        """A uniform batch (``beta`` is ignored)."""
        if self.size == 0:
            raise ValueError("cannot sample from an empty buffer")
        idx = self.rng.integers(0, self.size, batch_size)
        return self._batch(idx, np.ones(batch_size, np.float32))

    def update_priorities(self, indices: NDArray[np.int64], td_errors: NDArray[np.float64]) -> None:
        """Uniform replay keeps no priorities."""

    def state_dict(self) -> dict[str, Any]:
        """The buffer's content, as copies: the stored transitions (first ``len(self)`` slots),
        ``next_index``, the rng's state (the generator may be shared: its state is the shared
        one's) and, for prioritised replay, the slots' priorities p^alpha and ``max_priority``
        (None here)."""
        n = self.size
        return {
            "obs": self.obs[:n].copy(),
            "next_obs": self.next_obs[:n].copy(),
            "actions": self.actions[:n].copy(),
            "rewards": self.rewards[:n].copy(),
            "discounts": self.discounts[:n].copy(),
            "next_index": self.next_index,
            "priorities": None,
            "max_priority": None,
            "rng": self.rng.bit_generator.state,
        }

    def load_state_dict(self, d: dict[str, Any]) -> None:
        """Replace the content with a :meth:`state_dict` of a buffer of the same capacity and
        observation size, the rng's state included: sampling then continues as it would have
        from the buffer that wrote ``d``."""
        n = len(d["actions"])
        if n > self.capacity or d["obs"].shape[1:] != self.obs.shape[1:]:
            raise ValueError(
                f"a buffer of {n} transitions of shape {d['obs'].shape[1:]} does not fit one of capacity "
                f"{self.capacity} and shape {self.obs.shape[1:]}"
            )
        self.obs[:n], self.next_obs[:n], self.actions[:n] = d["obs"], d["next_obs"], d["actions"]
        self.rewards[:n], self.discounts[:n] = d["rewards"], d["discounts"]
        self.size, self.next_index = n, d["next_index"]
        self.rng.bit_generator.state = d["rng"]


class PrioritizedReplayBuffer(ReplayBuffer):
    """Proportional prioritised replay over a sum tree and a min tree."""

    def __init__(
        self, capacity: int, obs_size: int, rng: np.random.Generator, alpha: float = 0.6, eps: float = 1e-6
    ) -> None:
        super().__init__(capacity, obs_size, rng)
        if not 0.0 <= alpha <= 1.0:
            raise ValueError(f"alpha must be in [0, 1], got {alpha}")
        if eps <= 0:
            raise ValueError(f"eps must be > 0, got {eps}")
        self.alpha = alpha
        self.eps = eps
        self.leaves = 1 << max(0, (capacity - 1).bit_length())
        self.depth = self.leaves.bit_length() - 1
        self.sum_tree = np.zeros(2 * self.leaves)
        self.min_tree = np.full(2 * self.leaves, np.inf)
        self.max_priority = 1.0
        """Largest priority(i) = |delta| + eps seen so far (new transitions get it)."""

    @property
    def total(self) -> float:
        """sum_k priority(k)^alpha."""
        return float(self.sum_tree[1])

    def add(
        self,
        obs: NDArray[np.float32],
        action: int,
        reward: float,
        next_obs: NDArray[np.float32],
        discount: float,
    ) -> int:
        i = super().add(obs, action, reward, next_obs, discount)
        self._set(np.array([i]), np.array([self.max_priority**self.alpha]))
        return i

    def _set(self, idx: NDArray[np.int64], values: NDArray[np.float64]) -> None:
        """Write p^alpha at slots ``idx`` and repair both trees above them, level by level."""
        node = idx + self.leaves
        self.sum_tree[node] = values
        self.min_tree[node] = values
        for _ in range(self.depth):
            node = node >> 1  # duplicates just write the same sum twice: no np.unique needed
            left = node << 1
            right = left + 1
            self.sum_tree[node] = self.sum_tree[left] + self.sum_tree[right]
            self.min_tree[node] = np.minimum(self.min_tree[left], self.min_tree[right])

    def sample(self, batch_size: int, beta: float = 0.4) -> Batch:
        """A batch drawn with P(i) (Eq 4), stratified over ``batch_size`` equal slices of the total mass.

        Returns IS weights (Eq 25) normalised by the largest weight in the whole buffer.
        """
        if self.size == 0:
            raise ValueError("cannot sample from an empty buffer")
        if not 0.0 <= beta <= 1.0:
            raise ValueError(f"beta must be in [0, 1], got {beta}")
        total = self.total
        bounds = np.arange(batch_size + 1) * (total / batch_size)
        mass = self.rng.uniform(bounds[:-1], bounds[1:])
        node = np.ones(batch_size, np.int64)
        tree = self.sum_tree
        for _ in range(self.depth):  # descend: go right when the mass exceeds the left subtree
            left = node << 1
            left_sum = tree[left]
            right = mass > left_sum
            mass -= left_sum * right
            node = left + right
        idx = np.minimum(node - self.leaves, self.size - 1)  # float round-off at the right edge
        p = self.sum_tree[idx + self.leaves] / total
        p_min = self.min_tree[1] / total
        weights = (p / p_min) ** (-beta)  # (N P)^-beta / max_j (N P_j)^-beta
        return self._batch(idx, weights.astype(np.float32))

    def update_priorities(self, indices: NDArray[np.int64], td_errors: NDArray[np.float64]) -> None:
        """priority = |delta| + eps (Eq 5) for the sampled slots; the last write of a slot wins."""
        priority = np.abs(np.asarray(td_errors, np.float64)) + self.eps
        if not np.all(np.isfinite(priority)):
            raise ValueError("TD errors must be finite")
        idx = np.asarray(indices, np.int64)
        # a slot sampled twice in one batch: keep one value (numpy fancy assignment keeps the last)
        self._set(idx, priority**self.alpha)
        self.max_priority = max(self.max_priority, float(priority.max()))

    def state_dict(self) -> dict[str, Any]:
        """:meth:`ReplayBuffer.state_dict` with the priorities p^alpha and ``max_priority``."""
        d = super().state_dict()
        n = self.size
        d["priorities"] = self.sum_tree[self.leaves : self.leaves + n].copy()  # p^alpha of each slot
        d["max_priority"] = self.max_priority
        return d

    def load_state_dict(self, d: dict[str, Any]) -> None:
        """:meth:`ReplayBuffer.load_state_dict`, with both trees rebuilt from the priorities."""
        super().load_state_dict(d)
        n = self.size
        self.sum_tree[:] = 0.0  # slots beyond n hold nothing
        self.min_tree[:] = np.inf
        self._set(np.arange(n), d["priorities"])
        self.max_priority = d["max_priority"]


def beta_schedule(step: int, beta0: float, anneal_steps: int) -> float:
    """beta annealed linearly from ``beta0`` to 1 over ``anneal_steps`` (Eq 26)."""
    if anneal_steps <= 0:
        return 1.0
    return min(1.0, beta0 + (1.0 - beta0) * step / anneal_steps)


class NStepAccumulator:
    """Turns one-step experience into n-step transitions (Sutton & Barto 7.1; Rainbow).

        R_t^(n) = sum_{i<k} gamma^i r_{t+i},   target y = R_t^(n) + gamma^k Q(s_{t+k})

    with k = n, or fewer at the end of an episode: a terminal state ends every pending
    transition with discount 0, a truncation (time limit) with gamma^k and the last state as
    the bootstrap state (truncation is not termination). n = 1 is plain one-step replay.
    """

    def __init__(self, n: int, gamma: float) -> None:
        if n < 1:
            raise ValueError(f"n must be >= 1, got {n}")
        self.n = n
        self.gamma = gamma
        self._pending: deque[tuple[NDArray[np.float32], int, float]] = deque()

    def push(
        self,
        obs: NDArray[np.float32],
        action: int,
        reward: float,
        next_obs: NDArray[np.float32],
        terminated: bool,
        truncated: bool,
    ) -> list[tuple[NDArray[np.float32], int, float, NDArray[np.float32], float]]:
        """Add one step; returns the transitions (s, a, R, s', discount) now complete."""
        self._pending.append((obs, action, reward))
        out = []
        if terminated or truncated:
            while self._pending:
                out.append(self._emit(next_obs, 0.0 if terminated else None))
        elif len(self._pending) == self.n:
            out.append(self._emit(next_obs, None))
        return out

    def _emit(
        self, bootstrap_obs: NDArray[np.float32], discount: float | None
    ) -> tuple[NDArray[np.float32], int, float, NDArray[np.float32], float]:
        ret = 0.0
        for i, (_, _, r) in enumerate(self._pending):
            ret += self.gamma**i * r
        k = len(self._pending)
        obs, action, _ = self._pending.popleft()
        return obs, action, ret, bootstrap_obs, self.gamma**k if discount is None else discount

    def clear(self) -> None:
        """Drop unfinished transitions (a new episode starts)."""
        self._pending.clear()
