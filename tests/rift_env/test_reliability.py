"""Regression tests of the reliability fixes: transactional steps, validation of the user callables'
outputs, of configs, of seeds and of ``forward_simulate``'s ``line_of``."""

from __future__ import annotations

import dataclasses

import gymnasium as gym
import numpy as np
import pytest

import rift_env
from rift_env.config import FIELD_SECTIONS, EnvConfig, cbv_selection_problems, make_config
from rift_env.envs.core import RiftSimulation

FOLLOWER = rift_env.ReferenceLineFollower()
SMALL = dict(num_vehicles=16, max_cbvs=3)
SEED = 5  # with SMALL, two CBVs act together after a few steps


def follower_actions(obs: dict) -> dict:
    return {a: FOLLOWER(o) for a, o in obs.items()}


def run_until_two_agents(env, seed: int = SEED, max_steps: int = 300):
    """Reset and step with the follower until at least two agents act; returns the observations and the
    number of steps taken."""
    obs, _ = env.reset(seed=seed)
    for step in range(max_steps):
        if len(env.agents) >= 2:
            return obs, step
        obs, *_ = env.step({a: FOLLOWER(obs[a]) for a in env.agents})
    raise AssertionError("no step with two agents")


def play_out(env, obs, steps: int = 30) -> list:
    """Step with the follower and record (observations, rewards) per step."""
    trace = []
    for _ in range(steps):
        if not env.agents:
            break
        obs, rewards, *_ = env.step({a: FOLLOWER(obs[a]) for a in env.agents})
        trace.append((obs, rewards))
    return trace


def assert_same_trace(a: list, b: list) -> None:
    assert len(a) == len(b) and len(a) > 0
    for (obs_a, rew_a), (obs_b, rew_b) in zip(a, b, strict=True):
        assert rew_a == rew_b
        assert obs_a.keys() == obs_b.keys()
        for agent in obs_a:
            for key in obs_a[agent]:
                np.testing.assert_array_equal(obs_a[agent][key], obs_b[agent][key])


# --- transactional steps -------------------------------------------------------------------------------
@pytest.mark.parametrize("action_type", ["trajectory", "continuous"])
def test_rejected_parallel_step_changes_nothing(action_type):
    follower = rift_env.ReferenceLineFollower(action_type=action_type)
    bad = np.full((80, 2), np.nan) if action_type == "trajectory" else np.array([np.nan, 0.0])

    def until_two(env):
        obs, _ = env.reset(seed=SEED)
        while len(env.agents) < 2:
            obs, *_ = env.step({a: follower(obs[a]) for a in env.agents})
        return obs

    clean = rift_env.parallel_env(action_type=action_type, **SMALL)
    obs = until_two(clean)
    clean_trace = []
    for _ in range(30):
        if not clean.agents:
            break
        obs, rewards, *_ = clean.step({a: follower(obs[a]) for a in clean.agents})
        clean_trace.append((obs, rewards))

    env = rift_env.parallel_env(action_type=action_type, **SMALL)
    obs = until_two(env)
    world = env.sim.world
    first, second = env.agents[:2]
    before = {vid: (s.tracking.copy(), s.trajectory) for vid, s in world.cbvs.items()}
    step_count = world.step_count
    actions = {a: follower(obs[a]) for a in env.agents}
    with pytest.raises(ValueError, match=second):
        env.step({**actions, second: bad})
    assert world.step_count == step_count
    for vid, (tracking, trajectory) in before.items():
        np.testing.assert_array_equal(world.cbvs[vid].tracking.integral, tracking.integral)
        np.testing.assert_array_equal(world.cbvs[vid].tracking.previous_error, tracking.previous_error)
        assert world.cbvs[vid].trajectory is trajectory
    assert env.agents[:2] == [first, second]
    retry_trace = []
    for _ in range(30):
        if not env.agents:
            break
        obs, rewards, *_ = env.step({a: follower(obs[a]) for a in env.agents})
        retry_trace.append((obs, rewards))
    assert_same_trace(retry_trace, clean_trace)


