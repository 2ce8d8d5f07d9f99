"""The PettingZoo and Gymnasium views: API checkers, determinism, errors."""

import warnings

import gymnasium as gym
import numpy as np
import pytest
from pettingzoo.test import parallel_api_test, parallel_seed_test

import rift_env
from rift_env.envs.core import RiftSimulation, agent_name


def test_parallel_api_test():
    env = rift_env.parallel_env(scenario="intersection")
    with warnings.catch_warnings():
        # possible_agents lists every vehicle id an episode could use; most never appear.
        warnings.filterwarnings("ignore", message="No agents present but not all possible_agents")
        parallel_api_test(env, num_cycles=1000)


def test_parallel_seed_test():
    parallel_seed_test(lambda: rift_env.parallel_env(scenario="intersection"))


def test_while_agents_runs_a_whole_scenario():
    env = rift_env.parallel_env()
    obs, infos = env.reset(seed=3)
    assert env.agents and set(obs) == set(env.agents) and set(infos) == set(env.agents)
    assert all("selection" in infos[a] for a in env.agents)
    policy = rift_env.ReferenceLineFollower()
    seen, finished = set(env.agents), set()
    while env.agents:
        obs, rewards, terms, truncs, infos = env.step({a: policy(obs[a]) for a in env.agents})
        for agent in obs:
            assert env.observation_space(agent).contains(obs[agent])
            assert np.isfinite(rewards[agent])
        for agent in env.agents:
            assert agent not in finished
        finished |= {a for a in terms if terms[a] or truncs[a]}
        seen |= set(env.agents)
    assert env.sim.world.scenario_over
    assert seen == finished


def test_new_agents_appear_with_their_first_observation_in_the_same_step():
    env = rift_env.parallel_env(max_cbvs=3)
    obs, _ = env.reset(seed=5)
    policy = rift_env.ReferenceLineFollower()
    appeared = 0
    before = set(env.agents)
    while env.agents:
        obs, rewards, terms, truncs, infos = env.step({a: policy(obs[a]) for a in env.agents})
        new = set(env.agents) - before
        for agent in new:
            appeared += 1
            assert agent in obs and rewards[agent] == 0.0 and not terms[agent] and not truncs[agent]
            assert "selection" in infos[agent]
        before = set(env.agents)
    assert appeared >= 1


@pytest.mark.parametrize("action_type", ["trajectory", "candidates", "continuous"])
def test_gymnasium_check_env(action_type):
    from gymnasium.utils.env_checker import check_env

    env = gym.make("RIFT-Intersection-v0", action_type=action_type)
    check_env(env.unwrapped, skip_render_check=True)


def test_gymnasium_trajectory_with_six_channels():
    from gymnasium.utils.env_checker import check_env

    env = gym.make("RIFT-Intersection-v0", trajectory_channels=6)
    assert env.action_space.shape == (80, 6)
    check_env(env.unwrapped, skip_render_check=True)


def test_sb3_check_env_without_warnings():
    from stable_baselines3.common.env_checker import check_env

    env = gym.make("RIFT-Intersection-v0", action_type="continuous", observation_layout="flat")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped, warn=True)


def test_flat_layout_is_a_reshape_of_the_nested_one():
    nested = gym.make("RIFT-Intersection-v0")
    flat = gym.make("RIFT-Intersection-v0", observation_layout="flat")
    a, _ = nested.reset(seed=3)
    b, _ = flat.reset(seed=3)
    assert flat.observation_space.contains(b)
    for key in a:
        np.testing.assert_array_equal(a[key].reshape(b[key].shape), b[key])
        assert b[key].ndim == 1


def run_episode(seed, action_type="trajectory"):
    env = gym.make("RIFT-Intersection-v0", action_type=action_type)
    obs, info = env.reset(seed=seed)
    env.action_space.seed(seed)
    trace = [(obs, 0.0, False, False, info)]
    done = False
    while not done:
        obs, reward, term, trunc, info = env.step(env.action_space.sample())
        trace.append((obs, reward, term, trunc, info))
        done = term or trunc
    return trace


def assert_same(a, b):
    if isinstance(a, dict):
        assert a.keys() == b.keys()
        for k in a:
            assert_same(a[k], b[k])
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b)
        for x, y in zip(a, b, strict=False):
            assert_same(x, y)
    elif isinstance(a, np.ndarray):
        np.testing.assert_array_equal(a, b)
    else:
        assert a == b


@pytest.mark.parametrize("action_type", ["trajectory", "continuous"])
def test_same_seed_same_episode(action_type):
    first = run_episode(7, action_type)
    second = run_episode(7, action_type)
    assert len(first) > 1
    assert_same(first, second)
    other = run_episode(8, action_type)
    assert len(other) != len(first) or any(
        not np.array_equal(x[0]["agent_history"], y[0]["agent_history"]) for x, y in zip(first, other, strict=False))


