"""The nested config: sections that validate themselves, flat keywords routed to them, read-only flat
aliases, policies as arguments of the environments (and their import paths in specs)."""

from __future__ import annotations

import dataclasses
import json

import gymnasium as gym
import numpy as np
import pytest

import rift_env
from rift_env.config import (
    FIELD_SECTIONS,
    REWARD_STYLES,
    SECTIONS,
    TRAJECTORY_POSITION_BOUND,
    ActionConfig,
    CBVConfig,
    EnvConfig,
    EpisodeConfig,
    ObservationConfig,
    Policies,
    RewardConfig,
    TrafficConfig,
    UnknownFieldError,
    make_config,
)
from rift_env.envs.actions import action_space
from rift_env.envs.core import RiftSimulation
from rift_env.features.observation import agent_nested_space
from rift_env.rewards import STYLES, RewardModel, StepFeatures
from rift_env.sim.world import AV_ID, World

FOLLOWER = "rift_env.policies:ReferenceLineFollower"


# --- every section validates itself -----------------------------------------------------------------------
@pytest.mark.parametrize("cls, field, value, message", [
    (EpisodeConfig, "dt", 0.0, r"dt must be >= 0.01, got 0.0"),
    (EpisodeConfig, "end_on_av_collision", 1, r"end_on_av_collision must be a bool"),
    (EpisodeConfig, "max_cycles", 0, r"max_cycles must be an integer >= 1, got 0"),
    (TrafficConfig, "num_vehicles", 2.0, r"num_vehicles must be an integer, got 2.0"),
    (TrafficConfig, "bv_speed_factor", (1.2, 0.9), r"bv_speed_factor must satisfy low <= high"),
    (TrafficConfig, "bv_acceleration_exponent", (0.5, 4.0), r"bv_acceleration_exponent\[0\] must be >= 1.0"),
    (TrafficConfig, "entrance_speed_factor", -0.1, r"entrance_speed_factor must be >= 0.0"),
    (TrafficConfig, "initial_spawn_attempts", 0, r"initial_spawn_attempts must be an integer in \[1, 10000\]"),
    (TrafficConfig, "initial_speed_factor", (0.6, 2.5), r"initial_speed_factor\[1\] must be <= 2.0"),
    (TrafficConfig, "traffic_backend", "numba", r"traffic_backend must be one of \['python', 'compiled'\]"),
    (CBVConfig, "max_cbvs", 0, r"max_cbvs must be an integer in \[1, 16\], got 0"),
    (CBVConfig, "delta", 0.0, r"delta must be > 0.0"),
    (CBVConfig, "cbv_distance_range", (10.0,), r"cbv_distance_range must be a \(low, high\) pair"),
    (ObservationConfig, "history_frames", 0, r"history_frames must be an integer in \[1, 200\]"),
    (ObservationConfig, "observation_layout", "dict", r"observation_layout must be one of"),
    (ActionConfig, "trajectory_channels", 3, r"trajectory_channels must be one of \[2, 6\]"),
    (ActionConfig, "max_steering", 2.0, r"max_steering must be <= 1.047"),
    (RewardConfig, "reward_style", "calm", r"reward_style must be one of \['normal', 'aggressive'\]"),
    (RewardConfig, "comfort_acceleration", float("nan"), r"comfort_acceleration must be a finite real number"),
    (RewardConfig, "center_heading_cos", 1.5, r"center_heading_cos must be <= 1.0"),
    (RewardConfig, "velocity_reward_range", (20.0, 3.0), r"velocity_reward_range must satisfy low <= high"),
])
def test_each_section_refuses_a_bad_value_naming_the_field(cls, field, value, message):
    with pytest.raises(ValueError, match=message):
        cls(**{field: value})
    with pytest.raises(ValueError, match=message):  # the same check through the flat keyword
        make_config(**{field: value})


def test_cross_field_checks_live_with_both_fields():
    with pytest.raises(ValueError, match=r"max_vehicle_ids must be an integer in \[12, 100000\], got 11"):
        TrafficConfig(num_vehicles=10, max_vehicle_ids=11)
    assert TrafficConfig(num_vehicles=10, max_vehicle_ids=12).max_vehicle_ids == 12
    with pytest.raises(ValueError, match="traffic must be a TrafficConfig, got CBVConfig"):
        EnvConfig(traffic=CBVConfig())  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="scenario_config of scenario 'intersection' must be"):
        make_config(scenario_config=rift_env.scenario.default_config("highway"), approach_length=90.0)