def test_rejected_gym_step_with_a_bad_background_cbv_action_changes_nothing():
    fail = {"now": False}

    def background(obs):
        return np.full((80, 2), np.nan) if fail["now"] else FOLLOWER(obs)

    def until_background(env):
        obs, info = env.reset(seed=SEED)
        while len(env.unwrapped.sim.world.cbvs) < 2:
            obs, *_ = env.step(FOLLOWER(obs))
        return obs

    def play(env, obs):
        trace = []
        for _ in range(30):
            obs, reward, term, trunc, _ = env.step(FOLLOWER(obs))
            trace.append(({"ego": obs}, {"ego": reward}))
            if term or trunc:
                break
        return trace

    clean = gym.make("RIFT-Intersection-v0", background_cbv_policy=background, **SMALL)
    clean_trace = play(clean, until_background(clean))
    env = gym.make("RIFT-Intersection-v0", background_cbv_policy=background, **SMALL)
    obs = until_background(env)
    ego = env.unwrapped.ego
    integral = env.unwrapped.sim.world.cbvs[ego].tracking.integral.copy()
    fail["now"] = True
    with pytest.raises(ValueError, match="NaN") as err:
        env.step(FOLLOWER(obs))
    np.testing.assert_array_equal(env.unwrapped.sim.world.cbvs[ego].tracking.integral, integral)
    fail["now"] = False
    assert_same_trace(play(env, obs), clean_trace)
    assert "background_cbv_policy's trajectory action for background CBV" in str(err.value)


def test_invalid_av_policy_output_is_rejected_before_anything_changes():
    fail = {"now": False}

    def av_policy(obs):
        action = FOLLOWER(obs)
        if fail["now"]:
            action[3, 1] = np.inf
        return action

    env = rift_env.parallel_env(av_policy=av_policy, **SMALL)
    obs, _ = env.reset(seed=SEED)
    obs = play_out(env, obs, 5)[-1][0]
    world = env.sim.world
    state = {vid: (s.tracking.copy(), s.trajectory) for vid, s in world.cbvs.items()}
    av_tracking = env.sim.av_tracking.copy()
    fail["now"] = True
    with pytest.raises(ValueError, match="NaN") as err:
        env.step(follower_actions(obs))
    fail["now"] = False
    for vid, (tracking, trajectory) in state.items():
        np.testing.assert_array_equal(world.cbvs[vid].tracking.integral, tracking.integral)
        np.testing.assert_array_equal(world.cbvs[vid].tracking.previous_error, tracking.previous_error)
        assert world.cbvs[vid].trajectory is trajectory
    np.testing.assert_array_equal(env.sim.av_tracking.integral, av_tracking.integral)
    retry = play_out(env, obs, 10)
    clean = rift_env.parallel_env(av_policy=av_policy, **SMALL)
    obs, _ = clean.reset(seed=SEED)
    obs = play_out(clean, obs, 5)[-1][0]
    assert_same_trace(retry, play_out(clean, obs, 10))
    assert "av_policy's trajectory action for the AV contains NaN or inf at index (3, 1)" in str(err.value)


@pytest.mark.parametrize("actions", [None, [], [np.zeros((80, 2))], "cbv_1", 3])
def test_actions_that_are_not_a_dict_raise_value_error(actions):
    env = rift_env.parallel_env(**SMALL)
    env.reset(seed=1)
    with pytest.raises(ValueError, match="actions must be a dict"):
        env.step(actions)


def test_unknown_agent_keys_of_any_type_raise_value_error():
    env = rift_env.parallel_env(**SMALL)
    obs, _ = env.reset(seed=1)
    actions = follower_actions(obs)
    actions[7] = np.zeros((80, 2))
    with pytest.raises(ValueError, match="not acting"):
        env.step(actions)


