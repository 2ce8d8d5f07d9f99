"""Property-based tests (hypothesis) of configs and actions, over both APIs.

* random valid config overrides construct, and hold plain Python types; random invalid ones, and
  values of any type, raise :class:`ValueError` and never another exception;
* random small valid configs build both environments (or are refused with the reason when they can
  never select a CBV) and step with finite observations inside the declared spaces;
* random valid actions of every action type step without error, with finite observations inside the
  declared space and finite rewards;
* random invalid actions raise :class:`ValueError` and leave the episode exactly as it was.

Examples are derandomized (the same cases every run; set ``RIFT_HYPOTHESIS_RANDOM=1`` to explore) and
kept few so that the file runs in well under a minute on one core.
"""

from __future__ import annotations

import dataclasses
import math
import os
from functools import cache

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, reject, settings
from hypothesis import strategies as st

import rift_env
from rift_env.config import (
    ENV_KEYWORDS,
    FIELD_SECTIONS,
    FLAT_FIELDS,
    POLICY_FIELDS,
    EnvConfig,
    Policies,
    make_config,
)

SETTINGS = dict(deadline=None, database=None, derandomize=not os.environ.get("RIFT_HYPOTHESIS_RANDOM"),
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
# Small, quick episodes whose resets find a CBV within a few steps (a reset costs ~0.1 s).
SMALL = dict(num_vehicles=16, max_cbvs=3, episode_duration_s=12.0, cbv_warmup_s=0.2, delta=40.0)
SEEDS = st.integers(0, 40)

# --- the fields of EnvConfig's sections and their valid values (mirrors their __post_init__) -----------
FLOATS = {  # name: (low, high, low_open)
    "dt": (0.01, 0.5, False), "blocked_speed": (0.0, 50.0, False), "blocked_duration_s": (0.0, 100.0, False),
    "spawn_min_gap": (6.0, 200.0, False), "cbv_warmup_s": (0.0, 100.0, False),
    "interaction_horizon": (1.0, 500.0, False), "interaction_spacing": (0.1, 50.0, False),
    "interaction_max_distance": (1.0, 500.0, False), "interaction_cone_deg": (0.0, 180.0, False),
    "delta": (0.0, 100.0, True), "cbv_route_length": (10.0, 1000.0, False), "neighbour_radius": (1.0, 500.0, False),
    "polyline_length": (1.0, 100.0, False), "map_radius": (1.0, 1000.0, False),
    "reference_line_spacing": (0.1, 10.0, False), "reference_line_merge_distance": (0.0, 10.0, False),
    "max_acceleration": (0.1, 20.0, False), "max_steering": (0.01, math.pi / 3, False),
    "entrance_speed_factor": (0.0, 2.0, False), "initial_spawn_gap_factor": (0.0, 10.0, False),
    "initial_spawn_av_clearance": (0.0, 1000.0, False), "initial_spawn_end_margin": (0.0, 1000.0, False),
    "comfort_acceleration": (0.0, 100.0, False), "comfort_yaw_acceleration": (0.0, 100.0, False),
    "align_heading_weight": (0.0, 10.0, False), "center_heading_cos": (-1.0, 1.0, False),
    "center_bonus": (0.0, 10.0, False), "center_bonus_offset": (0.0, 10.0, False),
}
FINITE_HIGH = ("dt", "spawn_min_gap", "interaction_cone_deg", "reference_line_spacing", "max_acceleration",
               "max_steering", "entrance_speed_factor", "initial_spawn_gap_factor", "initial_spawn_av_clearance",
               "initial_spawn_end_margin", "center_heading_cos")

INTS = {  # name: (low, high)
    "num_vehicles": (0, 200), "max_cbvs": (1, 16), "cbv_selection_interval": (1, 1000), "max_agents": (1, 256),
    "history_frames": (1, 200), "max_polylines": (1, 1024), "polyline_points": (2, 200),
    "max_reference_lines": (1, 16), "reference_line_points": (2, 1000), "n_lon": (1, 64),
    "trajectory_length": (2, 400), "initial_spawn_attempts": (1, 10_000),
}
INTERVALS = {"bv_speed_factor": (0.1, 2.0), "bv_time_headway": (0.3, 5.0), "bv_politeness": (0.0, 1.0),
             "bv_acceleration_exponent": (1.0, 10.0), "initial_speed_factor": (0.0, 2.0),
             "cbv_distance_range": (0.0, 500.0), "velocity_reward_range": (0.0, 100.0)}
CHOICES = {"observation_layout": ("nested", "flat", "box"), "agent_ids": ("vehicles", "slots"), "action_type": ("trajectory", "candidates", "continuous"),
           "av_action_type": ("trajectory", "continuous"), "reward_style": ("normal", "aggressive"),
           "trajectory_channels": (2, 6), "traffic_backend": ("python", "compiled"),
           "end_on_av_collision": (True, False)}
CALLABLES = POLICY_FIELDS  # policy arguments of the environments, not config fields (Policies.of checks them)


def stored(cfg: EnvConfig, name: str):
    """The value of flat field ``name`` of ``cfg``, read from its section (``agent_ids`` from the config)."""
    return getattr(getattr(cfg, FIELD_SECTIONS[name]), name) if name in FIELD_SECTIONS else getattr(cfg, name)


def test_the_tables_cover_every_field():
    covered = set(FLOATS) | set(INTS) | set(INTERVALS) | set(CHOICES) | {"max_vehicle_ids"}
    covered |= {"max_cycles"}  # an optional integer (None allowed): tests/integrations/test_pettingzoo.py
    fields = set(FLAT_FIELDS) | {"agent_ids"}
    assert covered == fields
    assert {f.name for f in dataclasses.fields(EnvConfig)} == {"scenario", "scenario_config", "agent_ids",
                                                              "episode", "traffic", "cbv", "observation", "action",
                                                              "reward"}
    assert set(ENV_KEYWORDS) == fields | {"scenario", "scenario_config", "episode", "traffic", "cbv", "observation",
                                          "action", "reward"}
    assert not set(ENV_KEYWORDS) & set(CALLABLES)


def real(low: float, high: float, low_open: bool = False) -> st.SearchStrategy:
    """Valid reals as Python floats, Python ints (when integral) or numpy float64."""
    x = st.floats(low, high, exclude_min=low_open, allow_nan=False)
    first, last = math.floor(low) + 1 if low_open else math.ceil(low), math.floor(high)
    return st.one_of(x, x.map(np.float64), *([st.integers(first, last)] if first <= last else []))


def integer(low: int, high: int) -> st.SearchStrategy:
    x = st.integers(low, high)
    return st.one_of(x, x.map(np.int64), x.map(np.int32))


@st.composite
def valid_overrides(draw) -> dict:
    names = draw(st.sets(st.sampled_from(sorted(FLOATS) + sorted(INTS) + sorted(INTERVALS) + sorted(CHOICES))
                         | st.just("max_vehicle_ids"), max_size=8))
    out = {}
    for name in sorted(names):
        if name in FLOATS:
            out[name] = draw(real(*FLOATS[name]))
        elif name in INTS:
            out[name] = draw(integer(*INTS[name]))
        elif name in INTERVALS:
            low, high = INTERVALS[name]
            a, b = sorted(draw(st.lists(st.floats(low, high), min_size=2, max_size=2)))
            out[name] = draw(st.sampled_from([(a, b), [a, b], (np.float64(a), b)]))
        elif name in CHOICES:
            out[name] = draw(st.sampled_from(CHOICES[name]))
    if "max_vehicle_ids" in names:
        out["max_vehicle_ids"] = int(out.get("num_vehicles", EnvConfig().traffic.num_vehicles)) + 2 + draw(
            st.integers(0, 500))
    return out


@settings(max_examples=150, **SETTINGS)
@given(valid_overrides())
def test_valid_overrides_construct_with_python_types(overrides):
    cfg = make_config(**overrides)
    for name, value in overrides.items():
        got = stored(cfg, name)
        if name in FLOATS:
            assert type(got) is float and got == float(value)
        elif name in INTS or name == "max_vehicle_ids":
            assert type(got) is int and got == int(value)
        elif name in INTERVALS:
            assert type(got) is tuple and all(type(x) is float for x in got)
            assert got == (float(value[0]), float(value[1]))
        else:
            assert got == value and type(got) is type(value)
    hash(cfg)


JUNK = st.one_of(st.none(), st.booleans(), st.text(max_size=5), st.just([]), st.just([1.0]), st.just({}),
                 st.just(float("nan")), st.just(float("inf")), st.just(-float("inf")), st.just(10**400),
                 st.just(np.array([1.0, 2.0])), st.just(np.float64("nan")), st.just(object()), st.just(1 + 2j))


@st.composite
def invalid_override(draw) -> tuple[str, object]:
    """A field and a value it must refuse."""
    kind = draw(st.sampled_from(["float", "int", "interval", "choice", "callable"]))
    if kind == "float":
        name = draw(st.sampled_from(sorted(FLOATS)))
        low, high, low_open = FLOATS[name]
        finite_high = name in FINITE_HIGH
        bad = [st.floats(max_value=low, allow_nan=False, allow_infinity=False).filter(
                   lambda x: x < low or (low_open and x == low)),
               st.sampled_from([math.nan, math.inf, -math.inf, "1.0", None, True, [low]])]
        if finite_high:
            bad.append(st.floats(min_value=high, exclude_min=True, allow_nan=False, allow_infinity=False))
        return name, draw(st.one_of(*bad))
    if kind == "int":
        name = draw(st.sampled_from(sorted(INTS)))
        low, high = INTS[name]
        bad = [st.integers(max_value=low - 1), st.floats(low, high),  # floats are refused, even 2.0
               st.sampled_from([True, False, None, "3", math.nan, np.float64(low)])]
        if name not in ("cbv_selection_interval",):
            bad.append(st.integers(min_value=high + 1))
        return name, draw(st.one_of(*bad))
    if kind == "interval":
        name = draw(st.sampled_from(sorted(INTERVALS)))
        low, high = INTERVALS[name]
        a = draw(st.floats(low, high))
        bad = [st.just((a + 1.0, a)), st.just((low - 1.0, a)), st.just((a,)),
               st.just((a, a, a)), st.just(a), st.just((a, math.nan)), st.just("ab"), st.just(None)]
        if name not in ("cbv_distance_range", "velocity_reward_range"):
            bad.append(st.just((a, high + 1.0)))
        return name, draw(st.one_of(*bad))
    if kind == "choice":
        name = draw(st.sampled_from(sorted(CHOICES)))
        good = CHOICES[name]
        value = draw(st.one_of(st.text(max_size=12), st.integers(-3, 10), st.floats(allow_nan=False), JUNK))
        assume(not any(type(value) is type(g) and value == g for g in good))
        return name, value
    name = draw(st.sampled_from(CALLABLES))
    return name, draw(st.sampled_from([3, "policy", [], 1.5, np.zeros(2)]))


@settings(max_examples=300, **SETTINGS)
@given(invalid_override())
def test_invalid_overrides_raise_value_error_naming_the_field(field_value):
    name, value = field_value
    with pytest.raises(ValueError, match=name.split("[")[0]):
        if name in CALLABLES:  # an argument of the environments, resolved by Policies
            Policies.of(**{name: value})
        else:
            make_config(**{name: value})


@settings(max_examples=200, **SETTINGS)
@given(st.sampled_from(sorted(ENV_KEYWORDS)), JUNK)
def test_any_value_either_constructs_or_raises_value_error(name, value):
    try:
        make_config(**{name: value})
    except ValueError:
        pass


SCENARIO_FIELDS = {f.name for f in dataclasses.fields(type(EnvConfig().scenario_config))}


@settings(max_examples=50, **SETTINGS)
@given(st.text(max_size=12), JUNK)
def test_unknown_fields_raise_value_error(name, value):
    assume(name not in set(ENV_KEYWORDS) | SCENARIO_FIELDS)
    with pytest.raises(ValueError, match="unknown config field"):
        make_config(**{name: value})


# --- small valid configs run in both APIs ---------------------------------------------------------------
@st.composite
def small_configs(draw) -> dict:
    return dict(
        num_vehicles=draw(st.integers(6, 16)), max_cbvs=draw(st.integers(1, 3)),
        episode_duration_s=draw(st.floats(8.0, 15.0)), dt=draw(st.sampled_from([0.05, 0.1, 0.2])),
        max_agents=draw(st.integers(1, 12)), history_frames=draw(st.integers(1, 21)),
        max_polylines=draw(st.integers(1, 32)), polyline_points=draw(st.integers(2, 20)),
        max_reference_lines=draw(st.integers(1, 4)), reference_line_points=draw(st.integers(2, 120)),
        n_lon=draw(st.integers(1, 12)), trajectory_length=draw(st.integers(20, 80)),
        trajectory_channels=draw(st.sampled_from([2, 6])), observation_layout=draw(st.sampled_from(["nested", "flat"])),
        action_type=draw(st.sampled_from(["trajectory", "candidates", "continuous"])),
        reward_style=draw(st.sampled_from(["normal", "aggressive"])),
        delta=draw(st.floats(10.0, 60.0)), cbv_warmup_s=draw(st.floats(0.0, 1.0)),
    )


def finite_and_inside(space, obs) -> bool:
    return all(np.all(np.isfinite(v)) for v in obs.values()) and space.contains(obs)


@settings(max_examples=8, **SETTINGS)
@given(small_configs(), SEEDS, st.integers(0, 2**31 - 1))
def test_small_configs_step_in_both_apis(overrides, seed, action_seed):
    par = rift_env.parallel_env(**overrides)
    try:
        obs, _ = par.reset(seed=seed)
    except rift_env.NoCBVSelectedError:  # documented: 20 scenarios from this seed without a CBV
        reject()
    for _ in range(3):
        if not par.agents:
            break
        for agent, o in obs.items():
            assert finite_and_inside(par.observation_space(agent), o)
        actions = {}
        for k, a in enumerate(par.agents):
            space = par.action_space(a)
            space.seed(action_seed + k)
            actions[a] = space.sample()
        obs, rewards, *_ = par.step(actions)
        assert all(np.isfinite(r) for r in rewards.values())
    env = gym.make("RIFT-Intersection-v0", **overrides)
    obs, _ = env.reset(seed=seed)
    env.action_space.seed(action_seed)
    for _ in range(3):
        assert finite_and_inside(env.observation_space, obs)
        obs, reward, term, trunc, _ = env.step(env.action_space.sample())
        assert np.isfinite(reward)
        if term or trunc:
            break


# --- actions --------------------------------------------------------------------------------------------
ACTION_TYPES = [("trajectory", 2), ("trajectory", 6), ("candidates", 2), ("continuous", 2)]


@cache
def parallel(action_type: str, channels: int):
    return rift_env.parallel_env(action_type=action_type, trajectory_channels=channels, **SMALL)


@cache
def single(action_type: str, channels: int):
    return gym.make("RIFT-Intersection-v0", action_type=action_type, trajectory_channels=channels, **SMALL)


@st.composite
def valid_action(draw, action_type: str, channels: int, count: int = 48, length: int = 80):
    """A valid action: a seeded sample of the space, a smooth path, the bounds themselves, as numpy arrays
    of either float width or nested lists."""
    if action_type == "candidates":
        i = draw(st.integers(0, count - 1))
        return draw(st.sampled_from([i, np.int64(i), np.int32(i), np.array(i), np.array([i])]))
    if action_type == "continuous":
        u = draw(st.lists(st.floats(-1.0, 1.0), min_size=2, max_size=2))
        return draw(st.sampled_from([np.array(u, np.float32), np.array(u), u, tuple(u)]))
    kind = draw(st.sampled_from(["sample", "path", "bounds", "zeros"]))
    rng = np.random.default_rng(draw(st.integers(0, 2**31 - 1)))
    if kind == "sample":
        low = np.array([-400.0, -400.0, -1.0, -1.0, -50.0, -50.0])[:channels]
        traj = rng.uniform(low, -low, (length, channels))
    elif kind == "path":
        speed, curvature = rng.uniform(0.0, 20.0), rng.uniform(-0.1, 0.1)
        s = speed * 0.1 * np.arange(1, length + 1)
        heading = curvature * s
        traj = np.stack([s * np.cos(heading / 2), s * np.sin(heading / 2), np.cos(heading), np.sin(heading),
                         speed * np.cos(heading), speed * np.sin(heading)], axis=1)[:, :channels]
    elif kind == "bounds":
        bound = np.array([400.0, 400.0, 1.0, 1.0, 50.0, 50.0])[:channels]
        traj = bound * rng.choice([-1.0, 1.0], (length, channels))
    else:
        traj = np.zeros((length, channels))
    return draw(st.sampled_from([traj, traj.astype(np.float32), traj.tolist()]))


@st.composite
def invalid_action(draw, action_type: str, channels: int, count: int = 48, length: int = 80):
    """An action that must be refused."""
    if action_type == "candidates":
        return draw(st.one_of(st.integers(max_value=-1), st.integers(min_value=count),
                              st.floats(0, count - 1), st.sampled_from([True, None, "3", np.zeros(2, int), [1, 2],
                                                                        np.array([1.0]), np.array(np.nan)])))
    if action_type == "continuous":
        big = st.floats(1.001, 1e6) | st.floats(-1e6, -1.001)
        u = draw(st.lists(st.floats(-1.0, 1.0), min_size=2, max_size=2))
        k = draw(st.integers(0, 1))
        u[k] = draw(big | st.sampled_from([math.nan, math.inf, -math.inf]))
        return draw(st.sampled_from([np.array(u), u, np.zeros(3), np.zeros((2, 1)), None, "go", [[0.0], [0.0, 1.0]]]))
    traj = np.zeros((length, channels))
    t, c = draw(st.integers(0, length - 1)), draw(st.integers(0, channels - 1))
    kind = draw(st.sampled_from(["nan", "inf", "far", "shape", "channels", "junk"] + (["heading"] if channels == 6
                                                                                      else [])))
    if kind in ("nan", "inf"):
        traj[t, c] = math.nan if kind == "nan" else draw(st.sampled_from([math.inf, -math.inf]))
        return traj
    if kind == "far":
        traj[t, draw(st.integers(0, 1))] = draw(st.floats(400.001, 1e12) | st.floats(-1e12, -400.001))
        return traj
    if kind == "heading":
        traj[t, draw(st.integers(2, 3))] = draw(st.floats(1.001, 10.0))
        return traj
    if kind == "shape":
        return np.zeros(draw(st.sampled_from([(length - 1, channels), (length + 1, channels), (length,), (length, 3),
                                               (1, length, channels), ()])))
    if kind == "channels":
        return np.zeros((length, {2: 3, 6: 5}[channels]))
    return draw(st.sampled_from([None, "left", [[0.0, 0.0], [1.0]], {"x": 1}, object()]))


def fingerprint(env) -> tuple:
    """Everything a step can change, as comparable values."""
    sim = env.unwrapped.sim
    world = sim.world
    vehicles = tuple((vid, tuple(v.position), v.heading, v.speed, v.action["acceleration"], v.action["steering"],
                      v.role, tuple(v.route)) for vid, v in sorted(world.vehicles.items()))
    cbvs = tuple((vid, s.tracking.integral.tobytes(), s.tracking.previous_error.tobytes(),
                  None if s.trajectory is None else s.trajectory.tobytes(), len(s.trail))
                 for vid, s in sorted(world.cbvs.items()))
    history = tuple((vid, tuple(frames)) for vid, frames in sorted(world.history.items()))
    return (world.step_count, world.scenario_over, vehicles, cbvs, history, sim.av_tracking.integral.tobytes(),
            sim.av_tracking.previous_error.tobytes(), str(world.rng.bit_generator.state),
            tuple(getattr(env.unwrapped, "agents", ())), getattr(env.unwrapped, "ego", None))


def check_step_outputs(space_of, obs, rewards) -> None:
    for key, o in obs.items():
        assert finite_and_inside(space_of(key), o)
    for r in rewards.values():
        assert np.isfinite(r)


@pytest.mark.parametrize("action_type, channels", ACTION_TYPES)
@settings(max_examples=8, **SETTINGS)
@given(data=st.data(), seed=SEEDS)
def test_valid_actions_step_in_the_parallel_env(action_type, channels, data, seed):
    env = parallel(action_type, channels)
    obs, _ = env.reset(seed=seed)
    for _ in range(data.draw(st.integers(1, 4))):
        if not env.agents:
            break
        actions = {a: data.draw(valid_action(action_type, channels)) for a in env.agents}
        obs, rewards, terms, truncs, infos = env.step(actions)
        check_step_outputs(env.observation_space, obs, rewards)
        assert set(obs) == set(rewards) == set(terms) == set(truncs) == set(infos)


@pytest.mark.parametrize("action_type, channels", ACTION_TYPES)
@settings(max_examples=8, **SETTINGS)
@given(data=st.data(), seed=SEEDS)
def test_valid_actions_step_in_the_gymnasium_env(action_type, channels, data, seed):
    env = single(action_type, channels)
    obs, _ = env.reset(seed=seed)
    assert finite_and_inside(env.observation_space, obs)
    for _ in range(data.draw(st.integers(1, 4))):
        obs, reward, term, trunc, _ = env.step(data.draw(valid_action(action_type, channels)))
        check_step_outputs(lambda _: env.observation_space, {"ego": obs}, {"ego": reward})
        if term or trunc:
            break


@pytest.mark.parametrize("action_type, channels", ACTION_TYPES)
@settings(max_examples=10, **SETTINGS)
@given(data=st.data(), seed=SEEDS)
def test_invalid_actions_leave_the_parallel_env_unchanged(action_type, channels, data, seed):
    env = parallel(action_type, channels)
    obs, _ = env.reset(seed=seed)
    for _ in range(data.draw(st.integers(0, 2))):
        if not env.agents:
            break
        obs, *_ = env.step({a: data.draw(valid_action(action_type, channels)) for a in env.agents})
    assume(env.agents)
    actions = {a: data.draw(valid_action(action_type, channels)) for a in env.agents}
    victim = data.draw(st.sampled_from(env.agents))
    bad = dict(actions, **{victim: data.draw(invalid_action(action_type, channels))})
    before = fingerprint(env)
    with pytest.raises(ValueError, match=victim):
        env.step(bad)
    assert fingerprint(env) == before
    container = data.draw(st.sampled_from([None, list(actions.values()), {**actions, "cbv_0x": 1}, {}]))
    with pytest.raises(ValueError):
        env.step(container)
    assert fingerprint(env) == before
    obs, rewards, *_ = env.step(actions)  # the same step, now valid, goes through
    check_step_outputs(env.observation_space, obs, rewards)


@pytest.mark.parametrize("action_type, channels", ACTION_TYPES)
@settings(max_examples=10, **SETTINGS)
@given(data=st.data(), seed=SEEDS)
def test_invalid_actions_leave_the_gymnasium_env_unchanged(action_type, channels, data, seed):
    env = single(action_type, channels)
    obs, _ = env.reset(seed=seed)
    before = fingerprint(env)
    with pytest.raises(ValueError):
        env.step(data.draw(invalid_action(action_type, channels)))
    assert fingerprint(env) == before
    obs, reward, *_ = env.step(data.draw(valid_action(action_type, channels)))
    check_step_outputs(lambda _: env.observation_space, {"ego": obs}, {"ego": reward})


@settings(max_examples=40, **SETTINGS)
@given(st.one_of(st.integers(max_value=-1), st.integers(min_value=2**63), st.floats(), st.text(max_size=3),
                 st.booleans(), st.just([1]), st.just(np.array([3]))))
def test_invalid_seeds_raise_value_error_in_both_apis(seed):
    with pytest.raises(ValueError, match="seed"):
        parallel("continuous", 2).reset(seed=seed)
    with pytest.raises(ValueError, match="seed"):
        single("continuous", 2).reset(seed=seed)