def test_sections_store_plain_python_values():
    traffic = TrafficConfig(num_vehicles=np.int64(7), bv_politeness=[np.float32(0.25), 0.5])
    assert type(traffic.num_vehicles) is int and traffic.num_vehicles == 7
    assert traffic.bv_politeness == (0.25, 0.5) and all(type(x) is float for x in traffic.bv_politeness)
    assert hash(make_config(traffic=traffic)) == hash(make_config(num_vehicles=7, bv_politeness=(0.25, 0.5)))


# --- flat and nested construction ------------------------------------------------------------------------
FLAT = dict(dt=0.05, num_vehicles=5, spawn_min_gap=25.0, max_cbvs=3, delta=12.0, history_frames=11,
            observation_layout="flat", action_type="continuous", max_acceleration=4.0, reward_style="aggressive",
            comfort_acceleration=4.5, agent_ids="slots")


def test_flat_and_nested_construction_give_equal_configs():
    nested = EnvConfig(episode=EpisodeConfig(dt=0.05), traffic=TrafficConfig(num_vehicles=5, spawn_min_gap=25.0),
                       cbv=CBVConfig(max_cbvs=3, delta=12.0),
                       observation=ObservationConfig(history_frames=11, observation_layout="flat"),
                       action=ActionConfig(action_type="continuous", max_acceleration=4.0),
                       reward=RewardConfig(reward_style="aggressive", comfort_acceleration=4.5), agent_ids="slots")
    flat = make_config(**FLAT)
    as_mappings = make_config(episode={"dt": 0.05}, traffic={"num_vehicles": 5, "spawn_min_gap": 25.0},
                              cbv={"max_cbvs": 3, "delta": 12.0},
                              observation={"history_frames": 11, "observation_layout": "flat"},
                              action={"action_type": "continuous", "max_acceleration": 4.0},
                              reward={"reward_style": "aggressive", "comfort_acceleration": 4.5}, agent_ids="slots")
    assert flat == nested == as_mappings and hash(flat) == hash(nested)
    assert flat.episode.dt == 0.05 and flat.traffic.num_vehicles == 5 and flat.cbv.max_cbvs == 3
    assert flat.observation.history_frames == 11 and flat.action.max_acceleration == 4.0
    assert flat.reward.reward_style == "aggressive" and flat.reward.comfort_acceleration == 4.5
    # fields not named keep their defaults
    assert flat.traffic.bv_speed_factor == (0.8, 1.1) and flat.cbv.cbv_route_length == 160.0
    assert flat != make_config(**{**FLAT, "max_cbvs": 2})


def test_sections_and_flat_keywords_combine():
    base = make_config(num_vehicles=5, max_cbvs=3)
    assert make_config(base, dt=0.05).traffic.num_vehicles == 5  # a base keeps its values
    assert make_config(base, traffic=TrafficConfig(spawn_min_gap=30.0)).traffic.num_vehicles == 24  # replaced
    assert make_config(base, traffic={"spawn_min_gap": 30.0}).traffic.num_vehicles == 5  # updated
    combined = make_config(traffic=TrafficConfig(num_vehicles=5), num_vehicles=6, spawn_min_gap=30.0)
    assert (combined.traffic.num_vehicles, combined.traffic.spawn_min_gap) == (6, 30.0)  # flat after section
    highway = make_config(base, scenario="highway", lanes=3)
    assert highway.scenario_config.lanes == 3 and highway.cbv.max_cbvs == 3


def test_flat_attributes_are_read_only_aliases_of_the_sections():
    cfg = make_config(**FLAT)
    for name, section in FIELD_SECTIONS.items():
        assert getattr(cfg, name) == getattr(getattr(cfg, section), name), name
    assert (cfg.dt, cfg.num_vehicles, cfg.max_cbvs, cfg.action_type) == (0.05, 5, 3, "continuous")
    assert EnvConfig.max_acceleration == 5.0 and EnvConfig.num_vehicles == 24  # the class reads the defaults
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.max_cbvs = 4  # type: ignore[misc]
    assert {f.name for f in dataclasses.fields(EnvConfig)} == {"scenario", "scenario_config", "agent_ids",
                                                              *SECTIONS}


def test_unknown_keywords_are_refused_listing_the_valid_names():
    with pytest.raises(UnknownFieldError, match="got an unexpected keyword argument 'max_cbv'") as err:
        make_config(max_cbv=3)
    assert isinstance(err.value, TypeError) and isinstance(err.value, ValueError)
    assert "'max_cbvs'" in str(err.value) and "'traffic'" in str(err.value) and "'approach_length'" in str(err.value)
    with pytest.raises(UnknownFieldError, match=r"of traffic= \(TrafficConfig\) \(got an unexpected keyword argument "
                                                r"'max_cbvs'\)"):
        make_config(traffic={"max_cbvs": 3})
    with pytest.raises(ValueError, match="cbv must be a CBVConfig or a mapping of its fields, got 3"):
        make_config(cbv=3)
    with pytest.raises(TypeError, match="unexpected keyword argument 'max_cbv'"):
        rift_env.parallel_env(max_cbv=3)
    with pytest.raises(TypeError, match="unexpected keyword argument 'frameskip'"):
        gym.make("RIFT-Intersection-v0", frameskip=4)


