import math

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import econav.training
from econav.firmware_sim.world import Obstacle, World
from econav.training.env import EconavEnv, EnvConfig
from econav.training.reward import RewardConfig


def flat_world(obstacles=(), start=(-5.0, 0.0), goal=(5.0, 0.0)):
    return World("flat", 0, np.zeros((201, 201)), 0.1, -10.0, -10.0, tuple(obstacles), start, goal)


@pytest.mark.parametrize("env_id", list(econav.training.ENV_IDS.values()))
def test_registered_envs_pass_check_env(env_id):
    env = gym.make(env_id)
    try:
        check_env(env.unwrapped, skip_render_check=True)
        assert env.observation_space.shape == (8,)
        assert env.action_space.n == 6
    finally:
        env.close()


def rollout(env, seed, actions):
    obs, _ = env.reset(seed=seed)
    out = [obs]
    rewards = []
    for a in actions:
        obs, r, term, trunc, _ = env.step(a)
        out.append(obs)
        rewards.append(r)
        if term or trunc:
            break
    return np.array(out), np.array(rewards)


def test_one_seed_gives_identical_rollouts():
    actions = [0] * 20 + [2] * 5 + [3] * 10 + [0] * 15
    cfg = EnvConfig(start_jitter_m=0.2, start_jitter_yaw=0.3)
    a, b = EconavEnv("rocky", config=cfg), EconavEnv("rocky", config=cfg)
    try:
        obs_a, rew_a = rollout(a, 11, actions)
        obs_b, rew_b = rollout(b, 11, actions)
        np.testing.assert_array_equal(obs_a, obs_b)
        np.testing.assert_array_equal(rew_a, rew_b)
        # the same env again, after other episodes, repeats itself too
        rollout(a, 3, [4] * 30)
        obs_c, rew_c = rollout(a, 11, actions)
        np.testing.assert_array_equal(obs_a, obs_c)
        np.testing.assert_array_equal(rew_a, rew_c)
        obs_d, _ = rollout(b, 12, actions)
        assert not np.array_equal(obs_a, obs_d)
    finally:
        a.close()
        b.close()


def test_info_reports_energy_length_and_outcome():
    from econav.controller.energy import segment_energy

    env = EconavEnv("desert")
    try:
        _, info = env.reset(seed=0)
        total = 0.0
        for _ in range(30):
            before = info["position"]
            _, reward, term, trunc, info = env.step(0)
            assert info["energy"] == pytest.approx(segment_energy(before, info["position"]))
            total += info["energy"]
            assert reward == pytest.approx(sum(info["reward_terms"].values()))
        assert info["energy_total"] == pytest.approx(total)
        assert info["path_length"] == pytest.approx(30 * 0.1 * 0.66, rel=0.25)
        assert info["outcome"] == "running" and not term and not trunc
        assert set(info["reward_terms"]) == {"r_e", "r_g", "r_d", "r_p", "r_s", "r_t", "r_o"}
    finally:
        env.close()


def test_reaching_the_goal_terminates_with_the_goal_reward():
    env = EconavEnv(flat_world(start=(0.0, 0.0), goal=(1.2, 0.0)))
    try:
        env.reset(seed=0)
        for _ in range(40):
            _, _, term, trunc, info = env.step(0)
            if term:
                break
        assert term and not trunc and info["outcome"] == "goal"
        assert info["reward_terms"]["r_g"] == 1000.0
        assert info["reward_terms"]["r_t"] > 0.0
    finally:
        env.close()


def test_collision_terminates_with_the_penalty():
    env = EconavEnv(flat_world([Obstacle(1.0, 0.0, 0.25, 1.0)], start=(0.0, 0.0), goal=(5.0, 0.0)))
    try:
        env.reset(seed=0)
        prox_seen = False
        for _ in range(40):
            obs, _, term, _, info = env.step(0)
            prox_seen |= info["reward_terms"]["r_o"] < 0
            if term:
                break
        assert term and info["outcome"] == "collision"
        assert info["reward_terms"]["r_g"] == -500.0
        assert prox_seen and obs[1] > 0.75  # the distance sensors saw it coming
    finally:
        env.close()


def test_truncated_at_t_max():
    env = EconavEnv(flat_world(), config=EnvConfig(t_max=5))
    try:
        env.reset(seed=0)
        for i in range(5):
            _, _, term, trunc, info = env.step(2)
            assert not term
            assert trunc == (i == 4)
        assert info["outcome"] == "timeout"
    finally:
        env.close()


def test_leaving_the_world_fails():
    env = EconavEnv(flat_world(start=(9.0, 0.0), goal=(-5.0, 0.0)))
    try:
        env.reset(seed=0)
        env.plant.reset(9.0, 0.0, 0.0)  # facing the edge
        for _ in range(30):
            _, _, term, _, info = env.step(0)
            if term:
                break
        assert info["outcome"] == "out_of_bounds"
    finally:
        env.close()