def test_gym_episode_is_one_cbv_life():
    env = gym.make("RIFT-Intersection-v0")
    obs, info = env.reset(seed=2)
    ego = info["vehicle_id"]
    policy = rift_env.ReferenceLineFollower()
    while True:
        obs, reward, term, trunc, info = env.step(policy(obs))
        assert info["vehicle_id"] == ego
        if term or trunc:
            break
    assert term == ("release_reason" in info)
    assert trunc == (not term and "scenario_end_reason" in info)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(policy(obs))


# --- errors ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("bad, match", [
    (np.zeros((80, 3)), "shape"),
    (np.zeros((79, 2)), "shape"),
    (np.full((80, 2), np.nan), "NaN"),
    (np.full((80, 2), np.inf), "NaN or inf"),
    (np.full((80, 2), 1e4), "beyond"),
    ("left", "numeric"),
])
def test_bad_trajectory_actions_raise_naming_the_agent(bad, match):
    env = rift_env.parallel_env()
    env.reset(seed=1)
    agent = env.agents[0]
    actions = {a: np.zeros((80, 2)) for a in env.agents}
    actions[agent] = bad
    with pytest.raises(ValueError, match=match) as err:
        env.step(actions)
    assert agent in str(err.value)


@pytest.mark.parametrize("bad, match", [(np.zeros(3), "shape"), (np.array([np.nan, 0]), "NaN"),
                                        (np.array([1.5, 0.0]), r"\[-1, 1\]")])
def test_bad_continuous_actions_raise(bad, match):
    env = gym.make("RIFT-Intersection-v0", action_type="continuous")
    env.reset(seed=1)
    with pytest.raises(ValueError, match=match):
        env.step(bad)


def test_missing_and_unknown_agents_raise():
    env = rift_env.parallel_env()
    env.reset(seed=1)
    with pytest.raises(ValueError, match="no action"):
        env.step({})
    actions = {a: np.zeros((80, 2)) for a in env.agents}
    actions[agent_name(9999)] = np.zeros((80, 2))
    with pytest.raises(ValueError, match="not acting"):
        env.step(actions)


@pytest.mark.parametrize("overrides, field", [
    ({"num_vehicles": -1}, "num_vehicles"),
    ({"delta": 0.0}, "delta"),
    ({"action_type": "teleport"}, "action_type"),
    ({"max_cbvs": 0}, "max_cbvs"),
    ({"dt": float("nan")}, "dt"),
    ({"approach_length": 20.0}, "approach_length"),
    ({"av_policy": 3}, "av_policy"),
    ({"trajectory_channels": 4}, "trajectory_channels"),
    ({"reward_style": "sleepy"}, "reward_style"),
])
def test_bad_config_raises_naming_the_field(overrides, field):
    with pytest.raises(ValueError, match=field):
        rift_env.parallel_env(**overrides)


def test_unknown_config_field_lists_valid_fields():
    with pytest.raises(ValueError, match="unknown config field") as err:
        gym.make("RIFT-Intersection-v0", num_vehicle=3)
    assert "num_vehicles" in str(err.value)


# --- traffic --------------------------------------------------------------------------------------
def test_number_of_vehicles_is_reached_and_drivers_differ():
    # No CBVs: pure traffic. The envs refuse a config that can never select a CBV; the simulation takes it.
    world = RiftSimulation(rift_env.make_config(num_vehicles=40, delta=1e-6)).world
    world.reset(0)
    counts = []
    for _ in range(200):
        world.advance({})
        counts.append(len(world.vehicles) - 1)
        if world.scenario_over:
            break
    assert max(counts) == 40 and np.mean(counts) > 38
    params = {(v.params.speed_factor, v.params.time_headway, v.params.politeness) for v in world.vehicles.values()
              if v.role == "bv"}
    assert len(params) == len([v for v in world.vehicles.values() if v.role == "bv"])


def test_av_policy_drives_the_av():
    calls = []

    def av_policy(obs):
        calls.append(obs["reference_lines_mask"].sum())
        return rift_env.ReferenceLineFollower(target_speed=8.0)(obs)

    env = rift_env.parallel_env(av_policy=av_policy)
    obs, _ = env.reset(seed=4)
    for _ in range(5):
        if not env.agents:
            break
        obs, *_ = env.step({a: np.zeros((80, 2)) for a in env.agents})
    assert len(calls) >= 5 and min(calls) >= 1
    assert env.sim.world.av_external


def test_episode_ends_at_the_time_limit():
    env = rift_env.parallel_env(episode_duration_s=3.0, cbv_warmup_s=0.0, delta=60.0)
    obs, _ = env.reset(seed=0)
    while env.agents:
        last = list(env.agents)
        obs, rewards, terms, truncs, infos = env.step({a: np.zeros((80, 2)) for a in env.agents})
    world = env.sim.world
    # 3 s at dt = 0.1: the scenario ends by its time limit after exactly 30 steps (the AV can neither
    # reach its goal nor be blocked that soon), and the CBVs of the last step are truncated, not terminated
    assert world.end_reason == "time_limit"
    assert world.step_count == 30 and world.time_s == pytest.approx(3.0)
    assert all(truncs[a] and not terms[a] for a in last)
