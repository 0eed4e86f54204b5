"""The goal-conditioned task: pair banks, the goal env, the trainer, and its policy files."""

import math

import numpy as np
import pytest

from econav.controller.policy import OnnxPolicy
from econav.controller.route import GOAL_OBS_NAMES, GOAL_OBS_SIZE
from econav.errors import PolicyError
from econav.export.onnx_export import export_checkpoint
from econav.export.validate import validate
from econav.training.goal_dqn import GoalTrainConfig, train_goal
from econav.training.goal_env import GoalEnv
from econav.training.goal_pairs import (
    EDGE_MARGIN_M,
    MIN_PAIR_DIST_M,
    bank,
    draw_pairs,
    load_pairs,
    save_pairs,
)
from econav.training.tracker import RouteTracker

WORLD = ("desert", 1000)


@pytest.fixture(scope="module")
def pairs(tmp_path_factory):
    return bank([WORLD], 3, tmp_path_factory.mktemp("bank"))[WORLD]


def test_pairs_are_far_apart_inside_the_world_and_repeat(pairs, tmp_path):
    for p in pairs:
        assert math.dist(p.start, p.goal) >= MIN_PAIR_DIST_M
        assert all(-10 + EDGE_MARGIN_M <= v <= 10 - EDGE_MARGIN_M for v in (*p.start, *p.goal))
        assert p.route[0] == pytest.approx(p.start, abs=1e-9) and p.route[-1] == pytest.approx(
            p.goal, abs=1e-9
        )
        assert p.energy_j > 0
    again = draw_pairs(*WORLD, 2)
    assert [q.start for q in again] == [p.start for p in pairs[:2]]
    save_pairs(tmp_path / "b.npz", pairs)
    back = load_pairs(tmp_path / "b.npz")
    assert [b.goal for b in back] == [p.goal for p in pairs] and np.array_equal(back[1].route, pairs[1].route)


def test_the_tracker_reaches_a_goal_in_the_goal_env_and_is_paid_for_it(pairs):
    env = GoalEnv({WORLD: pairs})
    outcomes = []
    try:
        for i, pair in enumerate(pairs):
            obs, info = env.reset(seed=1, options={"world": WORLD, "pair": i})
            assert (
                obs.shape == (GOAL_OBS_SIZE,) and obs.dtype == np.float32 and np.all((obs >= 0) & (obs <= 1))
            )
            tracker = RouteTracker(pair.route)
            total, done = 0.0, False
            while not done:
                t = env.plant.truth()
                action = tracker.act(float(t.position[0]), float(t.position[1]), t.yaw)
                assert action == info["expert_action"]  # the info's expert is this tracker
                obs, r, term, trunc, info = env.step(action)
                total, done = total + r, term or trunc
            outcomes.append(info["outcome"])
            if info["outcome"] == "goal":
                rc = env.reward_config
                paid = rc.progress_per_m * info["route_length_m"] - rc.battery_per_j * info["battery_total_j"]
                assert total == pytest.approx(paid + rc.goal_bonus, abs=rc.progress_per_m * 0.8)
    finally:
        env.close()
    assert "goal" in outcomes, outcomes


def test_driving_away_from_the_route_strays(pairs):
    env = GoalEnv({WORLD: pairs})
    try:
        env.reset(seed=2, options={"world": WORLD, "pair": 1})
        far = np.array([pairs[1].start, (pairs[1].start[0] + 0.1, pairs[1].start[1])])
        env.reset(seed=2, options={"world": WORLD, "pair": 1, "route": far})  # a route 0.1 m long
        done, info = False, {}
        while not done:
            _, _, term, trunc, info = env.step(0)
            done = term or trunc
        assert info["outcome"] in ("strayed", "collision", "goal")
        with pytest.raises(ValueError, match="not in this env's pool"):
            env.reset(options={"world": ("forest", 3)})
        with pytest.raises(ValueError, match="outside the world's 3 pairs"):
            env.reset(options={"world": WORLD, "pair": 3})
    finally:
        env.close()