def test_bad_action_and_step_before_reset():
    env = EconavEnv(flat_world())
    try:
        with pytest.raises(RuntimeError, match="reset"):
            env.step(0)
        env.reset(seed=0)
        with pytest.raises(ValueError, match="invalid action 7"):
            env.step(7)
    finally:
        env.close()


def test_observation_follows_the_sensors():
    env = EconavEnv(flat_world(start=(-5.0, 0.0), goal=(5.0, 0.0)))
    try:
        obs, _ = env.reset(seed=0)
        assert obs[0] == pytest.approx(10.0 / (20 * math.sqrt(2)), abs=0.01)
        assert obs[3] == pytest.approx(0.25, abs=0.01) and obs[4] == pytest.approx(0.5, abs=0.01)
        assert obs[5] == pytest.approx(1.0, abs=0.01)  # facing +x
        assert obs[7] == pytest.approx(0.5)  # level
    finally:
        env.close()


def test_tipping_over_fails():
    env = EconavEnv(flat_world(start=(0.0, 0.0), goal=(5.0, 0.0)))
    try:
        env.reset(seed=0)
        bc, robot = env.plant._bc, env.plant.robot_id
        bc.resetBasePositionAndOrientation(robot, [0, 0, 0.4], bc.getQuaternionFromEuler([3.0, 0, 0]))
        _, _, term, _, info = env.step(1)
        assert term and info["outcome"] == "tipped"
        assert info["reward_terms"]["r_g"] == -500.0
    finally:
        env.close()


def test_exploring_starts_are_drivable_and_away_from_the_goal():
    from econav.firmware_sim.worldgen import drivable_mask
    from econav.training.env import RANDOM_START_MIN_GOAL_DIST

    env = EconavEnv("forest", config=EnvConfig(random_start_prob=1.0))
    free = drivable_mask(env.world)
    w = env.world
    starts = set()
    for seed in range(5):
        _, info = env.reset(seed=seed)
        x, y, _ = info["position"]
        starts.add((round(x, 1), round(y, 1)))
        assert info["goal_dist"] >= RANDOM_START_MIN_GOAL_DIST - 0.2
        assert free[round((y - w.y_min) / w.resolution), round((x - w.x_min) / w.resolution)]
    assert len(starts) == 5
    env.close()
    with pytest.raises(ValueError, match="random_start_prob"):
        EnvConfig(random_start_prob=1.5)


def test_route_starts_lie_on_the_oracle_route_heading_along_it():
    from econav.training.oracle import plan

    env = EconavEnv("desert", config=EnvConfig(route_start_prob=1.0))
    route = plan(env.world).min_energy.points[:, :2]
    for seed in range(5):
        _, info = env.reset(seed=seed)
        x, y, _ = info["position"]
        assert np.min(np.hypot(route[:, 0] - x, route[:, 1] - y)) < 0.35  # jitter 0.2 per axis, settling
    env.close()
    with pytest.raises(ValueError, match="must be <= 1"):
        EnvConfig(random_start_prob=0.6, route_start_prob=0.6)


def test_route_starts_can_follow_the_shaping_fields_route():
    from econav.training.oracle import cost_to_go, plan

    reward = RewardConfig(progress_weight=40.0, progress_potential="oracle", oracle_length_cost=0.5,
                          oracle_clearance_m=0.6, oracle_clearance_cost=4.0)  # fmt: skip
    env = EconavEnv(
        "forest", config=EnvConfig(route_start_prob=1.0, route_start_route="shaping"), reward=reward
    )
    shaping = cost_to_go(env.world, 0.5, clearance_m=0.6, clearance_cost=4.0).route(env.world.start)
    energy = plan(env.world).min_energy.points[:, :2]
    off_energy_route = 0
    for seed in range(6):
        _, info = env.reset(seed=seed)
        x, y, _ = info["position"]
        assert np.min(np.hypot(shaping[:, 0] - x, shaping[:, 1] - y)) < 0.35
        off_energy_route += np.min(np.hypot(energy[:, 0] - x, energy[:, 1] - y)) > 0.5
    env.close()
    assert off_energy_route >= 1  # the two routes part on the forest (the energy route detours north)
    with pytest.raises(ValueError, match="route_start_route"):
        EnvConfig(route_start_route="scenic")
    with pytest.raises(ValueError, match="needs progress_potential"):
        EconavEnv("desert", config=EnvConfig(route_start_prob=0.5, route_start_route="shaping"))


def test_evaluation_always_starts_at_the_default_start():
    from econav.training.evaluate import evaluate

    starts = []

    def policy(obs):
        starts.append(obs.copy())
        raise StopIteration  # one decision is enough

    cfg = EnvConfig(route_start_prob=0.5, random_start_prob=0.5)
    for seed in range(3):
        with pytest.raises(StopIteration):
            evaluate(policy, "desert", 1, seed=seed, env_config=cfg)
    assert np.allclose(starts[0][3:5], starts[1][3:5], atol=0.02) and np.allclose(
        starts[0][3:5], starts[2][3:5], atol=0.02
    )
