import itertools
import math

import pytest

from econav.training.reward import RewardConfig, reward_terms

CFG = RewardConfig()


def terms(**over):
    base = dict(
        energy=0.0,
        goal_dist=10.0,
        path_length=1.0,
        optimal_length=15.0,
        abrupt=False,
        step=10,
        t_max=600,
        max_proximity=0.0,
        reached=False,
        failed=False,
    )
    base.update(over)
    return reward_terms(CFG, **base)


def test_energy_term_is_normalised_and_clipped():
    assert CFG.energy_ref == pytest.approx(25.0 * 6.0 * 0.11 * 0.1)
    assert terms(energy=0.0)["r_e"] == 0.0
    assert terms(energy=CFG.energy_ref / 2)["r_e"] == pytest.approx(-25.0)
    assert terms(energy=10 * CFG.energy_ref)["r_e"] == pytest.approx(-50.0)


def test_goal_and_collision():
    assert terms(reached=True)["r_g"] == 1000.0
    assert terms(failed=True)["r_g"] == -500.0
    assert terms()["r_g"] == 0.0


def test_distance_shaping_has_two_branches():
    assert terms(goal_dist=10.0)["r_d"] == pytest.approx(-1.0)
    assert terms(goal_dist=1.0)["r_d"] == pytest.approx(2.0 * (1 - math.exp(-1.0)))
    assert terms(goal_dist=0.5)["r_d"] > terms(goal_dist=1.5)["r_d"] > 0


def test_path_penalty_only_beyond_the_straight_line():
    assert terms(path_length=10.0)["r_p"] == 0.0
    assert terms(path_length=30.0)["r_p"] == pytest.approx(-10.0 * (30 - 15) / 15)


def test_smoothness_time_and_proximity():
    assert terms(abrupt=True)["r_s"] == -1.0
    assert terms(abrupt=False)["r_s"] == 0.5
    assert terms(step=100)["r_t"] == 0.0  # paid on reaching the goal only
    assert terms(step=150, reached=True)["r_t"] == pytest.approx(5.0 * (1 - 150 / 600))
    assert terms(max_proximity=0.75)["r_o"] == 0.0
    assert terms(max_proximity=0.76)["r_o"] == -0.5


def test_optional_progress_term_is_off_by_default():
    assert "r_prog" not in terms(previous_goal_dist=5.0, goal_dist=4.9)
    on = reward_terms(
        RewardConfig(progress_weight=10.0),
        energy=0.0, goal_dist=4.9, path_length=1.0, optimal_length=15.0, abrupt=False,
        step=1, t_max=600, max_proximity=0.0, reached=False, failed=False, previous_goal_dist=5.0,
    )  # fmt: skip
    assert on["r_prog"] == pytest.approx(1.0)


def test_path_penalty_increment_sums_to_the_final_penalty():
    cfg = RewardConfig(path_penalty="increment")
    lengths = [14.0, 15.5, 17.0, 19.0, 22.0]
    total = 0.0
    for prev, now in itertools.pairwise(lengths):
        total += reward_terms(
            cfg, energy=0.0, goal_dist=5.0, path_length=now, optimal_length=15.0, abrupt=False, step=1,
            t_max=600, max_proximity=0.0, reached=False, failed=False, previous_path_length=prev,
        )["r_p"]  # fmt: skip
    assert total == pytest.approx(-10.0 * (22.0 - 15.0) / 15.0)
    with pytest.raises(ValueError, match="path_penalty"):
        reward_terms(RewardConfig(path_penalty="x"), energy=0, goal_dist=1, path_length=1, optimal_length=1,
                     abrupt=False, step=1, t_max=2, max_proximity=0, reached=False, failed=False)  # fmt: skip


def test_shaping_with_a_given_potential_and_discount():
    cfg = RewardConfig(progress_weight=2.0, progress_potential="oracle", shaping_gamma=0.9)
    kw = dict(energy=0.0, goal_dist=4.0, path_length=1.0, optimal_length=15.0, abrupt=False, step=1,
              t_max=600,
              max_proximity=0.0, previous_goal_dist=5.0, potential=-3.0, previous_potential=-4.0)  # fmt: skip
    assert reward_terms(cfg, **kw, reached=False, failed=False)["r_prog"] == pytest.approx(
        2.0 * (0.9 * -3.0 + 4.0)
    )
    # the goal has potential 0; a failure keeps its own (no payout of the remaining potential)
    assert reward_terms(cfg, **kw, reached=True, failed=False)["r_prog"] == pytest.approx(2.0 * 4.0)
    assert reward_terms(cfg, **kw, reached=False, failed=True)["r_prog"] == pytest.approx(
        2.0 * (0.9 * -3.0 + 4.0)
    )
    with pytest.raises(ValueError, match="progress_potential"):
        reward_terms(RewardConfig(progress_potential="bogus"), **kw, reached=False, failed=False)
