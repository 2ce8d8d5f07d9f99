"""PettingZoo conventions: seed tests on every scenario, fixed agents (slots), the box layout, AEC
factories, max_cycles, scenario-end flags, policy import paths, unknown options."""

from __future__ import annotations

import dataclasses
import functools
import types
import warnings

import gymnasium as gym
import numpy as np
import pytest
from pettingzoo.test import api_test, max_cycles_test, parallel_api_test, parallel_seed_test, seed_test

import rift_env
from rift_env.candidates import LatticeGenerator
from rift_env.config import UnknownFieldError, make_config
from rift_env.envs.parallel import max_cbv_vehicle_id
from rift_env.features.layout import box_fields, split_box
from rift_env.scenario import SCENARIOS

POLICY = rift_env.ReferenceLineFollower()


# by default the intersection with 2 and 3 CBVs, the merge and the roundabout with 3 (the longest
# scenarios, highway and town, and every other pair with -m slow)
SEED_TEST_DEFAULT = {("intersection", 2), ("intersection", 3), ("merge", 3), ("roundabout", 3)}
SEED_TEST_GRID = [pytest.param(scenario, max_cbvs, marks=() if (scenario, max_cbvs) in SEED_TEST_DEFAULT
                               else pytest.mark.slow)
                  for scenario in sorted(SCENARIOS) for max_cbvs in (2, 3)]


@pytest.mark.parametrize("scenario, max_cbvs", SEED_TEST_GRID)
def test_seed_tests_pass_on_every_scenario(scenario, max_cbvs):
    parallel_seed_test(lambda: rift_env.parallel_env(scenario, max_cbvs=max_cbvs))
    seed_test(lambda: rift_env.env(scenario, max_cbvs=max_cbvs))


@pytest.mark.parametrize("layout", ["nested", "box"])
def test_seed_tests_pass_with_slots(layout):
    parallel_seed_test(lambda: rift_env.parallel_env(agent_ids="slots", max_cbvs=3, observation_layout=layout))
    seed_test(lambda: rift_env.env(agent_ids="slots", max_cbvs=3, observation_layout=layout))


def test_api_tests_of_both_agent_ids_and_the_aec_factories():
    parallel_api_test(rift_env.parallel_env(agent_ids="slots", observation_layout="box"), num_cycles=300)
    api_test(rift_env.env(agent_ids="slots"), num_cycles=60)
    with warnings.catch_warnings():
        # possible_agents lists every vehicle id that can become a CBV; most never do.
        warnings.filterwarnings("ignore", message="No agents present but not all possible_agents")
        api_test(rift_env.env(), num_cycles=60)
    raw = rift_env.raw_env(agent_ids="slots")
    assert isinstance(raw.unwrapped, rift_env.RiftParallelEnv) and raw.possible_agents == ["cbv_0", "cbv_1"]


def test_max_cycles_test_passes_with_slots():
    module = types.SimpleNamespace(parallel_env=functools.partial(rift_env.parallel_env, agent_ids="slots"),
                                   env=functools.partial(rift_env.env, agent_ids="slots"))
    max_cycles_test(module)


def test_max_cycles_truncates_every_agent_in_both_views():
    env = rift_env.parallel_env(max_cycles=7, max_cbvs=3)
    obs, _ = env.reset(seed=2)
    for step in range(7):
        assert env.agents, f"the episode ended before max_cycles, at step {step}"
        obs, rewards, terms, truncs, infos = env.step({a: POLICY(obs[a]) for a in env.agents})
    assert not env.agents
    assert all(truncs[a] or terms[a] for a in obs)
    assert {i["scenario_end_reason"] for i in infos.values()} == {"max_cycles"}
    gym_env = gym.make("RIFT-Intersection-v0", max_cycles=3, action_type="continuous")
    gym_env.reset(seed=0)
    flags = [gym_env.step(np.zeros(2, np.float32))[2:4] for _ in range(3)]
    assert flags[-1] == (False, True) or flags[-1][0]
    for bad in (0, 2.0, "3"):
        with pytest.raises(ValueError, match="max_cycles"):
            make_config(max_cycles=bad)


def test_possible_agents_are_the_vehicle_ids_that_can_become_cbvs():
    assert len(rift_env.parallel_env().possible_agents) == 399  # capped by max_vehicle_ids
    short = {"episode_duration_s": 6.0, "num_vehicles": 20, "max_cbvs": 3, "cbv_warmup_s": 0.2}
    env = rift_env.parallel_env(**short)
    bound = max_cbv_vehicle_id(env.config)
    assert bound == 20 + 59 and env.possible_agents == [f"cbv_{i}" for i in range(1, bound + 1)]
    for seed in range(3):
        obs, _ = env.reset(seed=seed)
        seen = set(obs)
        while env.agents:
            obs, *_ = env.step({a: POLICY(obs[a]) for a in env.agents})
            seen |= set(obs)
        assert seen <= set(env.possible_agents)
    with pytest.raises(ValueError, match="not a possible agent"):
        env.action_space(f"cbv_{bound + 1}")


