"""Returns along CBV lives, GAE, the sparse reward and the SFT teacher labels, against hand-worked numbers."""

import numpy as np

from rift_agents.targets import gae, path_speed, returns_to_go, sparse_reward, successor_index, teacher_labels


def test_successor_links_the_rows_of_each_life():
    track = np.array([0, 1, 0, 2, 1, 0])
    np.testing.assert_array_equal(successor_index(track), [2, 4, 5, -1, -1, -1])


def test_discounted_returns_by_hand():
    track = np.array([0, 1, 0, 1, 0])
    rewards = np.array([1.0, 10.0, 2.0, 20.0, 3.0])
    got = returns_to_go(rewards, successor_index(track), gamma=0.5)
    # life 0: 1 + 0.5 (2 + 0.5 * 3) = 2.75, 2 + 1.5 = 3.5, 3; life 1: 10 + 10 = 20, 20
    np.testing.assert_allclose(got, [2.75, 20.0, 3.5, 20.0, 3.0])


def test_gae_by_hand_terminal_and_truncated():
    track = np.array([0, 0, 1, 1])
    rewards = np.array([1.0, 2.0, 1.0, 2.0])
    values = np.array([0.5, 1.0, 0.5, 1.0])
    terminated = np.array([False, True, False, False])  # life 1 is truncated: bootstrap with V(last)
    gamma, lam = 0.9, 0.8
    adv, targets = gae(rewards, values, successor_index(track), terminated, gamma, lam)
    a1 = 2.0 - 1.0                      # terminal: no bootstrap
    a0 = 1.0 + gamma * 1.0 - 0.5 + gamma * lam * a1
    b1 = 2.0 + gamma * 1.0 - 1.0        # truncated: V(s_last) bootstraps
    b0 = 1.0 + gamma * 1.0 - 0.5 + gamma * lam * b1
    np.testing.assert_allclose(adv, [a0, a1, b0, b1])
    np.testing.assert_allclose(targets, adv + values)


def test_gae_with_lambda_one_is_the_return_minus_the_value():
    rng = np.random.default_rng(0)
    rewards, values = rng.normal(size=6), rng.normal(size=6)
    succ = successor_index(np.zeros(6, dtype=int))
    adv, _ = gae(rewards, values, succ, np.array([False] * 5 + [True]), 0.95, 1.0)
    np.testing.assert_allclose(adv, returns_to_go(rewards, succ, 0.95) - values, atol=1e-12)


def test_sparse_reward():
    np.testing.assert_array_equal(sparse_reward(np.array([True, False, True, False]),
                                                np.array([False, True, True, False])), [-15, -15, -30, 0])


def test_path_speed_of_a_constant_speed_line():
    t = np.arange(1, 81) * 0.1
    traj = np.stack([8.0 * t, np.zeros_like(t)], axis=1)
    np.testing.assert_allclose(path_speed(traj, 40), 8.0)
    np.testing.assert_allclose(path_speed(np.stack([traj, traj / 2]), 40), [8.0, 4.0])


def test_teacher_labels_keep_the_best_line_and_take_the_closest_speed():
    modes = 3
    logits = np.array([[0.0, 0.1, 0.2, 5.0, 0.0, -np.inf],     # best line 1, its mode 2 is invalid
                       [9.0, 0.0, 0.0, 0.0, 0.0, 0.0]])        # best line 0
    speed = np.array([[10.0, 10.0, 10.0, 2.0, 6.0, 10.0],
                      [1.0, 4.0, 11.0, 10.0, 10.0, 10.0]])
    np.testing.assert_array_equal(teacher_labels(logits, speed, np.array([10.0, 10.0]), modes), [4, 2])


def test_gae_bootstraps_a_truncated_life_with_the_value_of_the_next_state():
    track = np.array([0, 0, 1, 1])
    rewards = np.array([1.0, 2.0, 1.0, 2.0])
    values = np.array([0.5, 1.0, 0.5, 1.0])
    terminated = np.array([False, True, False, False])
    next_values = np.array([np.nan, 7.0, np.nan, 4.0])  # V(s_{t+1}) after each life's last row
    gamma, lam = 0.9, 0.8
    adv, targets = gae(rewards, values, successor_index(track), terminated, gamma, lam, next_values)
    a1 = 2.0 - 1.0                      # terminal: its next value is ignored
    a0 = 1.0 + 0.9 * 1.0 - 0.5 + 0.72 * a1
    b1 = 2.0 + 0.9 * 4.0 - 1.0          # truncated: r + gamma V(s_{t+1}) - V(s_t) = 4.6
    b0 = 1.0 + 0.9 * 1.0 - 0.5 + 0.72 * b1
    np.testing.assert_allclose(adv, [a0, a1, b0, b1])
    assert adv[3] == 4.6
    np.testing.assert_allclose(targets, adv + values)
    # an unknown next state (NaN, or no next values at all) falls back to V(s_t)
    fallback, _ = gae(rewards, values, successor_index(track), terminated, gamma, lam,
                      np.array([np.nan] * 4))
    np.testing.assert_allclose(fallback, gae(rewards, values, successor_index(track), terminated, gamma, lam)[0])
    np.testing.assert_allclose(fallback[3], 2.0 + 0.9 * 1.0 - 1.0)
