"""A training run's files of record: checkpoint.pt (everything a resumed run needs) and best.pt
(the best network of the in-training evaluations), both torch pickles written atomically.

checkpoint.pt holds

| key          | content                                                                   |
|--------------|---------------------------------------------------------------------------|
| config       | :meth:`DQNConfig.to_dict`                                                 |
| online       | the online Q-network's state_dict                                         |
| target       | the target Q-network's state_dict                                         |
| optimizer    | Adam's state_dict                                                         |
| buffer       | :meth:`econav.training.replay.ReplayBuffer.state_dict` (its rng included) |
| state        | the fields of :class:`TrainState`                                         |
| torch_rng    | ``torch.get_rng_state()``                                                 |

best.pt holds config, online, step and eval (the figures that made it the best). Both load
with :func:`policy_from_checkpoint`.

A run resumes only from a checkpoint of the same config; a larger (or not smaller than done)
``total_steps`` extends the run, and a field the checkpoint lacks takes its default.
"""

from __future__ import annotations

import csv
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from torch import nn

from econav.controller.route import GOAL_OBS_SIZE
from econav.controller.state import OBS_SIZE
from econav.errors import CheckpointError
from econav.training.agent import DQNConfig, build
from econav.training.replay import ReplayBuffer

CHECKPOINT = "checkpoint.pt"
BEST = "best.pt"


@dataclass
class TrainState:
    """Everything a resumed run needs beyond the networks, the optimiser and the replay buffer."""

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


def save_checkpoint(
    path: Path,
    cfg: DQNConfig,
    online: nn.Module,
    target: nn.Module,
    optimizer: torch.optim.Optimizer,
    buffer: ReplayBuffer,
    state: TrainState,
) -> None:
    """Write checkpoint.pt at ``path`` (a temporary file, then renamed: never half-written)."""
    payload = {
        "config": cfg.to_dict(),
        "online": online.state_dict(),
        "target": target.state_dict(),
        "optimizer": optimizer.state_dict(),
        "buffer": buffer.state_dict(),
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
    _save_atomically(payload, path, path.with_suffix(".tmp"))


def load_checkpoint(path: str | Path) -> dict[str, Any]:
    """Read a checkpoint.pt or best.pt; raises CheckpointError with the reason."""
    try:
        payload = torch.load(Path(path), map_location="cpu", weights_only=False)
    except FileNotFoundError:
        raise CheckpointError(f"{path}: no such checkpoint") from None
    except Exception as e:
        raise CheckpointError(f"{path}: not a readable econav checkpoint ({type(e).__name__}: {e})") from e
    if not isinstance(payload, dict) or "config" not in payload or "online" not in payload:
        raise CheckpointError(f"{path}: not an econav checkpoint (no config or network)")
    return payload


def restore_checkpoint(
    path: Path,
    cfg: DQNConfig,
    online: nn.Module,
    target: nn.Module,
    optimizer: torch.optim.Optimizer,
    buffer: ReplayBuffer,
) -> TrainState:
    """Load checkpoint.pt into a freshly built run of ``cfg``; returns its TrainState.

    Raises CheckpointError if the file is unreadable or belongs to another run: its config
    differs from ``cfg`` in anything but a ``total_steps`` no smaller than the steps done.
    """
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
    buffer.load_state_dict(payload["buffer"])
    torch.set_rng_state(payload["torch_rng"])
    s = payload["state"]
    state = TrainState(s["step"], s["episode"], s["updates"], s["wall_s"])
    state.recent.extend(s["recent"])
    state.last_eval, state.best_payload = s.get("last_eval", 0), s.get("best_payload")
    return state


def best_payload(cfg: DQNConfig, online: nn.Module, step: int, figures: dict[str, Any]) -> dict[str, Any]:
    """best.pt's content: the config, a copy of the online network's weights, the step, and the
    evaluation ``figures`` that made it the best."""
    weights = {k: v.detach().clone() for k, v in online.state_dict().items()}
    return {"config": cfg.to_dict(), "online": weights, "step": step, "eval": figures}


def save_best(out: Path, payload: dict[str, Any]) -> None:
    """Write ``payload`` (:func:`best_payload`) as ``out``/best.pt, atomically."""
    _save_atomically(payload, out / BEST, out / (BEST + ".tmp"))


def policy_from_checkpoint(path: str | Path) -> tuple[DQNConfig, nn.Module]:
    """The config and the online Q-network of a checkpoint.pt or best.pt, in eval mode; a
    goal-conditioned network file (:func:`econav.training.goal_dqn.save_network`) reads the
    goal-conditioned state."""
    payload = load_checkpoint(path)
    try:
        cfg = DQNConfig(**payload["config"])
    except (TypeError, ValueError) as e:
        raise CheckpointError(f"{path}: its config is not this econav's ({e})") from None
    online, _ = build(cfg, GOAL_OBS_SIZE if "goal_config" in payload else OBS_SIZE)
    try:
        online.load_state_dict(payload["online"])
    except (RuntimeError, TypeError) as e:
        raise CheckpointError(f"{path}: its network does not fit its config ({e})") from None
    online.eval()
    return cfg, online


def truncate_csv(path: Path, columns: tuple[str, ...], last: int) -> None:
    """Keep the rows of a run's CSV whose first column (episode or step) is at most ``last``:
    what was logged after the checkpoint a run resumes from goes (so does a line cut off)."""
    if not path.exists():
        return
    with path.open(newline="") as f:
        rows = list(csv.reader(f))
    body = [r for r in rows if r and r[0].isdigit() and int(r[0]) <= last]
    with path.open("w", newline="") as f:
        csv.writer(f).writerows([list(columns), *body])


def _save_atomically(payload: dict[str, Any], path: Path, tmp: Path) -> None:
    torch.save(payload, tmp)
    tmp.replace(path)
