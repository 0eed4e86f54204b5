"""Training a goal-conditioned DQN-family policy on a pool of worlds, with env workers.

The agent, its variants, the TD loss and the replay buffers are the paper loop's
(:mod:`econav.training.dqn`, :mod:`econav.training.agent`); what differs is the task
(:class:`econav.training.goal_env.GoalEnv`: random start/goal pairs on TRAIN_SEEDS worlds of
every kind, rewarded on metered battery energy) and the stepping: ``envs`` worker processes
(gymnasium's AsyncVectorEnv) step one env each while the learner updates, so both cores work.
Each worker's experience goes through its own n-step accumulator.

With ``demo_steps`` the run starts as DQfD does (Hester et al. 2018): the pure-pursuit tracker
(true pose) drives that many steps, its transitions fill the replay buffer and its (state,
action) pairs a demonstration set; ``pretrain_updates`` updates then learn from them alone
(TD loss plus the large-margin loss that makes the tracker's action the greedy one), and every
later update adds the margin loss over a demonstration batch, so the TD loss (battery energy)
can move the policy off the tracker's choices only where they cost more.

Greedy evaluations every ``eval_every`` steps drive ``eval_pairs`` pairs of the training worlds
that training never starts from (bank indices past ``pairs_per_world``); the network with the
best success rate (ties: the lower mean battery energy) is kept as best.pt. Worlds outside the
pool (HELD_OUT_SEEDS) are for judging only (``econav evaluate --world-seeds``).

Output folder: ``config.json``, ``metrics.csv`` (one row per episode), ``eval.csv``,
``last.pt`` and ``best.pt`` (:func:`save_network`), ``summary.json`` (env steps per second of the
whole run among its figures).
"""

from __future__ import annotations

import csv
import json
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium.vector import AutoresetMode
from torch import nn

from econav.controller.actions import N_ACTIONS
from econav.controller.recovery import RecoveryConfig
from econav.controller.route import GOAL_OBS_NAMES, GOAL_OBS_SIZE
from econav.firmware_sim.worldgen import KINDS
from econav.jsonout import dumps as json_dumps
from econav.tomlfile import SCHEMA, check_range
from econav.training.agent import DQNConfig, build, greedy_action
from econav.training.dqn import epsilon, td_loss
from econav.training.goal_env import GoalEnv, GoalReward
from econav.training.goal_pairs import GoalPair, bank, train_worlds
from econav.training.replay import NStepAccumulator, PrioritizedReplayBuffer, ReplayBuffer, beta_schedule

GOAL_CONFIG = "goal_config"
"""The key of a network file's goal-task config (absent from the paper loop's checkpoints)."""
GOAL_AGENT_DEFAULTS: dict[str, Any] = {"reward_scale": 1.0, "gamma": 0.98, "n_step": 5}
"""DQNConfig fields whose goal-task default differs from the paper task's: rewards here are a few
units per episode, not +1000."""


