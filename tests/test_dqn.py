import csv

import numpy as np
import pytest
import torch
from torch import nn

from econav.errors import CheckpointError
from econav.training.agent import ALGOS, DQNConfig
from econav.training.checkpoint import policy_from_checkpoint
from econav.training.dqn import td_loss, train
from econav.training.networks import DuelingQNetwork, HadamardAttention, MlpQNetwork
from econav.training.replay import Batch

FAST = {"total_steps": 300, "learning_starts": 100, "buffer_size": 1000, "target_update": 100}


@pytest.mark.parametrize("algo", list(ALGOS))
def test_every_algo_trains_and_checkpoints(tmp_path, algo):
    cfg = DQNConfig(algo=algo, world="desert", **FAST)
    summary = train(cfg, tmp_path, progress=False)
    assert summary["steps"] == 300 and summary["updates"] == (300 - 100) // 2 + 1
    with (tmp_path / "metrics.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert rows and int(rows[-1]["step"]) == 300
    loaded_cfg, net = policy_from_checkpoint(tmp_path / "checkpoint.pt")
    assert loaded_cfg == cfg
    s = ALGOS[algo]
    assert isinstance(net, DuelingQNetwork if s["dueling"] else MlpQNetwork)
    if s["attention"]:
        assert isinstance(net.input_attention, HadamardAttention)


def test_a_resumed_run_equals_an_uninterrupted_one(tmp_path):
    # stopped after learning began (step 100) and a target update (step 200): 400 steps in all
    cfg = DQNConfig(algo="ad-dueling", world="rocky", **{**FAST, "total_steps": 400})
    train(cfg, tmp_path / "straight", progress=False)
    train(cfg, tmp_path / "resumed", progress=False, stop_after=250)  # "interrupted"
    train(cfg, tmp_path / "resumed", progress=False)
    a = torch.load(tmp_path / "straight" / "checkpoint.pt", weights_only=False)
    b = torch.load(tmp_path / "resumed" / "checkpoint.pt", weights_only=False)
    for k, v in a["online"].items():
        torch.testing.assert_close(v, b["online"][k], rtol=0, atol=0)
    assert (tmp_path / "straight" / "metrics.csv").read_text() == (
        tmp_path / "resumed" / "metrics.csv"
    ).read_text()


def test_resuming_with_another_config_is_refused(tmp_path):
    train(DQNConfig(algo="dqn", **FAST), tmp_path, progress=False)
    with pytest.raises(CheckpointError, match="differs in: algo"):
        train(DQNConfig(algo="ddqn", **FAST), tmp_path, progress=False)


class TableQ(nn.Module):
    """Q-values looked up from a table by the first observation entry."""

    def __init__(self, table):
        super().__init__()
        self.table = torch.tensor(table, dtype=torch.float32)

    def forward(self, obs):
        return self.table[obs[:, 0].long()]


def test_double_and_plain_targets():
    batch = Batch(
        obs=np.zeros((1, 8), np.float32),
        actions=np.array([0]),
        rewards=np.array([1.0], np.float32),
        next_obs=np.ones((1, 8), np.float32),
        discounts=np.array([0.99], np.float32),
        indices=np.array([0]),
        weights=np.ones(1, np.float32),
    )
    online = TableQ([[0.0] * 6, [5.0, 1, 1, 1, 1, 1]])  # online prefers action 0 in s'
    target = TableQ([[0.0] * 6, [2.0, 9, 1, 1, 1, 1]])  # target's max is action 1
    _, td_plain = td_loss(DQNConfig(algo="dqn"), online, target, batch)
    _, td_double = td_loss(DQNConfig(algo="ddqn"), online, target, batch)
    assert td_plain[0] == pytest.approx(1 + 0.99 * 9)  # max_a Q_target(s', a)
    assert td_double[0] == pytest.approx(1 + 0.99 * 2)  # Q_target(s', argmax_a Q_online(s', a))
    batch.discounts[:] = 0.0
    _, td_terminal = td_loss(DQNConfig(algo="dqn"), online, target, batch)
    assert td_terminal[0] == pytest.approx(1.0)


def test_config_is_checked():
    with pytest.raises(ValueError, match="unknown algo"):
        DQNConfig(algo="rainbow")
    with pytest.raises(ValueError, match="total_steps"):
        DQNConfig(total_steps=0)
    with pytest.raises(ValueError, match="unknown env settings: bogus"):
        DQNConfig(env={"bogus": 1})


def test_a_corrupt_checkpoint_is_a_clear_error(tmp_path):
    bad = tmp_path / "checkpoint.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="not a readable econav checkpoint"):
        policy_from_checkpoint(bad)
    with pytest.raises(CheckpointError, match="no such checkpoint"):
        policy_from_checkpoint(tmp_path / "missing.pt")


def test_a_run_killed_before_its_first_checkpoint_starts_clean(tmp_path):
    cfg = DQNConfig(algo="dqn", **{**FAST, "checkpoint_every": 10_000, "total_steps": 400})
    (tmp_path / "metrics.csv").write_text("episode,step\n1,50\n2,100\n")  # left by a killed run
    train(cfg, tmp_path, progress=False, stop_after=150)
    train(cfg, tmp_path, progress=False)
    train(cfg, tmp_path, progress=False)  # once more after the end: nothing breaks
    with (tmp_path / "metrics.csv").open() as f:
        rows = list(csv.reader(f))
    assert rows[0][0] == "episode" and sum(r[0] == "episode" for r in rows) == 1
    episodes = [int(r[0]) for r in rows[1:]]
    assert episodes == list(range(1, len(episodes) + 1))


def test_a_run_can_be_extended(tmp_path):
    cfg = DQNConfig(algo="dqn", **FAST)
    train(cfg, tmp_path, progress=False)
    longer = DQNConfig(algo="dqn", **{**FAST, "total_steps": 450})
    summary = train(longer, tmp_path, progress=False)
    assert summary["steps"] == 450
    with (tmp_path / "metrics.csv").open() as f:
        steps = [int(r["step"]) for r in csv.DictReader(f)]
    assert steps == sorted(steps) and steps[-1] == 450
    assert policy_from_checkpoint(tmp_path / "checkpoint.pt")[0].total_steps == 450


def test_in_training_evaluation_keeps_the_best_network(tmp_path):
    cfg = DQNConfig(algo="dqn", **{**FAST, "total_steps": 700, "eval_every": 200, "eval_episodes": 2,
                                   "env": {"t_max": 40}})  # fmt: skip
    train(cfg, tmp_path, progress=False)
    with (tmp_path / "eval.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert len(rows) >= 3 and all(r["episodes"] == "2" for r in rows)
    assert [int(r["step"]) for r in rows] == sorted(int(r["step"]) for r in rows)
    assert rows[0]["best"] == "1"  # the first evaluation is the best so far
    best_cfg, net = policy_from_checkpoint(tmp_path / "best.pt")
    assert best_cfg == cfg and isinstance(net, MlpQNetwork)
    last_best = max(int(r["step"]) for r in rows if r["best"] == "1")
    assert torch.load(tmp_path / "best.pt", weights_only=False)["step"] == last_best
    with pytest.raises(ValueError, match="eval_every"):
        DQNConfig(eval_every=-1)


def fake_evaluations(monkeypatch, figures):
    """Make the in-training evaluations return (success rate, mean energy) from ``figures``."""
    import econav.training.evaluate
    from econav.training.evaluate import EvalResult

    seq = iter(figures)

    def evaluate(policy, world, episodes, seed=0, env_config=None):
        success, energy = next(seq)
        return EvalResult(
            world, episodes, success, 1 - success, {}, energy, 0.0, 10.0, 100.0, 5.0, energy / 5.0
        )

    monkeypatch.setattr(econav.training.evaluate, "evaluate", evaluate)


def test_the_best_network_is_the_highest_success_then_the_lowest_energy(tmp_path, monkeypatch):
    fake_evaluations(monkeypatch, [(0.5, 10.0), (0.5, 9.0), (0.4, 5.0), (1.0, 20.0), (1.0, 25.0), (0.9, 1.0)])
    cfg = DQNConfig(algo="dqn", **{**FAST, "total_steps": 700, "eval_every": 100, "env": {"t_max": 40}})
    train(cfg, tmp_path, progress=False)
    with (tmp_path / "eval.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert [r["best"] for r in rows[:6]] == ["1", "1", "0", "1", "0", "0"]
    best = torch.load(tmp_path / "best.pt", weights_only=False)
    assert best["step"] == int(rows[3]["step"]) and best["eval"]["energy_mean"] == 20.0


def test_a_resumed_run_with_evaluations_equals_an_uninterrupted_one(tmp_path):
    cfg = DQNConfig(algo="dqn", **{**FAST, "total_steps": 800, "eval_every": 120, "eval_episodes": 1,
                                   "checkpoint_every": 100, "env": {"t_max": 40}})  # fmt: skip
    train(cfg, tmp_path / "straight", progress=False)
    run = tmp_path / "resumed"
    train(cfg, run, progress=False, stop_after=300)
    early = (run / "checkpoint.pt").read_bytes()
    train(cfg, run, progress=False, stop_after=600)  # evaluations (and maybe a best.pt) after 300
    (run / "checkpoint.pt").write_bytes(early)  # ... then a crash lost the later checkpoint
    train(cfg, run, progress=False)
    assert (tmp_path / "straight" / "metrics.csv").read_text() == (run / "metrics.csv").read_text()

    def evals(d):  # every column but the wall time
        with (d / "eval.csv").open() as f:
            return [{k: v for k, v in r.items() if k != "wall_s"} for r in csv.DictReader(f)]

    assert evals(tmp_path / "straight") == evals(run) and len(evals(run)) >= 5
    a = torch.load(tmp_path / "straight" / "best.pt", weights_only=False)
    b = torch.load(run / "best.pt", weights_only=False)
    assert a["step"] == b["step"]
    for k, v in a["online"].items():
        torch.testing.assert_close(v, b["online"][k], rtol=0, atol=0)


def test_a_fresh_run_drops_the_evaluations_of_a_run_that_died_before_its_first_checkpoint(tmp_path):
    (tmp_path / "eval.csv").write_text("step,wall_s\n999,1.0\n12")  # a dead run's, cut off mid-line
    (tmp_path / "best.pt").write_bytes(b"not a network")
    cfg = DQNConfig(algo="dqn", **{**FAST, "eval_every": 100, "eval_episodes": 1, "env": {"t_max": 40}})
    train(cfg, tmp_path, progress=False)
    with (tmp_path / "eval.csv").open() as f:
        steps = [int(r["step"]) for r in csv.DictReader(f)]
    assert steps and steps == sorted(steps) and max(steps) <= 300
    assert policy_from_checkpoint(tmp_path / "best.pt")[0] == cfg


def test_the_checkpoint_keeps_its_layout(tmp_path):
    # checkpoints already written load: the same keys, in the same order
    train(DQNConfig(algo="per-dueling", **FAST), tmp_path, progress=False, stop_after=150)
    payload = torch.load(tmp_path / "checkpoint.pt", weights_only=False)
    assert list(payload) == ["config", "online", "target", "optimizer", "buffer", "state", "torch_rng"]
    assert list(payload["buffer"]) == ["obs", "next_obs", "actions", "rewards", "discounts", "next_index",
                                       "priorities", "max_priority", "rng"]  # fmt: skip
    assert list(payload["state"]) == ["step", "episode", "updates", "wall_s", "recent", "last_eval",
                                      "best_payload"]  # fmt: skip
    assert len(payload["buffer"]["priorities"]) == len(payload["buffer"]["actions"]) >= 150