def test_a_stray_is_replanned_from_the_sensed_pose_as_often_as_allowed(pairs):
    env = GoalEnv({WORLD: pairs})
    calls = []

    def behind(xy, heading, marks):  # a 0.1 m route behind the rover: driving on strays again
        assert marks == ()
        t = env.plant.truth()
        calls.append((math.dist(xy, t.position[:2]), heading))
        return np.array([xy, (xy[0] - 0.1 * math.cos(heading), xy[1] - 0.1 * math.sin(heading))])

    try:
        far = np.array([pairs[1].start, (pairs[1].start[0] + 0.1, pairs[1].start[1])])
        opts = {"world": WORLD, "pair": 1, "route": far, "replan": behind, "max_replans": 2}
        env.reset(seed=2, options=opts)
        done, info, steps_at_replan = False, {}, []  # steps of each replan
        while not done:
            _, _, term, trunc, info = env.step(0)
            if info["replans"] > len(steps_at_replan):
                steps_at_replan.append(info["steps"])
                assert info["route_length_m"] == pytest.approx(0.1) and not term
            done = term or trunc
        assert info["outcome"] == "strayed" and info["replans"] == 2 and len(calls) == 2
        assert steps_at_replan[0] < steps_at_replan[1] < info["steps"]
        assert all(d < 1.0 for d, _ in calls)  # from the GPS fix, near the true position
        refused = []
        env.reset(seed=2, options={**opts, "replan": lambda xy, h, m: refused.append(xy)})
        done = False
        while not done:
            _, _, term, trunc, info = env.step(0)
            done = term or trunc
        assert info["outcome"] == "strayed" and info["replans"] == 0 and len(refused) == 1
    finally:
        env.close()


def test_train_export_and_validate_a_goal_conditioned_policy(tmp_path, pairs):
    cfg = GoalTrainConfig(
        agent={"total_steps": 600, "learning_starts": 200, "hidden": 32, "d_attn": 16, "heads": 2,
               "buffer_size": 2000, "target_update": 200},
        kinds=("desert",), worlds_per_kind=1, pairs_per_world=2, eval_every=400, eval_pairs=1,
        eval_worlds_per_kind=1, bank_cache=str(tmp_path / "bank"), demo_steps=200, pretrain_updates=20,
    )  # fmt: skip
    summary = train_goal(cfg, tmp_path / "run", progress=False)
    assert summary["steps"] == 600 and summary["env_steps_per_s"] > 0
    for name in ("best.pt", "last.pt", "metrics.csv", "eval.csv", "summary.json", "config.json"):
        assert (tmp_path / "run" / name).exists()
    result = export_checkpoint(tmp_path / "run" / "best.pt", tmp_path / "goal.onnx")
    m = result.metadata
    assert m.goal_conditioned and m.world is None and m.obs_names == GOAL_OBS_NAMES
    policy = OnnxPolicy(tmp_path / "goal.onnx")
    assert policy.obs_size == GOAL_OBS_SIZE and policy.act(np.full(GOAL_OBS_SIZE, 0.5, np.float32))[
        0
    ] in range(6)
    report = validate(tmp_path / "goal.onnx", tmp_path / "run" / "best.pt", states=500, episodes=1)
    assert report.ok, [c for c in report.checks if not c.ok]


def test_goal_metadata_must_match_its_state_layout():
    from dataclasses import replace

    from econav.controller.policy.schema import check_metadata, current_metadata
    from econav.controller.state import DEFAULT_SPEC

    goal = current_metadata(None, DEFAULT_SPEC, {}, "0")
    check_metadata(goal)
    with pytest.raises(PolicyError, match="for a goal-conditioned policy this econav builds the state"):
        check_metadata(replace(goal, obs_names=goal.obs_names[:8]))
    with pytest.raises(PolicyError, match="must be null for a goal-conditioned policy"):
        check_metadata(replace(goal, goal_conditioned=False, obs_names=goal.obs_names[:8]))


def test_margin_loss_is_zero_only_when_the_expert_action_leads_by_the_margin():
    import torch

    from econav.training.goal_dqn import margin_loss

    class Fixed(torch.nn.Module):
        def __init__(self, q):
            super().__init__()
            self.q = torch.tensor(q)

        def forward(self, obs):
            return self.q.expand(len(obs), -1)

    obs = np.zeros((2, GOAL_OBS_SIZE), np.float32)
    leads = Fixed([[2.0, 1.0, 0.0, 0.0, 0.0, 0.0]])
    assert float(margin_loss(leads, obs, np.array([0, 0]), 0.8)) == pytest.approx(0.0)
    assert float(margin_loss(leads, obs, np.array([1, 1]), 0.8)) == pytest.approx(2.0 + 0.8 - 1.0)
    assert float(margin_loss(leads, obs, np.array([0, 0]), 1.5)) == pytest.approx(0.5)