def test_slots_are_present_until_the_scenario_ends_and_say_what_they_hold():
    env = rift_env.parallel_env(agent_ids="slots", max_cbvs=3, num_vehicles=16)
    assert env.possible_agents == ["cbv_0", "cbv_1", "cbv_2"]
    obs, infos = env.reset(seed=5)
    assert env.agents == env.possible_agents and set(obs) == set(infos) == set(env.agents)
    handovers = releases = empty_steps = 0
    holder = {a: infos[a]["vehicle_id"] for a in env.agents}
    while env.agents:
        assert env.agents == env.possible_agents
        # Empty slots' actions are ignored: anything (or nothing) may be given.
        actions = {a: POLICY(obs[a]) if infos[a]["active"] else "ignored" for a in env.agents}
        obs, rewards, terms, truncs, infos = env.step(actions)
        assert set(obs) == set(rewards) == set(infos) == set(env.possible_agents)
        for agent in env.possible_agents:
            info, o = infos[agent], obs[agent]
            assert env.observation_space(agent).contains(o)
            assert o["active"][0] == float(info["active"])
            if not info["active"]:
                empty_steps += 1
                assert all(not np.any(v) for v in o.values()) and info["vehicle_id"] is None
                if "released" not in info:
                    assert rewards[agent] == 0.0
            if "released" in info:
                releases += 1
                released = info["released"]
                assert released["vehicle_id"] == holder[agent]
                assert released["release_reason"] in ("collision", "route_end", "lost")
                assert released["final_observation"]["active"][0] == 1.0
            if info["new_cbv"]:
                handovers += 1
                assert info["active"] and info["vehicle_id"] != holder[agent] and "selection" in info
            elif info["active"]:
                assert info["vehicle_id"] == holder[agent]
            holder[agent] = info["vehicle_id"]
        assert not any(terms.values())
        assert all(truncs.values()) == (not env.agents) and (any(truncs.values()) == (not env.agents))
    assert handovers >= 1 and releases >= 1 and empty_steps >= 1
    assert {i["scenario_end_reason"] for i in infos.values()} == {env.sim.world.end_reason}


def test_slots_refuse_bad_actions_of_active_slots():
    env = rift_env.parallel_env(agent_ids="slots", max_cbvs=2)
    obs, infos = env.reset(seed=0)
    active = [a for a in env.agents if infos[a]["active"]]
    with pytest.raises(ValueError, match="no action given"):
        env.step({})
    with pytest.raises(ValueError, match=f"action of {active[0]}"):
        env.step({a: np.full((80, 2), np.nan) for a in active})
    with pytest.raises(ValueError, match="not acting"):
        env.step({"cbv_7": np.zeros((80, 2))})
    env.step({a: POLICY(obs[a]) for a in active})  # the failed steps changed nothing


def _world_trace(env, seed: int, steps: int = 120) -> list:
    """(time, sorted (vehicle id, reward)) of every step under the line follower."""
    obs, infos = env.reset(seed=seed)
    trace = []
    for _ in range(steps):
        if not env.agents:
            break
        if env.slots:
            actions = {a: POLICY(obs[a]) for a in env.agents if infos[a]["active"]}
        else:
            actions = {a: POLICY(obs[a]) for a in env.agents}
        obs, rewards, terms, truncs, infos = env.step(actions)
        if env.slots:
            drove = {a: (i["released"] if "released" in i else i)["vehicle_id"] for a, i in infos.items()
                     if "released" in i or (i["active"] and not i["new_cbv"])}
        else:
            drove = {a: i["vehicle_id"] for a, i in infos.items() if "speed" in i}
        trace.append((env.sim.world.step_count, sorted((vid, round(rewards[a], 9)) for a, vid in drove.items())))
    return trace


def test_slots_and_vehicles_run_the_same_episode():
    for seed in (1, 5):
        vehicles = _world_trace(rift_env.parallel_env(max_cbvs=3, num_vehicles=16), seed)
        slots = _world_trace(rift_env.parallel_env(max_cbvs=3, num_vehicles=16, agent_ids="slots"), seed)
        assert vehicles == slots and len(vehicles) > 10


def test_scenario_end_flags_follow_the_documented_rule():
    env = rift_env.parallel_env(max_cbvs=3)
    for seed in range(3):
        obs, _ = env.reset(seed=seed)
        while env.agents:
            obs, rewards, terms, truncs, infos = env.step({a: POLICY(obs[a]) for a in env.agents})
            for agent in obs:
                assert terms[agent] == ("release_reason" in infos[agent])
                assert not (terms[agent] and truncs[agent])
        # the last step: every agent is done; those whose CBV did not end are truncated
        assert all(terms[a] or truncs[a] for a in obs)
        assert all(truncs[a] for a in obs if not terms[a])
        assert all("scenario_end_reason" in infos[a] for a in obs)