def test_failure_after_the_world_advanced_ends_the_episode():
    calls = {"n": 0}
    lattice = rift_env.candidates.LatticeGenerator()

    def generator(obs):
        calls["n"] += 1
        if calls["n"] > 3:
            raise RuntimeError("generator broke")
        return lattice(obs)

    env = rift_env.parallel_env(action_type="candidates", candidate_generator=generator, **SMALL)
    env.reset(seed=SEED)
    with pytest.raises(RuntimeError, match="generator broke"):
        for _ in range(10):
            env.step({a: 0 for a in env.agents})
    with pytest.raises(RuntimeError, match="reset"):
        env.step({})
    calls["n"] = -10_000
    env.reset(seed=SEED)
    assert env.agents


# --- user callables ----------------------------------------------------------------------------------
G, T = 48, 80


def lattice_with(change):
    lattice = rift_env.candidates.LatticeGenerator()

    def generator(obs):
        traj, mask = lattice(obs)
        return change(traj.copy(), mask.copy())

    return generator


def set_mask(value, index=3):
    def change(traj, mask):
        mask[index] = value
        return traj, mask
    return change


@pytest.mark.parametrize("change, match", [
    (set_mask(np.nan), r"candidate_generator .*mask with NaN or inf at index 3"),
    (set_mask(np.inf), r"mask with NaN or inf at index 3"),
    (set_mask(0.5), r"mask with 0.5 at index 3; mask values must be 0 or 1"),
    (set_mask(2.0), r"mask with 2.0 at index 3"),
    (set_mask(-1.0), r"mask with -1.0 at index 3"),
    (lambda traj, mask: (traj, np.zeros(G)), "without any valid candidate"),
    (lambda traj, mask: (traj, mask[:-1]), r"mask of shape \(48,\)"),
    (lambda traj, mask: (traj, "all"), "mask"),
    (lambda traj, mask: (traj[:-1], mask), r"trajectories of shape \(48, 80, 2 \| 6\)"),
    (lambda traj, mask: (np.where(np.arange(G)[:, None, None] == 5, np.nan, traj), mask),
     r"trajectories that contains NaN or inf at index \(5, 0, 0\)"),
    (lambda traj, mask: (traj * 1e3 + 500.0, mask), "beyond"),
    (lambda traj, mask: traj, r"\(trajectories, mask\) pair"),
    (lambda traj, mask: (traj, mask, None), r"\(trajectories, mask\) pair"),
])
def test_candidate_generator_output_is_checked(change, match):
    env = rift_env.parallel_env(action_type="candidates", candidate_generator=lattice_with(change), **SMALL)
    with pytest.raises(ValueError, match=match) as err:
        env.reset(seed=1)
    assert "candidate_generator" in str(err.value)


def test_candidate_generator_may_return_a_boolean_or_integer_mask():
    for dtype in (bool, np.int64, np.float64):
        gen = lattice_with(lambda traj, mask, dtype=dtype: (traj, mask.astype(dtype)))
        env = rift_env.parallel_env(action_type="candidates", candidate_generator=gen, **SMALL)
        obs, _ = env.reset(seed=1)
        for o in obs.values():
            assert o["candidates_mask"].dtype == np.float32
            assert set(np.unique(o["candidates_mask"])) <= {0.0, 1.0}
            assert env.observation_space(env.agents[0]).contains(o)


@pytest.mark.parametrize("av_action_type, bad, match", [
    ("trajectory", np.zeros((79, 2)), "shape"),
    ("trajectory", "fast", "numeric"),
    ("continuous", np.array([2.0, 0.0]), r"\[-1, 1\]"),
    ("continuous", np.array([0.0, np.nan]), "NaN or inf at index 1"),
])
def test_av_policy_errors_name_the_callable(av_action_type, bad, match):
    env = rift_env.parallel_env(av_policy=lambda obs: bad, av_action_type=av_action_type, **SMALL)
    with pytest.raises(ValueError, match=match) as err:
        env.reset(seed=1)
    assert "av_policy" in str(err.value)


def test_trajectory_action_errors_give_the_first_bad_index():
    env = gym.make("RIFT-Intersection-v0", trajectory_channels=6)
    env.reset(seed=1)
    action = np.zeros((80, 6))
    action[:, 2] = 1.0
    action[12, 3] = 1.5
    with pytest.raises(ValueError, match=r"cos, sin.*index \(12, 1\)"):
        env.step(action)
    action[12, 3] = 0.0
    action[40, 4] = 99.0
    with pytest.raises(ValueError, match=r"velocities beyond .*index \(40, 0\)"):
        env.step(action)