@dataclass(frozen=True)
class GoalTrainConfig:
    """One goal-conditioned training run."""

    agent: dict[str, Any] = field(default_factory=dict, metadata={SCHEMA: DQNConfig})
    """DQNConfig fields (algo, seed, total_steps, lr, ...); its world fields are unused."""
    kinds: tuple[str, ...] = KINDS
    """World kinds of the pool."""
    worlds_per_kind: int = 20
    """TRAIN_SEEDS per kind in the pool."""
    pairs_per_world: int = 10
    """Training pairs per world."""
    episodes_per_world: int = 4
    """Episodes on one world before a worker moves to another."""
    envs: int = 2
    """Env worker processes."""
    expert_share: float = 0.5
    """Share of the exploratory (epsilon) actions taken from the pure-pursuit tracker on the route
    (``info["expert_action"]``, computed from the true pose) instead of uniformly at random: guided
    exploration, so that the replay buffer holds drives that reach goals from the start, as
    demonstrations do in DQfD (Hester et al. 2018). The policy still acts on its observation
    alone, and greedy evaluation never sees the tracker."""
    demo_steps: int = 0
    """Env steps driven by the pure-pursuit tracker alone before the agent acts (DQfD's
    demonstrations, Hester et al. 2018): their transitions go to the replay buffer, and their
    (state, tracker action) pairs to a demonstration set for the margin loss."""
    pretrain_updates: int = 0
    """Updates on the demonstrations (TD and margin loss) before the agent acts."""
    margin: float = 0.8
    """DQfD's large margin l(a_E, a) for every action a but the demonstrator's."""
    margin_weight: float = 1.0
    """Weight of the margin loss  max_a[Q(s, a) + l(a_E, a)] - Q(s, a_E)  over a demonstration
    batch, added to every TD update (0: none)."""
    eval_every: int = 25_000
    """Steps between greedy evaluations (0: none)."""
    eval_pairs: int = 2
    """Evaluation pairs per world (bank indices past pairs_per_world), on the first world of each kind."""
    eval_worlds_per_kind: int = 4
    """Training worlds per kind the evaluation drives on."""
    reward: dict[str, Any] = field(default_factory=dict, metadata={SCHEMA: GoalReward})
    """Overrides of GoalReward."""
    bank_cache: str = "runs/goal-pairs"
    """Folder of the cached pair banks."""
    recovery: bool = True
    """Drive a stuck rover free as the controller does (:mod:`econav.controller.recovery`), in
    the training and evaluation envs: the replay buffer holds the action the env drove."""
    guard: bool = True
    """Replace an action that would drive into a mapped obstacle with a spin, as the
    controller's collision guard does (:mod:`econav.controller.guard`), in the training and
    evaluation envs (the replay buffer holds the action driven)."""

    def __post_init__(self) -> None:
        for k in self.kinds:
            if k not in KINDS:
                raise ValueError(f"kinds: unknown world kind {k!r}; choose from {', '.join(KINDS)}")
        for name in ("worlds_per_kind", "pairs_per_world", "episodes_per_world", "envs", "eval_pairs"):
            check_range(getattr(self, name), name, 1)
        check_range(self.eval_every, "eval_every", 0)
        check_range(self.expert_share, "expert_share", 0, 1)
        for name in ("demo_steps", "pretrain_updates"):
            check_range(getattr(self, name), name, 0)
        for name in ("margin", "margin_weight"):
            check_range(getattr(self, name), name, 0)
        check_range(self.eval_worlds_per_kind, "eval_worlds_per_kind", 1, self.worlds_per_kind)
        self.dqn()  # refuses bad agent fields
        GoalReward(**self.reward)

    def dqn(self) -> DQNConfig:
        return DQNConfig(**{**GOAL_AGENT_DEFAULTS, **self.agent})

    def to_dict(self) -> dict[str, Any]:
        """The fields as JSON has them (tuples as lists), as the policy metadata stores them."""
        out: dict[str, Any] = json.loads(json.dumps(asdict(self)))
        return out


def _make_env(
    pairs: dict[tuple[str, int], list[GoalPair]],
    episodes_per_world: int,
    reward: GoalReward,
    recovery: RecoveryConfig | None,
    guard: bool,
) -> Any:
    def make() -> GoalEnv:
        return GoalEnv(pairs, episodes_per_world, reward=reward, recovery=recovery, guard=guard)

    return make


def save_network(path: Path, cfg: GoalTrainConfig, net: nn.Module, step: int) -> None:
    """A network file, read as a checkpoint (:func:`econav.training.checkpoint.policy_from_checkpoint`)
    and exported as a goal-conditioned policy: the agent config, the goal-task config, the state
    layout, the step and the online weights (written to a temporary name, then renamed)."""
    payload = {
        "config": cfg.dqn().to_dict(),
        GOAL_CONFIG: cfg.to_dict(),
        "obs_names": list(GOAL_OBS_NAMES),
        "step": step,
        "online": net.state_dict(),
    }
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(payload, tmp)
    tmp.replace(path)


def evaluate_pairs(
    net: nn.Module, env: GoalEnv, pairs: list[tuple[tuple[str, int], int]], seed: int = 0
) -> list[dict[str, Any]]:
    """Greedy drives of ``net`` from each (world, pair index); the final info of each."""
    out = []
    for n, (world, i) in enumerate(pairs):
        obs, info = env.reset(seed=seed + n, options={"world": world, "pair": i})
        done = False
        while not done:
            obs, _, term, trunc, info = env.step(greedy_action(net, obs))
            done = term or trunc
        out.append(info)
    return out


def margin_loss(net: nn.Module, obs: np.ndarray, expert: np.ndarray, margin: float) -> torch.Tensor:
    """DQfD's supervised loss over demonstration states: mean of
    max_a[Q(s, a) + margin * (a != a_E)] - Q(s, a_E)."""
    q = net(torch.from_numpy(obs))
    a = torch.from_numpy(expert).long().unsqueeze(1)
    bonus = torch.full_like(q, margin).scatter(1, a, 0.0)
    loss: torch.Tensor = ((q + bonus).max(dim=1).values - q.gather(1, a).squeeze(1)).mean()
    return loss