# --- the environments take the flat names -------------------------------------------------------------------
def test_parallel_env_takes_flat_keywords():
    env = rift_env.parallel_env(num_vehicles=5, episode_duration_s=20.0)
    assert env.config.traffic.num_vehicles == 5 and env.config.scenario_config.episode_duration_s == 20.0
    assert env.config == make_config(num_vehicles=5, episode_duration_s=20.0)
    env.reset(seed=0)
    background = [v for v in env.sim.world.road.vehicles if v.role != "av"]
    assert len(background) == 5 and {v.vehicle_id for v in background} == {1, 2, 3, 4, 5}
    assert env.possible_agents[-1] == "cbv_204"  # at most one new vehicle per step of the 200


def test_gymnasium_make_takes_flat_keywords():
    env = gym.make("RIFT-Intersection-v0", max_cbvs=3, max_cycles=40)
    cfg = env.unwrapped.config
    assert cfg.cbv.max_cbvs == 3 and cfg.episode.max_cycles == 40 and env.spec.kwargs["max_cbvs"] == 3
    env.reset(seed=5)
    most = 0
    for _ in range(40):
        _, _, terminated, truncated, _ = env.step(env.action_space.sample())
        most = max(most, len(env.unwrapped.sim.world.cbvs))
        if terminated or truncated:
            break
    assert 1 <= most <= 3
    env.close()


def test_sections_in_a_spec_round_trip():
    env = gym.make("RIFT-Intersection-v0", traffic=TrafficConfig(num_vehicles=7), max_cbvs=3)
    text = env.spec.to_json()
    assert json.loads(text)["kwargs"]["traffic"]["num_vehicles"] == 7  # written as a dict of its fields
    again = gym.make(gym.envs.registration.EnvSpec.from_json(text))
    assert again.unwrapped.config == env.unwrapped.config
    assert again.unwrapped.config.traffic.bv_speed_factor == (0.8, 1.1)  # a JSON list back as a tuple


# --- policies are arguments, not config values ------------------------------------------------------------
def test_a_policy_import_path_round_trips_through_the_spec():
    env = gym.make("RIFT-Intersection-v0", av_policy=FOLLOWER, background_cbv_policy=FOLLOWER)
    assert isinstance(env.unwrapped.sim.policies.av_policy, rift_env.ReferenceLineFollower)
    text = env.spec.to_json()
    assert json.loads(text)["kwargs"]["av_policy"] == FOLLOWER
    again = gym.make(gym.envs.registration.EnvSpec.from_json(text))
    assert isinstance(again.unwrapped.sim.policies.av_policy, rift_env.ReferenceLineFollower)
    assert isinstance(again.unwrapped.background_policy, rift_env.ReferenceLineFollower)
    assert again.unwrapped.background_source == "background_cbv_policy"
    a, _ = env.reset(seed=2)
    b, _ = again.reset(seed=2)
    np.testing.assert_array_equal(a["agent_history"], b["agent_history"])
    av_a, av_b = env.unwrapped.sim.world.av, again.unwrapped.sim.world.av
    for _ in range(3):
        env.step(env.action_space.sample() * 0.0)
        again.step(again.action_space.sample() * 0.0)
    assert np.array_equal(av_a.position, av_b.position) and env.unwrapped.sim.world.av_external


def test_the_config_holds_data_only():
    cfg = make_config(num_vehicles=5)
    data = dataclasses.asdict(cfg)
    json.dumps({k: v for k, v in data.items() if k != "scenario_config"})  # every section is JSON data
    assert set(data) == {"scenario", "scenario_config", "agent_ids", *SECTIONS}
    env = rift_env.parallel_env(av_policy=rift_env.ReferenceLineFollower(target_speed=3.0), num_vehicles=5)
    assert env.config == cfg and env.sim.policies.av_policy.target_speed == 3.0