# --- configs -------------------------------------------------------------------------------------------
def test_integer_fields_refuse_floats():
    for field in ("trajectory_channels", "num_vehicles", "max_cbvs", "n_lon", "history_frames", "trajectory_length",
                  "cbv_selection_interval", "max_vehicle_ids", "max_agents"):
        value = float(getattr(getattr(EnvConfig(), FIELD_SECTIONS[field]), field))
        with pytest.raises(ValueError, match=field):
            make_config(**{field: value})


def test_numpy_scalars_are_accepted_and_stored_as_python_types():
    cfg = make_config(num_vehicles=np.int64(24), dt=np.float32(0.1), trajectory_channels=np.int32(6),
                      delta=np.float64(12.0), bv_politeness=[np.float32(0.1), 0.3], action_type=np.str_("continuous"))
    assert type(cfg.traffic.num_vehicles) is int and cfg.traffic.num_vehicles == 24
    assert type(cfg.episode.dt) is float and cfg.episode.dt == pytest.approx(0.1)
    assert type(cfg.action.trajectory_channels) is int and cfg.action.trajectory_channels == 6
    assert type(cfg.cbv.delta) is float
    assert cfg.traffic.bv_politeness == pytest.approx((0.1, 0.3)) and type(cfg.traffic.bv_politeness) is tuple
    assert all(type(x) is float for x in cfg.traffic.bv_politeness)
    assert type(cfg.action.action_type) is str
    assert type(make_config(max_acceleration=4).action.max_acceleration) is float
    hash(cfg)  # frozen and hashable


@pytest.mark.parametrize("overrides, field", [
    ({"dt": 10**400}, "dt"),
    ({"dt": "0.1"}, "dt"),
    ({"delta": np.array([1.0])}, "delta"),
    ({"n_lon": True}, "n_lon"),
    ({"scenario": ["intersection"]}, "scenario"),
    ({"bv_politeness": (0.1,)}, "bv_politeness"),
    ({"reward_style": 1}, "reward_style"),
])
def test_bad_values_raise_value_error_naming_the_field(overrides, field):
    with pytest.raises(ValueError, match=field):
        make_config(**overrides)


@pytest.mark.parametrize("overrides, field", [
    ({"num_vehicles": 0}, "num_vehicles"),
    ({"delta": 1e-9}, "delta"),
    ({"delta": 3.9}, "delta"),
    ({"cbv_distance_range": (0.0, 0.0)}, "cbv_distance_range"),
    ({"cbv_distance_range": (30.0, 30.0)}, "cbv_distance_range"),
    ({"cbv_distance_range": (200.0, 300.0)}, "interaction_max_distance"),
    ({"cbv_distance_range": (120.0, 300.0), "interaction_horizon": 40.0, "interaction_max_distance": 500.0},
     "2 \\* interaction_horizon \\+ delta"),
    ({"cbv_distance_range": (600.0, 700.0), "interaction_horizon": 400.0, "interaction_max_distance": 900.0,
      "delta": 300.0}, "diameter"),
    ({"cbv_warmup_s": 50.0}, "cbv_warmup_s"),
    ({"cbv_selection_interval": 500}, "cbv_selection_interval"),
    ({"interaction_horizon": 3.0}, "interaction_horizon"),
    ({"interaction_cone_deg": 0.0}, "interaction_cone_deg"),
])
def test_configs_that_can_never_select_a_cbv_are_refused_by_the_envs(overrides, field):
    make_config(**overrides)  # a valid config (pure traffic, hand-built scenes) ...
    with pytest.raises(ValueError, match=f"never select a CBV.*{field}"):
        rift_env.parallel_env(**overrides)  # ... but no environment: it would never have an agent
    with pytest.raises(ValueError, match=field):
        gym.make("RIFT-Intersection-v0", **overrides)
    sim = RiftSimulation(make_config(**overrides))
    with pytest.raises(ValueError, match=field):
        sim.reset(0)
    sim.reset_traffic(0)  # rule-based traffic runs


