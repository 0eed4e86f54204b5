"""The energy-dominant multi-objective reward (paper Eqs 13-20).

    R_t = r_e + r_g + r_d + r_p + r_s + r_t + r_o                               (Eq 20)

    r_e = -lambda_e * normalise(E)                                              (Eq 13)
    r_g = +1000 on reaching the goal, -500 on a collision (task failure)        (Eq 14)
    r_d = M * (1 - exp(-k / D_t))  if D_t < D_alpha,   -D_t / 10 otherwise      (Eq 15)
    r_p = -lambda_p * max(0, (l_current - l_optimal) / l_optimal)               (Eq 16)
    r_s = -1.0 on an abrupt action switch, +0.5 when smooth                     (Eq 17)
    r_t = lambda_t * (1 - t / t_max)                                            (Eq 18)
    r_o = -lambda_o  if max_i(d_i) > theta_o                                    (Eq 19)

Choices where the paper is silent, each a field of :class:`RewardConfig`:

* normalise(E) = min(E / E_ref, 1) with E_ref the ECEM energy of one full-speed decision step
  up a 45 degree slope (eta_us * v_max * r_wheel * dt), so r_e lies in [-lambda_e, 0].
* M = 2, k = 1 m, D_alpha = 2 m.
* r_t is paid once, on the step that reaches the goal. Paid every step, lambda_t * (1 - t/t_max)
  is positive and sums to ~lambda_t * t_max / 2 over a timed-out episode, which rewards
  dawdling - the opposite of the paper's stated intent ("reach the goal as soon as possible").
* Tipping over and leaving the world end the episode as failures with the collision reward.
* Optional, never the default: ``path_penalty="increment"`` pays Eq 16 as its increase per
  step, -lambda_p * (excess_t - excess_{t-1}), so an episode's r_p sums to the penalty of its
  final path once. Paid every step as written, r_p grows with every metre of detour and
  makes ending a lost episode early (a collision) the best move (docs/design-notes.md).
* Optional, never the default: ``progress_weight`` > 0 adds a potential-based shaping term
  r_prog = progress_weight * (gamma_s * Phi_t - Phi_{t-1}) (Ng et al. 1999: with gamma_s the
  agent's discount it leaves the optimal policy unchanged), Phi = -D_t or minus the oracle's
  cost to go, for the learning difficulty recorded in docs/design-notes.md.
* Proximity d_i is the normalised distance reading of :func:`econav.controller.state.proximity`
  (1 = touching); theta_o = 0.75, i.e. an obstacle nearer than about 0.5 m.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

from econav.controller.actions import V_MAX
from econav.controller.energy import ETA_US
from econav.firmware_sim.rover import PIONEER_3AT
from econav.protocol.timing import DECISION_DT
from econav.tomlfile import check_choice, check_range


@dataclass(frozen=True)
class RewardConfig:
    """Weights and constants of Eqs 13-20."""

    lambda_e: float = 50.0
    """Energy weight lambda_e (paper)."""
    energy_ref: float = ETA_US * V_MAX * PIONEER_3AT.wheel_radius * DECISION_DT
    """E_ref of normalise(E) = min(E / E_ref, 1) [u] (1.65 u)."""
    goal: float = 1000.0
    """r_g on reaching the goal (paper)."""
    collision: float = -500.0
    """r_g on a collision, tipping over or leaving the world (paper: collision)."""
    m: float = 2.0
    """M, reward amplification of r_d near the goal."""
    k: float = 1.0
    """k, growth factor of r_d [m]."""
    d_alpha: float = 2.0
    """D_alpha, proximity threshold of r_d [m]."""
    far_scale: float = 10.0
    """Divisor of D_t in r_d far from the goal [m] (paper: 10)."""
    lambda_p: float = 10.0
    """Path-length weight lambda_p (paper)."""
    abrupt: float = -1.0
    """r_s on an abrupt action switch (paper)."""
    smooth: float = 0.5
    """r_s on a smooth action sequence (paper)."""
    lambda_t: float = 5.0
    """Time weight lambda_t (paper)."""
    lambda_o: float = 0.5
    """Obstacle-proximity weight lambda_o (paper)."""
    theta_o: float = 0.75
    """theta_o, proximity above which r_o applies [-]."""
    path_penalty: str = "per_step"
    """How Eq 16 is paid: "per_step" (the paper, literally) or "increment" (its change per step)."""
    progress_weight: float = 0.0
    """Not in the paper: weight of the potential-based progress term; 0 = off."""
    progress_potential: str = "distance"
    """Potential of the progress term: "distance" (Phi = -D_t [m]) or "oracle" (Phi = minus the
    oracle's cost to go, E + oracle_length_cost * D along the cheapest route [u],
    :func:`econav.training.oracle.cost_to_go`)."""
    oracle_length_cost: float = 0.1
    """Price of distance in the oracle potential, E + oracle_length_cost * D [u/m]."""
    oracle_clearance_m: float = 0.0
    """Clearance the oracle potential asks for around obstacles [m] (0 = none;
    :func:`econav.training.oracle.cost_to_go`)."""
    oracle_clearance_cost: float = 0.0
    """Price of a metre driven right at an obstacle's grown edge in the oracle potential [u/m],
    falling linearly to 0 at oracle_clearance_m."""
    shaping_gamma: float = 1.0
    """gamma of the shaping term F = gamma * Phi(s') - Phi(s); set it to the agent's discount."""

    def __post_init__(self) -> None:
        for name in ("energy_ref", "far_scale"):
            check_range(getattr(self, name), name, 0, lo_open=True)
        check_range(self.shaping_gamma, "shaping_gamma", 0, 1, lo_open=True)
        check_range(self.theta_o, "theta_o", 0, 1)
        for name in ("lambda_e", "lambda_p", "lambda_t", "lambda_o", "k", "d_alpha", "progress_weight",
                     "oracle_length_cost", "oracle_clearance_m", "oracle_clearance_cost"):  # fmt: skip
            check_range(getattr(self, name), name, 0)
        for name in ("goal", "collision", "m", "abrupt", "smooth"):
            check_range(getattr(self, name), name)
        check_choice(self.path_penalty, "path_penalty", ("per_step", "increment"))
        check_choice(self.progress_potential, "progress_potential", ("distance", "oracle"))

    def as_dict(self) -> dict[str, float]:
        return asdict(self)


def reward_terms(
    cfg: RewardConfig,
    *,
    energy: float,
    goal_dist: float,
    path_length: float,
    optimal_length: float,
    abrupt: bool,
    step: int,
    t_max: int,
    max_proximity: float,
    reached: bool,
    failed: bool,
    previous_goal_dist: float | None = None,
    previous_path_length: float | None = None,
    potential: float | None = None,
    previous_potential: float | None = None,
) -> dict[str, float]:
    """The seven terms of Eq 20 for one step; their sum is the reward.

    Args:
        energy: this step's ECEM energy E [u].
        goal_dist: D_t, planar distance to the goal after the step [m].
        path_length: l_current, distance driven so far [m].
        optimal_length: l_optimal, straight-line start-goal distance [m] (> 0).
        abrupt: the action switched abruptly (:func:`econav.controller.actions.is_abrupt_switch`).
        step: t, steps taken including this one.
        t_max: the episode's step limit.
        max_proximity: largest normalised distance reading, in [0, 1].
        reached: the goal was reached on this step.
        failed: the episode failed on this step (collision, tipped, left the world).
        previous_goal_dist: D_{t-1} [m], for the optional progress term.
        previous_path_length: l_{t-1} [m], for ``path_penalty="increment"``.
        potential, previous_potential: Phi_t and Phi_{t-1} of the progress term; default -D_t, -D_{t-1}.
    """
    if cfg.progress_potential not in ("distance", "oracle"):
        raise ValueError(f"progress_potential must be 'distance' or 'oracle', got {cfg.progress_potential!r}")
    if cfg.path_penalty not in ("per_step", "increment"):
        raise ValueError(f"path_penalty must be 'per_step' or 'increment', got {cfg.path_penalty!r}")
    r_e = -cfg.lambda_e * min(max(energy, 0.0) / cfg.energy_ref, 1.0)
    r_g = cfg.goal if reached else (cfg.collision if failed else 0.0)
    if goal_dist < cfg.d_alpha:
        r_d = cfg.m * (1.0 - math.exp(-cfg.k / max(goal_dist, 1e-6)))
    else:
        r_d = -goal_dist / cfg.far_scale
    r_p = -cfg.lambda_p * max(0.0, (path_length - optimal_length) / optimal_length)
    if cfg.path_penalty == "increment" and previous_path_length is not None:
        r_p -= -cfg.lambda_p * max(0.0, (previous_path_length - optimal_length) / optimal_length)
    r_s = cfg.abrupt if abrupt else cfg.smooth
    r_t = cfg.lambda_t * (1.0 - step / t_max) if reached else 0.0
    r_o = -cfg.lambda_o if max_proximity > cfg.theta_o else 0.0
    terms = {"r_e": r_e, "r_g": r_g, "r_d": r_d, "r_p": r_p, "r_s": r_s, "r_t": r_t, "r_o": r_o}
    if cfg.progress_weight and previous_goal_dist is not None:
        phi = -goal_dist if potential is None else potential
        phi_prev = -previous_goal_dist if previous_potential is None else previous_potential
        # Phi of the goal is 0 (the field is 0 there anyway). A failure keeps the Phi of where it
        # happened: zeroing it would pay out the whole remaining potential at the crash, which
        # with shaping_gamma = 1 != gamma makes crashing early the best move (measured: forest)
        phi = 0.0 if reached else phi
        terms["r_prog"] = cfg.progress_weight * (cfg.shaping_gamma * phi - phi_prev)
    return terms
