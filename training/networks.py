"""Q-networks: the plain MLP of DQN, the dueling network, and the paper's Hadamard attention.

Multi-head feature attention (paper Eqs 21-24), for an input x in R^d:

    Q = W_Q x,  K = W_K x,  V = W_V x,         Q, K, V in R^{d_attn}             (Eq 21)
    split into h heads of d_h = d_attn / h:    Q_i, K_i, V_i in R^{d_h}          (Eq 22)
    a_i = softmax(Q_i (.) K_i / sqrt(d_h)),    z_i = a_i (.) V_i                  (Eq 23)
    z = concat(z_1..z_h),                      x' = LayerNorm(W_O z + x)          (Eq 24)

(.) is the element-wise (Hadamard) product; the softmax runs over the d_h features of each
head, so every head spreads a unit of attention over its features. Dueling aggregation:

    Q(s, a) = V(s) + (A(s, a) - mean_a' A(s, a'))                                  (Eq 2)

AD-Dueling applies attention to the input state and inside both dueling branches.
"""

from __future__ import annotations

import math

import torch
from torch import nn


class HadamardAttention(nn.Module):
    """Eqs 21-24: per-head, per-feature attention with a residual connection and LayerNorm."""

    def __init__(self, d_in: int, d_attn: int, heads: int) -> None:
        super().__init__()
        if d_attn % heads:
            raise ValueError(f"d_attn ({d_attn}) must be divisible by heads ({heads})")
        self.heads = heads
        self.d_head = d_attn // heads
        self.w_q = nn.Linear(d_in, d_attn, bias=False)
        self.w_k = nn.Linear(d_in, d_attn, bias=False)
        self.w_v = nn.Linear(d_in, d_attn, bias=False)
        self.w_o = nn.Linear(d_attn, d_in)
        self.norm = nn.LayerNorm(d_in)

    def weights(self, x: torch.Tensor) -> torch.Tensor:
        """The attention weights a_i, shape (batch, heads, d_head); each head's row sums to 1."""
        b = x.shape[0]
        q = self.w_q(x).view(b, self.heads, self.d_head)  # Eqs 21, 22
        k = self.w_k(x).view(b, self.heads, self.d_head)
        return torch.softmax(q * k / math.sqrt(self.d_head), dim=-1)  # Eq 23, over the head's features

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b = x.shape[0]
        v = self.w_v(x).view(b, self.heads, self.d_head)
        z = (self.weights(x) * v).reshape(b, self.heads * self.d_head)  # Eq 23, concat of Eq 24
        out: torch.Tensor = self.norm(self.w_o(z) + x)  # Eq 24
        return out


class MlpQNetwork(nn.Module):
    """DQN / Double DQN: state -> hidden -> hidden -> Q for each action."""

    def __init__(self, obs_size: int, n_actions: int, hidden: int = 128) -> None:
        super().__init__()
        self.net = nn.Sequential(
            nn.Linear(obs_size, hidden),
            nn.ReLU(),
            nn.Linear(hidden, hidden),
            nn.ReLU(),
            nn.Linear(hidden, n_actions),
        )

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        q: torch.Tensor = self.net(obs)
        return q


class DuelingQNetwork(nn.Module):
    """Dueling network (Eq 2), optionally with attention at the input and in both branches."""

    def __init__(
        self,
        obs_size: int,
        n_actions: int,
        hidden: int = 128,
        attention: bool = False,
        d_attn: int = 32,
        heads: int = 4,
        branch_d_attn: int = 128,
    ) -> None:
        super().__init__()
        self.attention = attention
        self.input_attention: nn.Module = (
            HadamardAttention(obs_size, d_attn, heads) if attention else nn.Identity()
        )
        self.trunk = nn.Sequential(
            nn.Linear(obs_size, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU()
        )

        def branch(out: int) -> nn.Sequential:
            layers: list[nn.Module] = [HadamardAttention(hidden, branch_d_attn, heads)] if attention else []
            head = [nn.Linear(hidden, hidden // 2), nn.ReLU(), nn.Linear(hidden // 2, out)]
            return nn.Sequential(*layers, *head)

        self.value = branch(1)
        self.advantage = branch(n_actions)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        h = self.trunk(self.input_attention(obs))
        v = self.value(h)
        a = self.advantage(h)
        q: torch.Tensor = v + (a - a.mean(dim=1, keepdim=True))  # Eq 2
        return q


def make_network(
    obs_size: int, n_actions: int, dueling: bool, attention: bool, hidden: int, d_attn: int, heads: int
) -> nn.Module:
    """The Q-network of one algorithm variant."""
    if attention and not dueling:
        raise ValueError("attention is defined on the dueling network (paper Fig. 2)")
    if not dueling:
        return MlpQNetwork(obs_size, n_actions, hidden)
    return DuelingQNetwork(obs_size, n_actions, hidden, attention, d_attn, heads, branch_d_attn=hidden)