def test_default_and_boundary_configs_can_select():
    assert cbv_selection_problems(EnvConfig()) == ()
    cfg = make_config(delta=4.0, cbv_distance_range=(0.0, 1.0), cbv_warmup_s=39.7, cbv_selection_interval=1)
    assert cbv_selection_problems(cfg) == ()
    assert cbv_selection_problems(make_config(cbv_warmup_s=39.9, cbv_selection_interval=1)) == ()
    assert cbv_selection_problems(make_config(cbv_warmup_s=40.0, cbv_selection_interval=1)) != ()


# --- seeds ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("seed", [-1, 2**63, 1.5, "3", True, np.array([1, 2])])
def test_bad_seeds_raise_naming_the_seed(seed):
    env = rift_env.parallel_env(**SMALL)
    with pytest.raises(ValueError, match="seed"):
        env.reset(seed=seed)
    gym_env = gym.make("RIFT-Intersection-v0", **SMALL)
    with pytest.raises(ValueError, match="seed"):
        gym_env.reset(seed=seed)


def test_numpy_integer_seeds_equal_python_ones():
    a, b = rift_env.parallel_env(**SMALL), rift_env.parallel_env(**SMALL)
    obs_a, _ = a.reset(seed=np.int64(4))
    obs_b, _ = b.reset(seed=4)
    assert a.episode_seed == 4 and type(a.episode_seed) is int
    for agent in obs_a:
        np.testing.assert_array_equal(obs_a[agent]["agent_history"], obs_b[agent]["agent_history"])
    g = gym.make("RIFT-Intersection-v0", **SMALL)
    _, info = g.reset(seed=np.uint32(4))
    assert info["episode_seed"] == 4
    big = rift_env.parallel_env(**SMALL)
    big.reset(seed=2**63 - 1)
    assert big.agents


# --- forward simulation --------------------------------------------------------------------------------
@pytest.mark.parametrize("line_of, match", [
    (np.full(48, 9), r"\[0, 4\), got 9 at index 0"),
    (np.full(48, -1), r"\[0, 4\)"),
    (np.zeros(47, dtype=int), r"shape \(48,\)"),
    (np.zeros(48), "integers"),
    (np.zeros((48, 1), dtype=int), "shape"),
])
def test_forward_simulate_checks_line_of(line_of, match):
    env = rift_env.parallel_env(action_type="candidates", **SMALL)
    obs, _ = env.reset(seed=1)
    agent = env.agents[0]
    with pytest.raises(ValueError, match=match) as err:
        env.forward_simulate(agent, obs[agent]["candidates"], line_of=line_of)
    assert "line_of" in str(err.value)


def test_forward_simulate_refuses_padded_lines_and_accepts_valid_ones():
    env = rift_env.parallel_env(action_type="candidates", **SMALL)
    obs, _ = env.reset(seed=1)
    agent = env.agents[0]
    mask = obs[agent]["reference_lines_mask"]
    cands = obs[agent]["candidates"]
    result = env.forward_simulate(agent, cands, line_of=np.zeros(48, dtype=np.int32))
    assert np.all(result.reference_line == 0)
    padded = np.flatnonzero(mask == 0)
    if padded.size:
        with pytest.raises(ValueError, match="padded reference line"):
            env.forward_simulate(agent, cands, line_of=np.full(48, padded[0]))
    with pytest.raises(ValueError, match="horizon"):
        env.forward_simulate(agent, cands, horizon=np.int64(0))
    assert env.forward_simulate(agent, cands, horizon=np.int64(20)).rewards.shape == (48, 20)
    with pytest.raises(ValueError, match="gamma"):
        env.forward_simulate(agent, cands, gamma="high")


def test_config_normalisation_keeps_replace_working():
    cfg = make_config(num_vehicles=np.int64(10))
    again = dataclasses.replace(cfg, cbv=dataclasses.replace(cfg.cbv, max_cbvs=np.int64(2)))
    assert type(again.cbv.max_cbvs) is int and again.traffic.num_vehicles == 10