@pytest.mark.parametrize("overrides", [{}, {"agent_ids": "slots"}, {"action_type": "candidates"}])
def test_box_layout_is_the_nested_arrays_in_the_documented_order(overrides):
    box_env = rift_env.parallel_env(observation_layout="box", max_cbvs=2, **overrides)
    nested_env = rift_env.parallel_env(observation_layout="nested", max_cbvs=2, **overrides)
    fields = box_fields(box_env.config)
    names = [f.name for f in fields]
    expected = ["agent_history", "agent_history_mask", "agent_mask", "agent_category", "current_state", "map",
                "map_mask", "reference_lines", "reference_lines_mask", "reference_line_points_mask"]
    if overrides.get("agent_ids") == "slots":
        expected = ["active", *expected]
    if overrides.get("action_type") == "candidates":
        expected += ["candidates", "candidates_mask"]
    assert names == expected
    space = box_env.observation_space(box_env.possible_agents[0])
    assert isinstance(space, gym.spaces.Box) and space.shape == (fields[-1].stop,) and space.dtype == np.float32
    box_obs, _ = box_env.reset(seed=4)
    nested_obs, _ = nested_env.reset(seed=4)
    for _ in range(3):
        for agent, vector in box_obs.items():
            assert space.contains(vector)
            parts = split_box(fields, vector)
            for name in names:
                np.testing.assert_array_equal(parts[name], nested_obs[agent][name])
        actions = {a: box_env.action_space(a).sample() for a in box_env.agents}
        box_obs, *_ = box_env.step(actions)
        nested_obs, *_ = nested_env.step(actions)
    batch = np.stack(list(box_obs.values()))
    assert split_box(fields, batch)["map"].shape == (len(batch), *nested_env.observation_space(agent)["map"].shape)
    with pytest.raises(ValueError, match="last dimension"):
        split_box(fields, np.zeros(3))


def test_the_gymnasium_view_takes_vehicle_ids_only():
    with pytest.raises(ValueError, match="agent_ids"):
        gym.make("RIFT-Intersection-v0", agent_ids="slots")


def test_unknown_options_raise_a_type_error_that_lists_the_valid_fields():
    with pytest.raises(TypeError, match="unexpected keyword argument 'frameskip'") as err:
        gym.make("RIFT-Intersection-v0", frameskip=4)
    assert isinstance(err.value, ValueError) and isinstance(err.value, UnknownFieldError)
    assert "valid fields are" in str(err.value) and "max_cbvs" in str(err.value)
    with pytest.raises(ValueError, match="unknown config field"):
        rift_env.parallel_env(max_cbv=3)


def test_policy_options_take_import_paths_and_the_spec_round_trips():
    path = "rift_env.policies:ReferenceLineFollower"
    env = gym.make("RIFT-Intersection-v0", av_policy=path, background_cbv_policy=path, max_cbvs=2)
    policies = env.unwrapped.sim.policies
    assert isinstance(policies.av_policy, rift_env.ReferenceLineFollower)
    assert env.unwrapped.background_policy is policies.background_cbv_policy
    assert "av_policy" not in {f.name for f in dataclasses.fields(env.unwrapped.config)}  # not a config value
    text = env.spec.to_json()
    again = gym.make(gym.envs.registration.EnvSpec.from_json(text))
    assert again.spec.kwargs["av_policy"] == path and again.spec.kwargs["background_cbv_policy"] == path
    assert isinstance(again.unwrapped.sim.policies.av_policy, rift_env.ReferenceLineFollower)
    assert again.unwrapped.sim.policies.av_policy is not policies.av_policy  # each env resolves its own
    for e in (env, again):
        e.reset(seed=3)
    zero = np.zeros((80, 2), np.float32)
    zero[:, 0] = np.linspace(0.5, 40, 80)
    for _ in range(5):
        a, b = env.step(zero), again.step(zero)
        np.testing.assert_array_equal(a[0]["agent_history"], b[0]["agent_history"])
        assert a[1:4] == b[1:4]
    function = rift_env.parallel_env(candidate_generator="rift_env.candidates:LatticeGenerator",
                                     action_type="candidates")
    assert isinstance(function.sim.policies.candidate_generator, LatticeGenerator)
    assert function.sim.candidate_generator is function.sim.policies.candidate_generator


@pytest.mark.parametrize("path, match", [
    ("no_colon", "import path 'module:attr'"),
    ("rift_env.no_such_module:f", "cannot import module"),
    ("rift_env.policies:NoSuchPolicy", "names no attribute 'NoSuchPolicy'"),
    ("rift_env.envs.core:RiftSimulation", "cannot be instantiated without arguments"),
    ("rift_env.config:SCENARIOS", "is not callable"),
])
def test_bad_import_paths_are_refused_naming_the_field(path, match):
    with pytest.raises(ValueError, match=f"av_policy.*{match}|{match}"):
        rift_env.parallel_env(av_policy=path)


def test_a_spec_written_from_a_policy_object_is_refused_with_the_remedy():
    env = gym.make("RIFT-Intersection-v0", av_policy=rift_env.ReferenceLineFollower())
    spec = gym.envs.registration.EnvSpec.from_json(env.spec.to_json())
    with pytest.raises(ValueError, match="av_policy .*import path"):
        gym.make(spec)
