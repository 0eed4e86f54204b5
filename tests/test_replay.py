import numpy as np
import pytest
from scipy import stats

from econav.training.replay import NStepAccumulator, PrioritizedReplayBuffer, ReplayBuffer, beta_schedule


def fill(buf, n):
    for i in range(n):
        buf.add(
            np.full(8, i, np.float32),
            i % 6,
            float(i),
            np.full(8, i + 1, np.float32),
            0.0 if i % 10 == 9 else 0.99,
        )


def test_sampling_frequencies_match_p_alpha():
    # chi-square goodness of fit of 200,000 draws against P(i) = p_i^alpha / sum p^alpha
    rng = np.random.default_rng(0)
    buf = PrioritizedReplayBuffer(100, 8, rng, alpha=0.6)
    fill(buf, 100)
    td = np.linspace(0.0, 5.0, 100)
    buf.update_priorities(np.arange(100), td)
    expected_p = (td + buf.eps) ** 0.6
    expected_p /= expected_p.sum()
    counts = np.zeros(100)
    for _ in range(200_000 // 250):
        np.add.at(counts, buf.sample(250, beta=0.5).indices, 1)
    _, pvalue = stats.chisquare(counts, expected_p * counts.sum())
    assert pvalue > 0.001
    # and a skewed buffer really is skewed
    assert counts[-1] > 5 * counts[1]


def test_is_weights_follow_eq25_normalised_over_the_buffer():
    rng = np.random.default_rng(1)
    buf = PrioritizedReplayBuffer(8, 8, rng, alpha=1.0, eps=1e-9)
    fill(buf, 8)
    buf.update_priorities(np.arange(8), np.array([1, 1, 1, 1, 1, 1, 1, 4.0]))
    batch = buf.sample(64, beta=1.0)
    p = np.where(batch.indices == 7, 4 / 11, 1 / 11)
    w = (8 * p) ** -1.0
    w_max = (8 * (1 / 11)) ** -1.0  # the smallest P in the buffer
    np.testing.assert_allclose(batch.weights, w / w_max, rtol=1e-6)
    assert batch.weights.max() <= 1.0


def test_new_transitions_enter_at_the_max_priority():
    buf = PrioritizedReplayBuffer(16, 8, np.random.default_rng(2), alpha=1.0)
    fill(buf, 4)
    buf.update_priorities(np.array([0, 1, 2, 3]), np.array([0.1, 0.1, 7.0, 0.1]))
    i = buf.add(np.zeros(8, np.float32), 0, 0.0, np.zeros(8, np.float32), 0.99)
    assert buf.sum_tree[buf.leaves + i] == pytest.approx(7.0 + buf.eps)
    assert buf.total == pytest.approx(7.3 + 7.0 + 5 * buf.eps)


def test_ring_buffer_overwrites_and_trees_stay_consistent():
    rng = np.random.default_rng(3)
    buf = PrioritizedReplayBuffer(10, 8, rng)  # 16 leaves, 10 used
    fill(buf, 25)
    assert len(buf) == 10 and buf.next_index == 5
    for _ in range(50):
        b = buf.sample(32)
        assert b.indices.max() < 10
        buf.update_priorities(b.indices, rng.normal(0, 3, 32))
    leaves = buf.sum_tree[buf.leaves : buf.leaves + 10]
    assert buf.total == pytest.approx(leaves.sum())
    assert buf.min_tree[1] == pytest.approx(leaves.min())
    assert np.all(buf.sum_tree[buf.leaves + 10 :] == 0)


def test_a_sampled_batch_holds_the_stored_transitions():
    buf = PrioritizedReplayBuffer(32, 8, np.random.default_rng(4))
    fill(buf, 20)
    b = buf.sample(16)
    np.testing.assert_array_equal(b.obs[:, 0], b.indices)
    np.testing.assert_array_equal(b.next_obs[:, 0], b.indices + 1)
    np.testing.assert_array_equal(b.rewards, b.indices)
    np.testing.assert_array_equal(b.actions, b.indices % 6)


def test_uniform_buffer_and_errors():
    buf = ReplayBuffer(5, 8, np.random.default_rng(5))
    with pytest.raises(ValueError, match="empty"):
        buf.sample(4)
    fill(buf, 3)
    b = buf.sample(100)
    assert set(b.indices.tolist()) <= {0, 1, 2} and np.all(b.weights == 1)
    with pytest.raises(ValueError, match="alpha"):
        PrioritizedReplayBuffer(5, 8, np.random.default_rng(), alpha=2.0)
    per = PrioritizedReplayBuffer(5, 8, np.random.default_rng())
    fill(per, 2)
    with pytest.raises(ValueError, match="finite"):
        per.update_priorities(np.array([0]), np.array([np.nan]))
    with pytest.raises(ValueError, match="beta"):
        per.sample(2, beta=1.5)


def test_beta_anneals_linearly_to_one():
    assert beta_schedule(0, 0.4, 100) == pytest.approx(0.4)
    assert beta_schedule(50, 0.4, 100) == pytest.approx(0.7)
    assert beta_schedule(100, 0.4, 100) == 1.0
    assert beta_schedule(10_000, 0.4, 100) == 1.0


def _steps(acc, rewards, terminal_at=None, truncate_at=None):
    out = []
    for t, r in enumerate(rewards):
        obs, nxt = np.full(8, t, np.float32), np.full(8, t + 1, np.float32)
        out += acc.push(obs, t, r, nxt, t == terminal_at, t == truncate_at)
    return out


def test_n_step_returns_and_bootstrap_discounts():
    acc = NStepAccumulator(3, 0.5)
    out = _steps(acc, [1.0, 2.0, 4.0, 8.0])
    # two complete 3-step transitions: from s0 (1 + 0.5*2 + 0.25*4) and s1 (2 + 0.5*4 + 0.25*8)
    assert [(o[0], a, r, n[0], g) for o, a, r, n, g in out] == [
        (0, 0, 3.0, 3, 0.125),
        (1, 1, 6.0, 4, 0.125),
    ]


def test_n_step_terminal_flushes_with_zero_discount():
    acc = NStepAccumulator(3, 0.5)
    out = _steps(acc, [1.0, 2.0, 4.0, 8.0], terminal_at=3)
    assert [(a, r, g) for _, a, r, _, g in out] == [
        (0, 3.0, 0.125),
        (1, 6.0, 0.0),
        (2, 8.0, 0.0),
        (3, 8.0, 0.0),
    ]
    assert all(n[0] == 4 for _, a, _, n, _ in out[1:])  # every flushed one ends in the last state


def test_n_step_truncation_bootstraps_with_the_steps_taken():
    acc = NStepAccumulator(3, 0.5)
    out = _steps(acc, [1.0, 2.0], truncate_at=1)
    assert [(a, r, g) for _, a, r, _, g in out] == [(0, 2.0, 0.25), (1, 2.0, 0.5)]
    with pytest.raises(ValueError, match="n must be"):
        NStepAccumulator(0, 0.9)


def test_one_step_accumulator_is_plain_replay():
    acc = NStepAccumulator(1, 0.9)
    out = _steps(acc, [1.0, 2.0])
    assert [(a, r, g) for _, a, r, _, g in out] == [(0, 1.0, 0.9), (1, 2.0, pytest.approx(0.9))]


# the buffer's entry of checkpoint.pt, as checkpoints already written hold it
CHECKPOINT_KEYS = ["obs", "next_obs", "actions", "rewards", "discounts", "next_index", "priorities",
                   "max_priority", "rng"]  # fmt: skip


def _played(buf, rounds=20):
    """Sample and reprioritise as training does (the rng advances)."""
    for _ in range(rounds):
        b = buf.sample(16, beta=0.5)
        buf.update_priorities(b.indices, np.abs(b.rewards - 7.0))


def _same_batches(a, b, rounds=10):
    for _ in range(rounds):
        x, y = a.sample(16, beta=0.7), b.sample(16, beta=0.7)
        for field in ("indices", "weights", "obs", "actions", "rewards", "next_obs", "discounts"):
            np.testing.assert_array_equal(getattr(x, field), getattr(y, field))
        a.update_priorities(x.indices, x.rewards * 0.1)
        b.update_priorities(y.indices, y.rewards * 0.1)


@pytest.mark.parametrize("n", [7, 25])  # part-filled, and a ring that has wrapped
def test_uniform_state_dict_round_trip_samples_the_same(n):
    buf = ReplayBuffer(10, 8, np.random.default_rng(6))
    fill(buf, n)
    _played(buf)
    d = buf.state_dict()
    assert list(d) == CHECKPOINT_KEYS and d["priorities"] is None and d["max_priority"] is None
    loaded = ReplayBuffer(10, 8, np.random.default_rng(99))
    fill(loaded, 3)  # whatever it held before is replaced
    loaded.load_state_dict(d)
    assert len(loaded) == len(buf) and loaded.next_index == buf.next_index
    _same_batches(buf, loaded)


@pytest.mark.parametrize("n", [7, 25])
def test_prioritised_state_dict_round_trip_samples_the_same(n):
    buf = PrioritizedReplayBuffer(10, 8, np.random.default_rng(7), alpha=0.6)
    fill(buf, n)
    _played(buf)
    d = buf.state_dict()
    assert list(d) == CHECKPOINT_KEYS and len(d["priorities"]) == len(buf)
    loaded = PrioritizedReplayBuffer(10, 8, np.random.default_rng(99), alpha=0.6)
    fill(loaded, 10)
    loaded.update_priorities(np.arange(10), np.full(10, 50.0))  # trees and max priority to be replaced
    loaded.load_state_dict(d)
    np.testing.assert_array_equal(loaded.sum_tree, buf.sum_tree)
    np.testing.assert_array_equal(loaded.min_tree, buf.min_tree)
    assert loaded.max_priority == buf.max_priority and loaded.next_index == buf.next_index
    _same_batches(buf, loaded)
    i, j = buf.add(*_transition()), loaded.add(*_transition())  # enters at the same max priority
    assert i == j and loaded.sum_tree[loaded.leaves + j] == buf.sum_tree[buf.leaves + i]


def _transition():
    return np.ones(8, np.float32), 1, 2.0, np.ones(8, np.float32), 0.99


def test_a_buffer_payload_of_the_checkpoint_layout_loads():
    # the buffer entry as checkpoint.pt has always held it, written here field by field
    buf = PrioritizedReplayBuffer(10, 8, np.random.default_rng(8))
    fill(buf, 25)
    _played(buf)
    n = len(buf)
    payload = {
        "obs": buf.obs[:n].copy(),
        "next_obs": buf.next_obs[:n].copy(),
        "actions": buf.actions[:n].copy(),
        "rewards": buf.rewards[:n].copy(),
        "discounts": buf.discounts[:n].copy(),
        "next_index": buf.next_index,
        "priorities": buf.sum_tree[buf.leaves : buf.leaves + n].copy(),
        "max_priority": buf.max_priority,
        "rng": buf.rng.bit_generator.state,
    }
    loaded = PrioritizedReplayBuffer(10, 8, np.random.default_rng(0))
    loaded.load_state_dict(payload)
    _same_batches(buf, loaded)


def test_a_state_dict_of_another_shape_is_refused():
    buf = ReplayBuffer(30, 8, np.random.default_rng(9))
    fill(buf, 20)
    with pytest.raises(ValueError, match="does not fit"):
        ReplayBuffer(10, 8, np.random.default_rng(9)).load_state_dict(buf.state_dict())
    with pytest.raises(ValueError, match="does not fit"):
        ReplayBuffer(30, 4, np.random.default_rng(9)).load_state_dict(buf.state_dict())