def test_a_recovery_manoeuvre_is_driven_in_place_of_the_given_action(pairs, monkeypatch):
    from econav.controller import recovery

    env = GoalEnv({WORLD: pairs}, recovery=recovery.RecoveryConfig())
    try:
        env.reset(seed=0, options={"pair": 0})
        _, _, _, _, info = env.step(0)
        assert info["action"] == 0 and info["recoveries"] == 0  # moving off: no manoeuvre
        monkeypatch.setattr(recovery.Recovery, "update", lambda self, *a: recovery.LEFT_SPIN)
        yaw0 = env.plant.truth().yaw
        for _ in range(5):
            _, _, _, _, info = env.step(0)
            assert info["action"] == recovery.LEFT_SPIN
        assert math.remainder(env.plant.truth().yaw - yaw0, 2 * math.pi) > 0.3  # it spun left
    finally:
        env.close()


def test_ground_the_rover_keeps_stalling_on_is_marked_and_replanned_round_as_the_navigator_does(
    pairs, monkeypatch
):
    from econav.controller import recovery
    from econav.controller.navigator import STALL_AHEAD_M, STALL_ATTEMPTS

    asked = []
    answers = []

    def replan(xy, heading, marks):
        asked.append(marks)
        return answers.pop(0)(xy)

    monkeypatch.setattr(recovery.Recovery, "started_near", lambda self, span: STALL_ATTEMPTS + 1)
    env = GoalEnv({WORLD: pairs}, recovery=recovery.RecoveryConfig())
    try:
        for mark in (False, True):
            asked.clear()
            answers[:] = [lambda xy: None]  # no route round the first stall
            env.reset(seed=0, options={"pair": 0, "replan": replan, "mark_stalls": mark, "max_replans": 2})
            ahead = env.progress.ahead(STALL_AHEAD_M).copy()
            _, _, _, _, info = env.step(0)
            if not mark:
                assert asked == [] and info["replans"] == 0
                continue
            assert asked == [(tuple(ahead),)] and info["replans"] == 0  # dropped
            assert env._replans_left == 2  # a stall that finds no way round uses up no replan
            env.step(0)
            assert len(asked) == 1  # not marked again near the dropped one
        answers[:] = [lambda xy: np.array([xy, (xy[0] + 5.0, xy[1])])]
        env.reset(seed=0, options={"pair": 0, "replan": replan, "mark_stalls": True})
        _, _, _, _, info = env.step(0)
        assert len(asked) == 2 and len(asked[1]) == 1 and info["replans"] == 1  # a new episode: marked
        assert info["route_length_m"] == pytest.approx(5.0, abs=0.1)
    finally:
        env.close()


def test_the_guard_replaces_the_given_action_and_counts_it_unless_it_is_off(pairs, monkeypatch):
    from econav.controller import guard, recovery

    asked = []

    def check(self, action, route, x, y, heading):
        asked.append((action, route, x, y, heading))
        return guard.RIGHT_SPIN

    monkeypatch.setattr(guard.Guard, "check", check)
    for on in (True, False):
        env = GoalEnv({WORLD: pairs}, guard=on, recovery=recovery.RecoveryConfig())
        try:
            env.reset(seed=0, options={"pair": 0})
            for _ in range(3):
                asked.clear()
                pose = (env.progress, env._fix.x, env._fix.y, env._heading)  # what the policy saw
                _, _, _, _, info = env.step(0)
                assert asked == ([(0, *pose)] if on else [])
            assert info["action"] == (guard.RIGHT_SPIN if on else 0)
            assert info["guarded"] == (3 if on else 0)
            env.reset(seed=0, options={"pair": 0})
            _, _, _, _, info = env.step(0)
            assert info["guarded"] == (1 if on else 0)  # counted per episode
            # where the recovery drives a step of its own, the guard is not asked
            with monkeypatch.context() as m:
                m.setattr(recovery.Recovery, "update", lambda self, *a: recovery.LEFT_SPIN)
                asked.clear()
                _, _, _, _, info = env.step(0)
            assert info["action"] == recovery.LEFT_SPIN and not asked
            assert info["guarded"] == (1 if on else 0)
        finally:
            env.close()


def forward_loader():
    return lambda obs: (0, np.zeros(6, np.float32))


def test_evaluation_in_worker_processes_gives_the_rows_of_one_process(tmp_path):
    from econav.training.goal_eval import evaluate_goal_parallel

    worlds = [("desert", 1003), ("desert", 1004)]  # short tracker drives (1001: 1179 and 600 steps)
    opts = {"pairs": 1, "cache": str(tmp_path / "bank")}
    one = evaluate_goal_parallel(forward_loader, worlds, 1, **opts)
    lines = []
    two = evaluate_goal_parallel(forward_loader, worlds, 2, progress=lines.append, **opts)
    assert [(r["seed"], r["pair"]) for r in two] == [(1003, 0), (1004, 0)]
    assert two == one
    assert sorted(line.split(" pair")[0] for line in lines) == ["desert 1003", "desert 1004"]
