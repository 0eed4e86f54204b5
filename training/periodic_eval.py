"""The greedy evaluations taken during a training run (``DQNConfig.eval_every``) and their files:
eval.csv, one row per evaluation, and best.pt, the network that scored best so far.

An evaluation plays ``eval_episodes`` greedy episodes from the world's default start
(:func:`econav.training.evaluate.evaluate`, reset seeds from EVAL_SEED). Scores order by success
rate, then by the lower mean energy; SB3's EvalCallback keeps its best model the same way.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Any

from torch import nn

from econav.training.agent import DQNConfig, greedy_action
from econav.training.checkpoint import BEST, TrainState, best_payload, save_best, truncate_csv
from econav.training.env import EnvConfig

EVALS = "eval.csv"
EVAL_COLUMNS = (
    "step", "wall_s", "episodes", "success_rate", "collision_rate", "energy_mean", "energy_ratio", "best",
)  # fmt: skip
EVAL_SEED = 1_000_000
"""First reset seed of the in-training evaluations (``econav evaluate`` starts at 0)."""


class PeriodicEval:
    """The evaluations of the run of ``cfg`` in folder ``out``.

    What a resumed run needs of them (the step of the last one, best.pt's content) is kept in
    the run's :class:`TrainState`, so it is saved with the checkpoint.
    """

    def __init__(self, cfg: DQNConfig, out: Path) -> None:
        self.cfg = cfg
        self.out = out

    def start(self, resumed: TrainState | None) -> None:
        """Bring eval.csv and best.pt in line with the state the run starts from.

        Resuming (``resumed`` is the checkpoint's state): the rows after its step go, and
        best.pt is the one it kept (a best.pt written after the checkpoint is undone). A fresh
        run (None): both go (what a run that died before its first checkpoint evaluated).
        """
        if resumed is None:
            (self.out / EVALS).unlink(missing_ok=True)
            (self.out / BEST).unlink(missing_ok=True)
            return
        truncate_csv(self.out / EVALS, EVAL_COLUMNS, resumed.step)
        if resumed.best_payload is not None:
            save_best(self.out, resumed.best_payload)
        else:
            (self.out / BEST).unlink(missing_ok=True)

    def due(self, state: TrainState) -> bool:
        """Whether eval_every steps have passed since the last evaluation (never if eval_every is 0)."""
        return bool(self.cfg.eval_every) and state.step - state.last_eval >= self.cfg.eval_every

    def evaluate(self, online: nn.Module, state: TrainState, wall_s: float) -> None:
        """Evaluate ``online``'s greedy policy at ``state.step``: a row of eval.csv, and best.pt
        (and ``state.best_payload``) if it scores best so far. ``wall_s``: the run's wall time
        so far [s], evaluations included."""
        from econav.training.evaluate import evaluate

        cfg = self.cfg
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
            state.best_payload = best_payload(cfg, online, state.step, figures)
            save_best(self.out, state.best_payload)
        state.last_eval = state.step
        path = self.out / EVALS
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
