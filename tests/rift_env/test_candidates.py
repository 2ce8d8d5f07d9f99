"""Candidate actions: the lattice, user generators, the Discrete action type, SB3 PPO on it."""

import gymnasium as gym
import numpy as np
import pytest

import rift_env
from rift_env.candidates import LatticeGenerator, speed_profile


def test_speed_profile_reaches_its_target_at_the_given_rates():
    s = speed_profile(10.0, 0.0, 80, 0.1, 2.0, 3.0)  # stop from 10 m/s at 3 m/s2
    v = np.diff(np.concatenate([[0.0], s])) / 0.1
    assert s[-1] == pytest.approx(10.0 ** 2 / (2 * 3.0), abs=0.2)
    assert np.all(np.diff(s) >= -1e-12) and v[-1] == pytest.approx(0.0, abs=1e-9)
    up = speed_profile(0.0, 8.0, 80, 0.1, 2.0, 3.0)
    assert (up[-1] - up[-2]) / 0.1 == pytest.approx(8.0)


def scalar_speed_profile(v0, target, steps, dt, accel, decel):
    """The loop ``speed_profile`` ran before it was compiled."""
    v, s, out = max(v0, 0.0), 0.0, np.empty(steps)
    for t in range(steps):
        rate = accel if target > v else -decel
        v_next = min(v + rate * dt, target) if rate > 0 else max(v + rate * dt, target)
        s += 0.5 * (v + v_next) * dt
        v = v_next
        out[t] = s
    return out


def test_the_lattice_is_the_one_profile_one_line_at_a_time_loop_bit_for_bit():
    from rift_env.policies import interpolate_polyline

    env = rift_env.parallel_env(action_type="candidates", max_cbvs=2)
    generator = LatticeGenerator(n_lon=7, horizon=45, speed_limit=11.0)
    rng = np.random.default_rng(0)
    checked = 0
    obs, _ = env.reset(seed=5)
    for _ in range(40):
        for o in obs.values():
            v0 = float(o["current_state"][0])
            for target in [*generator.target_speeds, float(rng.uniform(0.0, 20.0))]:
                np.testing.assert_array_equal(speed_profile(v0, target, 45, 0.1, 2.0, 3.0),
                                              scalar_speed_profile(v0, target, 45, 0.1, 2.0, 3.0))
            got, mask = generator(o)
            want = np.zeros((generator.max_lines, 7, 45, 2), dtype=np.float32)
            for r in range(generator.max_lines):
                pts = LatticeGenerator._line_points(o, r)
                for m, target in enumerate(generator.target_speeds):
                    want[r, m] = interpolate_polyline(pts, scalar_speed_profile(v0, target, 45, 0.1, 2.0, 3.0))
            np.testing.assert_array_equal(got, want.reshape(-1, 45, 2))
            for r, m in [(0, 0), (0, 6), (generator.max_lines - 1, 3)]:
                np.testing.assert_array_equal(generator.candidate(o, r, m), got[r * 7 + m])
            checked += 1
        obs, _, terms, truncs, _ = env.step({a: env.action_space(a).sample() for a in env.agents})
        if not env.agents:
            obs, _ = env.reset(seed=6)
    assert checked > 40


def test_lattice_spans_stop_to_above_the_speed_limit_on_every_line():
    env = rift_env.parallel_env(action_type="candidates")
    obs, _ = env.reset(seed=3)
    o = obs[env.agents[0]]
    cands, mask = o["candidates"], o["candidates_mask"]
    g = env.config.num_candidates
    assert cands.shape == (g, 80, 2) and mask.shape == (g,) and g == 4 * 12
    n_lines = int(o["reference_lines_mask"].sum())
    assert mask.sum() == 12 * n_lines
    speeds = LatticeGenerator().target_speeds
    assert speeds[0] == 0.0 and speeds[-1] > env.config.scenario_config.speed_limit
    lengths = np.linalg.norm(np.diff(cands[:12], axis=1), axis=2).sum(axis=1)
    assert np.all(np.diff(lengths) > 0)  # faster profiles go further
    # padded rows repeat the first line's candidates
    np.testing.assert_array_equal(cands[12 * n_lines:], np.tile(cands[:12], (4 - n_lines, 1, 1)))
    # candidates lie on their reference line (as far as the line goes)
    line = o["reference_lines"][0][o["reference_line_points_mask"][0] > 0, :2].astype(np.float64)
    a, b = line[:-1], line[1:]
    for p in cands[6].astype(np.float64):
        u = np.clip(np.einsum("ij,ij->i", p - a, b - a) / np.einsum("ij,ij->i", b - a, b - a), 0, 1)
        assert np.min(np.linalg.norm(a + u[:, None] * (b - a) - p, axis=1)) < 1e-3


def test_user_generator_replaces_the_lattice_and_is_checked():
    calls = []

    def straight_ahead(obs):
        calls.append(1)
        t = np.arange(1, 81) * 0.1
        speeds = np.linspace(0.0, 15.0, 48)
        traj = np.stack([speeds[:, None] * t[None], np.zeros((48, 80))], axis=-1)
        return traj, np.ones(48)

    env = rift_env.parallel_env(action_type="candidates", candidate_generator=straight_ahead)
    obs, _ = env.reset(seed=3)
    agent = env.agents[0]
    np.testing.assert_allclose(obs[agent]["candidates"][47, -1], [120.0, 0.0], atol=1e-4)
    env.step({a: 47 for a in env.agents})
    assert calls

    bad = rift_env.parallel_env(action_type="candidates", candidate_generator=lambda obs: (np.zeros((3, 80, 2)), None))
    with pytest.raises(ValueError, match="candidate_generator"):
        bad.reset(seed=3)


@pytest.mark.parametrize("action, match", [(48, r"\[0, 48\)"), (-1, r"\[0, 48\)"), (2.5, "integer"),
                                           (np.zeros(2, dtype=int), "integer")])
def test_bad_candidate_index_raises(action, match):
    env = gym.make("RIFT-Intersection-v0", action_type="candidates")
    env.reset(seed=1)
    with pytest.raises(ValueError, match=match):
        env.step(action)


def test_chosen_candidate_is_executed_as_a_trajectory():
    env_a = rift_env.parallel_env(action_type="candidates")
    env_b = rift_env.parallel_env()
    obs_a, _ = env_a.reset(seed=6)
    env_b.reset(seed=6)
    agent = env_a.agents[0]
    actions_a = {a: 7 for a in env_a.agents}
    actions_b = {a: obs_a[a]["candidates"][7] for a in env_a.agents}
    _, ra, *_ = env_a.step(actions_a)
    _, rb, *_ = env_b.step(actions_b)
    assert ra[agent] == pytest.approx(rb[agent], abs=1e-5)


def test_sb3_ppo_trains_on_candidates():
    from stable_baselines3 import PPO

    env = gym.make("RIFT-Intersection-v0", action_type="candidates", observation_layout="flat")
    model = PPO("MultiInputPolicy", env, n_steps=64, batch_size=32, n_epochs=1, seed=0, device="cpu", verbose=0)
    model.learn(total_timesteps=64)
    obs, _ = env.reset(seed=9)
    action, _ = model.predict(obs, deterministic=True)
    assert env.action_space.contains(int(action))