def test_policies_are_arguments_of_the_simulation_not_config_values():
    follower = rift_env.ReferenceLineFollower(target_speed=4.0)
    for name in ("av_policy", "candidate_generator", "background_cbv_policy"):
        with pytest.raises(ValueError, match=f"{name}.*not config values.*parallel_env"):
            make_config(**{name: follower})
    cfg = make_config(num_vehicles=0)
    sim = RiftSimulation(cfg, av_policy=follower)
    assert sim.policies.av_policy is follower
    sim.reset_traffic(0)
    sim.advance({})
    assert sim.world.av_external  # driven by the policy, not by the planner
    assert RiftSimulation(cfg, av_policy=FOLLOWER).policies.av_policy.target_speed == rift_env.ReferenceLineFollower().target_speed


def test_policies_resolve_once_and_name_the_argument():
    resolved = Policies.of(candidate_generator="rift_env.candidates:LatticeGenerator", av_policy="rift_env.avs:RuleBasedAV")
    assert isinstance(resolved.candidate_generator, rift_env.candidates.LatticeGenerator)
    assert resolved.av_policy is None  # the world's own planner
    with pytest.raises(ValueError, match="av_policy: cannot import module 'no_such_module'"):
        rift_env.parallel_env(av_policy="no_such_module:f")
    with pytest.raises(ValueError, match="background_cbv_policy must be callable"):
        gym.make("RIFT-Intersection-v0", background_cbv_policy=3)
    with pytest.raises(TypeError, match="unexpected policy argument"):
        Policies.of(cbv_policy=FOLLOWER)


# --- the reward config and the other named constants ------------------------------------------------------------
def test_reward_thresholds_are_config_fields():
    assert tuple(STYLES) == REWARD_STYLES
    f = StepFeatures(collision=np.zeros(3), offroad=np.zeros(3), speed=np.array([2.0, 10.0, 25.0]),
                     acceleration=np.array([4.5, 4.5, 0.0]), yaw_acceleration=np.zeros(3),
                     heading_error=np.zeros(3), lateral_offset=np.zeros(3))
    default = RewardModel("normal").terms(f)
    np.testing.assert_array_equal(default["comfort"], [-0.8, -0.8, 0.0])  # |a| > 4 m/s2
    np.testing.assert_allclose(default["velocity"], [0.0, 1.0, 0.0])  # paid inside (3, 20) m/s only
    np.testing.assert_allclose(default["align"], 0.5 * 0.25)
    for name, x in RewardModel(RewardConfig()).terms(f).items():
        np.testing.assert_array_equal(x, default[name])
    custom = RewardModel(RewardConfig(comfort_acceleration=5.0, velocity_reward_range=(1.0, 30.0),
                                      align_heading_weight=0.5))
    terms = custom.terms(f)
    np.testing.assert_array_equal(terms["comfort"], 0.0)
    np.testing.assert_allclose(terms["velocity"], [0.2, 1.0, 2.5])
    np.testing.assert_allclose(terms["align"], 0.25)
    sim = RiftSimulation(make_config(reward_style="aggressive", comfort_acceleration=5.0))
    assert sim.reward_model.style == "aggressive" and sim.reward_model.thresholds.comfort_acceleration == 5.0


@pytest.mark.parametrize("backend", ["python", "compiled"])
def test_the_spawn_settings_shape_the_traffic(scenario, backend):
    sim = RiftSimulation(make_config(initial_spawn_av_clearance=1000.0, traffic_backend=backend))
    sim.reset_traffic(0)
    assert [v.role for v in sim.world.road.vehicles] == ["av"]  # no place is that far from the AV
    sim = RiftSimulation(make_config(bv_acceleration_exponent=(3.75, 3.75), traffic_backend=backend))
    sim.reset_traffic(0)
    assert {v.params.delta for v in sim.world.road.vehicles if v.role == "bv"} == {3.75}
    speeds = {}
    for factor in (0.8, 0.4):
        world = World(make_config(num_vehicles=1, entrance_speed_factor=factor, traffic_backend=backend),
                      scenario)
        world.reset(0, populate=False)
        world.place([("o0", "ir0", 0), ("ir0", "il2", 0), ("il2", "o2", 0)], 20.0, 0.0, role="av")
        world.advance({})
        (bv,) = [v for v in world.road.vehicles if v.vehicle_id != AV_ID]
        assert bv.s == 0.0
        speeds[factor] = bv.speed / (bv.params.speed_factor * bv.lane.speed_limit)
    assert speeds == pytest.approx({0.8: 0.8, 0.4: 0.4}, abs=1e-12)


def test_the_trajectory_bound_is_one_constant():
    cfg = make_config(action_type="candidates")
    assert TRAJECTORY_POSITION_BOUND == 400.0
    assert action_space(cfg, "trajectory").high[0, 0] == TRAJECTORY_POSITION_BOUND
    assert agent_nested_space(cfg)["candidates"].high.max() == TRAJECTORY_POSITION_BOUND