def train_goal(cfg: GoalTrainConfig, out_dir: str | Path, progress: bool = True) -> dict[str, Any]:
    """Train a goal-conditioned policy into ``out_dir``; returns the summary (also summary.json)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / "config.json").write_text(json_dumps(cfg.to_dict(), indent=2))
    dqn = cfg.dqn()
    torch.set_num_threads(1)
    worlds = train_worlds(cfg.kinds, cfg.worlds_per_kind)
    n_bank = cfg.pairs_per_world + cfg.eval_pairs
    pairs = bank(worlds, n_bank, cfg.bank_cache, jobs=cfg.envs)
    train_pairs = {k: v[: cfg.pairs_per_world] for k, v in pairs.items()}
    reward = GoalReward(**cfg.reward)
    eval_worlds = [w for k in cfg.kinds for w in [x for x in worlds if x[0] == k][: cfg.eval_worlds_per_kind]]
    eval_list = [(w, cfg.pairs_per_world + i) for w in eval_worlds for i in range(cfg.eval_pairs)]
    recovery = RecoveryConfig() if cfg.recovery else None
    eval_env = GoalEnv({w: pairs[w] for w in eval_worlds}, reward=reward, recovery=recovery, guard=cfg.guard)

    online, target = build(dqn, GOAL_OBS_SIZE)
    optimizer = torch.optim.Adam(online.parameters(), lr=dqn.lr)
    rng = np.random.default_rng(dqn.seed)
    buffer: ReplayBuffer
    if dqn.switches["prioritized"]:
        buffer = PrioritizedReplayBuffer(dqn.buffer_size, GOAL_OBS_SIZE, rng, dqn.per_alpha, dqn.per_eps)
    else:
        buffer = ReplayBuffer(dqn.buffer_size, GOAL_OBS_SIZE, rng)
    envs = gym.vector.AsyncVectorEnv(
        [
            _make_env(train_pairs, cfg.episodes_per_world, reward, recovery, cfg.guard)
            for _ in range(cfg.envs)
        ],
        autoreset_mode=AutoresetMode.SAME_STEP,
    )
    accumulators = [NStepAccumulator(dqn.n_step, dqn.gamma) for _ in range(cfg.envs)]
    metrics = (out / "metrics.csv").open("w", newline="")
    mw = csv.writer(metrics)
    mw.writerow(
        ["episode", "step", "world", "pair", "outcome", "return", "steps", "battery_j", "energy", "epsilon"]
    )
    evals = (out / "eval.csv").open("w", newline="")
    ew = csv.writer(evals)
    ew.writerow(["step", "wall_s", "success", "collisions", "battery_mean_j", "outcomes"])
    best: tuple[float, float] | None = None
    step = updates = episodes = 0
    demo_obs = np.zeros((cfg.demo_steps + cfg.envs, GOAL_OBS_SIZE), np.float32)
    demo_act = np.zeros(cfg.demo_steps + cfg.envs, np.int64)
    n_demo = 0

    def update(step: int) -> None:
        nonlocal updates
        batch = buffer.sample(dqn.batch_size, beta_schedule(step, dqn.per_beta0, dqn.total_steps))
        loss, td = td_loss(dqn, online, target, batch)
        if n_demo and cfg.margin_weight:
            idx = rng.integers(0, n_demo, dqn.batch_size)
            loss = loss + cfg.margin_weight * margin_loss(online, demo_obs[idx], demo_act[idx], cfg.margin)
        optimizer.zero_grad()
        loss.backward()  # type: ignore[no-untyped-call]  # torch leaves it unannotated
        nn.utils.clip_grad_norm_(online.parameters(), dqn.max_grad_norm)
        optimizer.step()
        buffer.update_priorities(batch.indices, td)
        updates += 1
        if updates % max(1, dqn.target_update // dqn.train_freq) == 0:
            target.load_state_dict(online.state_dict())

    returns = np.zeros(cfg.envs)
    next_eval = cfg.eval_every or None
    start = time.monotonic()
    learn_s = 0.0
    from tqdm import tqdm  # type: ignore[import-untyped]  # tqdm ships no annotations

    bar = tqdm(total=dqn.total_steps, disable=not progress, unit="step", dynamic_ncols=True)
    try:
        obs, infos = envs.reset(seed=dqn.seed)
        pretrained = cfg.demo_steps == 0
        while step < dqn.total_steps:
            expert = np.asarray(infos["expert_action"])
            demonstrating = step < cfg.demo_steps
            eps = epsilon(dqn, step)
            if not demonstrating and not pretrained:  # DQfD pre-training on the demonstrations
                t0 = time.monotonic()
                for _ in range(cfg.pretrain_updates):
                    update(step)
                learn_s += time.monotonic() - t0
                pretrained = True
            if demonstrating:
                actions = expert
                demo_obs[n_demo : n_demo + cfg.envs] = obs
                demo_act[n_demo : n_demo + cfg.envs] = expert
                n_demo += cfg.envs
            else:
                with torch.no_grad():
                    greedy = online(torch.from_numpy(np.asarray(obs, np.float32))).argmax(dim=1).numpy()
                explore = rng.random(cfg.envs) < eps
                guided = rng.random(cfg.envs) < cfg.expert_share
                random_actions = rng.integers(N_ACTIONS, size=cfg.envs)
                actions = np.where(explore, np.where(guided, expert, random_actions), greedy)
            envs.step_async(actions)  # the workers step while the learner updates
            t0 = time.monotonic()
            for _ in range(cfg.envs):
                step += 1
                if not demonstrating and step >= dqn.learning_starts and step % dqn.train_freq == 0:
                    update(step)
            learn_s += time.monotonic() - t0
            next_obs, rewards, terms, truncs, infos = envs.step_wait()
            for i in range(cfg.envs):
                done = bool(terms[i] or truncs[i])
                final = infos["final_obs"][i] if done else next_obs[i]
                driven = int((infos["final_info"] if done else infos)["action"][i])  # what was driven
                if demonstrating:
                    demo_act[n_demo - cfg.envs + i] = driven
                for t in accumulators[i].push(
                    obs[i],
                    driven,
                    float(rewards[i]) * dqn.reward_scale,
                    final,
                    bool(terms[i]),
                    bool(truncs[i]),
                ):
                    buffer.add(*t)
                returns[i] += rewards[i]
                if done:
                    info = {k: v[i] for k, v in infos["final_info"].items() if not k.startswith("_")}
                    episodes += 1
                    mw.writerow([
                        episodes, step, "-".join(map(str, info["world"])), info["pair"], info["outcome"],
                        f"{returns[i]:.3f}", info["steps"], f"{info['battery_total_j']:.1f}",
                        f"{info['energy_total']:.3f}", "demo" if demonstrating else f"{eps:.3f}",
                    ])  # fmt: skip
                    returns[i] = 0.0
                    metrics.flush()
            obs = next_obs
            bar.update(cfg.envs)
            if next_eval is not None and step >= next_eval:
                next_eval += cfg.eval_every
                metrics.flush()
                results = evaluate_pairs(online, eval_env, eval_list)
                outcomes = [r["outcome"] for r in results]
                success = float(np.mean([o == "goal" for o in outcomes]))
                arrived = [r["battery_total_j"] for r in results if r["outcome"] == "goal"]
                mean_j = float(np.mean(arrived)) if arrived else float("inf")
                counts = {o: outcomes.count(o) for o in sorted(set(outcomes))}
                ew.writerow([step, f"{time.monotonic() - start:.0f}", f"{success:.3f}",
                             counts.get("collision", 0), f"{mean_j:.1f}", json.dumps(counts)])  # fmt: skip
                evals.flush()
                bar.set_postfix(success=f"{success:.0%}", battery=f"{mean_j:.0f}J")
                if best is None or (success, -mean_j) > best:
                    best = (success, -mean_j)
                    save_network(out / "best.pt", cfg, online, step)
                save_network(out / "last.pt", cfg, online, step)
    finally:
        bar.close()
        metrics.close()
        evals.close()
        envs.close()
        eval_env.close()
    save_network(out / "last.pt", cfg, online, step)
    if best is None:
        save_network(out / "best.pt", cfg, online, step)
    wall = time.monotonic() - start
    summary = {
        "steps": step,
        "episodes": episodes,
        "updates": updates,
        "wall_s": wall,
        "env_steps_per_s": step / wall,
        "learner_share": learn_s / wall,
        "best_eval": None if best is None else {"success": best[0], "battery_mean_j": -best[1]},
    }
    (out / "summary.json").write_text(json_dumps(summary, indent=2))
    return summary
