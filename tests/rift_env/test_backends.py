"""The two traffic backends of :class:`rift_env.sim.world.World` (``traffic_backend="python"`` and
``"compiled"``) give the same PettingZoo episodes on every registered scenario: the same agents, CBV
selections, releases, collisions, end flags and episode lengths, and observations, rewards, infos,
vehicle states and recorded metrics equal up to floating-point rounding (the core's lane geometry and
highway-env's vectorised dot products round differently in the last bit, ~1e-14 m; float32
observations may then round to the neighbouring float32)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

import rift_env
from rift_env.config import make_config
from rift_env.metrics import MetricsRecorder
from rift_env.scenario import SCENARIOS, build_scenario, default_config
from rift_env.sim.world import World

SHORT_CYCLES = 40  # env steps of the default suite's episodes
STATE_TOL = 1e-9  # [m], [rad], [m/s], rewards, infos and metrics (float64)
OBS_TOL = 1e-4  # float32 observations: one float32 step of values up to ~1000
BACKENDS = ("python", "compiled")


def _policy(kind: str, scenario: str):
    """``follower``: :class:`rift_env.ReferenceLineFollower` as the envs' default; ``follow``: the
    planner-free policy of ``examples/evaluate.py`` (the follower at the scenario's cruise speed);
    ``continuous``: the follower's continuous action."""
    if kind == "follower":
        return rift_env.ReferenceLineFollower(), {}
    if kind == "follow":
        cruise = build_scenario(scenario, default_config(scenario)).cruise_speed
        return rift_env.ReferenceLineFollower(target_speed=float(cruise)), {}
    if kind == "continuous":
        return rift_env.ReferenceLineFollower(action_type="continuous"), {"action_type": "continuous"}
    raise ValueError(kind)


def _canon(x):
    """Infos as plain, comparable values (NaN as a string)."""
    if isinstance(x, dict):
        return {k: _canon(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_canon(v) for v in x]
    if isinstance(x, np.ndarray):
        return _canon(x.tolist())
    if isinstance(x, (float, np.floating)):
        return "nan" if math.isnan(x) else float(x)
    if isinstance(x, np.integer):
        return int(x)
    return x


def _episode(scenario: str, backend: str, seed: int, kind: str, max_cycles: int | None) -> dict:
    policy, options = _policy(kind, scenario)
    env = rift_env.parallel_env(scenario=scenario, traffic_backend=backend, max_cycles=max_cycles, **options)
    recorder = MetricsRecorder()
    recorder.attach(env.sim)
    obs, infos = env.reset(seed=seed)
    steps = [(sorted(obs), obs, None, None, None, _canon(infos))]
    while env.agents:
        obs, rewards, terms, truncs, infos = env.step({a: policy(obs[a]) for a in env.agents})
        steps.append((sorted(obs), obs, rewards, terms, truncs, _canon(infos)))
    world = env.sim.world
    if not recorder.episodes:  # ended by max_cycles before the scenario's end
        recorder.end_episode(env.sim)
    final = {v.vehicle_id: (*v.position, v.heading, v.speed, v.lane_index, tuple(v.route), v.role)
             for v in world.road.vehicles}
    return {"steps": steps, "records": recorder.episodes, "final": final, "cbvs": sorted(world.ever_cbv),
            "end": (world.step_count, world.scenario_over, world.end_reason)}


def _assert_close(a, b, what: str, tol: float = STATE_TOL) -> None:
    """Plain values equal, floats to ``tol`` (NaN equals NaN)."""
    if isinstance(a, dict):
        assert isinstance(b, dict) and list(a) == list(b), what
        for k in a:
            _assert_close(a[k], b[k], f"{what}/{k}", tol)
    elif isinstance(a, (list, tuple)):
        assert isinstance(b, (list, tuple)) and len(a) == len(b), what
        for k, (x, y) in enumerate(zip(a, b, strict=True)):
            _assert_close(x, y, f"{what}[{k}]", tol)
    elif isinstance(a, np.ndarray):
        assert a.shape == b.shape and a.dtype == b.dtype, what
        if a.dtype.kind == "f":
            np.testing.assert_allclose(a, b, rtol=0.0, atol=tol, equal_nan=True, err_msg=what)
        else:
            np.testing.assert_array_equal(a, b, err_msg=what)
    elif isinstance(a, (float, np.floating)) and not isinstance(a, bool):
        assert isinstance(b, (float, np.floating, int)), what
        assert (math.isnan(a) and math.isnan(b)) or abs(a - b) <= tol, f"{what}: {a} != {b}"
    else:
        assert a == b, f"{what}: {a!r} != {b!r}"


def _assert_same(a: dict, b: dict) -> None:
    assert a["end"] == b["end"] and a["cbvs"] == b["cbvs"]
    assert len(a["steps"]) == len(b["steps"])
    for t, (x, y) in enumerate(zip(a["steps"], b["steps"], strict=True)):
        agents, obs_a, rew_a, term_a, trunc_a, info_a = x
        assert agents == y[0], f"env step {t}"
        assert (term_a, trunc_a) == (y[3], y[4]), f"env step {t}"
        for agent in agents:
            _assert_close(obs_a[agent], y[1][agent], f"env step {t}, {agent}, observation", OBS_TOL)
        _assert_close(rew_a, y[2], f"env step {t}, rewards")
        _assert_close(info_a, y[5], f"env step {t}, infos")
    _assert_close(a["final"], b["final"], "final vehicles")
    assert len(a["records"]) == len(b["records"]) >= 1
    for ra, rb in zip(a["records"], b["records"], strict=True):
        for f in dataclasses.fields(ra):
            _assert_close(getattr(ra, f.name), getattr(rb, f.name), f"metrics {f.name}")


CASES = [("follower", 0), ("follow", 1), ("continuous", 2)]


@pytest.mark.parametrize("kind,seed", CASES, ids=[f"{k}-{s}" for k, s in CASES])
@pytest.mark.parametrize("scenario", sorted(SCENARIOS))
def test_backends_give_identical_short_episodes(scenario, kind, seed):
    runs = [_episode(scenario, backend, seed, kind, SHORT_CYCLES) for backend in BACKENDS]
    _assert_same(*runs)


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["follower", "follow"])
@pytest.mark.parametrize("scenario", sorted(SCENARIOS))
def test_backends_give_identical_full_episodes(scenario, kind):
    for seed in (3, 4, 5):
        runs = [_episode(scenario, backend, seed, kind, None) for backend in BACKENDS]
        _assert_same(*runs)


def test_compiled_backend_is_deterministic():
    runs = [_episode("roundabout", "compiled", 7, "follower", SHORT_CYCLES) for _ in range(2)]
    _assert_same(*runs)


def test_traffic_backend_is_validated():
    assert make_config().traffic.traffic_backend == "python"
    assert make_config(traffic_backend="compiled").traffic.traffic_backend == "compiled"
    for bad in ("numba", "", None, 1):
        with pytest.raises(ValueError, match="traffic_backend must be one of"):
            make_config(traffic_backend=bad)


def _lane_keeping_controls(world: World) -> dict[int, tuple[float, float]]:
    """CBVs keeping their lane at 8 m/s, the odd ids steering off it (releases, losses, collisions)."""
    out = {}
    for vid in world.cbvs:
        v = world.vehicle(vid)
        steer = 0.25 if vid % 2 else float(np.clip(v.steering_control(v.lane_index), -0.7, 0.7))
        out[vid] = (0.8 * (8.0 - v.speed), steer)
    return out


@pytest.mark.parametrize("scenario", sorted(SCENARIOS))
def test_compiled_world_matches_python_world_with_an_external_av_and_a_rebuilt_core(scenario):
    """World.advance with CBV controls and, for a while, an external AV; the compiled world's core is
    rebuilt from its vehicle objects midway (they mirror every array the core reads)."""
    worlds = []
    for backend in BACKENDS:
        cfg = make_config(scenario=scenario, traffic_backend=backend, max_cbvs=3, cbv_route_length=50.0)
        world = World(cfg, build_scenario(cfg.scenario, cfg.scenario_config))
        world.reset(11)
        worlds.append(world)
    py, co = worlds
    for step in range(160):
        if py.scenario_over:
            break
        controls = _lane_keeping_controls(py)
        av = (0.5, 0.02) if 40 <= step < 60 else None
        if step == 80:
            co.invalidate_core()
        ea, eb = py.advance(controls, av), co.advance(dict(controls), av)
        assert (ea.collisions, ea.new_cbvs, ea.released, ea.scenario_over, ea.end_reason) == \
            (eb.collisions, eb.new_cbvs, eb.released, eb.scenario_over, eb.end_reason), f"step {step}"
        assert [v.vehicle_id for v in py.road.vehicles] == [v.vehicle_id for v in co.road.vehicles]
        for a, b in zip(py.road.vehicles, co.road.vehicles, strict=True):
            assert (a.lane_index, a.target_lane_index, a.route, a.role, a.crashed, a.goal) == \
                (b.lane_index, b.target_lane_index, b.route, b.role, b.crashed, b.goal), f"step {step}, {a.vehicle_id}"
            _assert_close([*a.position.tolist(), a.heading, a.speed, a.s, a.lateral, a.action["acceleration"],
                           a.action["steering"]],
                          [*b.position.tolist(), b.heading, b.speed, b.s, b.lateral, b.action["acceleration"],
                           b.action["steering"]], f"step {step}, vehicle {a.vehicle_id}")
        _assert_close({k: list(h) for k, h in py.history.items()}, {k: list(h) for k, h in co.history.items()},
                      f"step {step}, history")
        assert list(py.cbvs) == list(co.cbvs) and py._to_remove == co._to_remove
        for vid, state in py.cbvs.items():
            assert state.goal_road == co.cbvs[vid].goal_road
            _assert_close(list(state.trail), list(co.cbvs[vid].trail), f"step {step}, trail")
        present = set(py.vehicles)  # the python junction drops the holders of vehicles gone at its next update
        assert {k: h for k, h in py.junction.holders.items() if k in present} == co.junction.holders, f"step {step}"
        assert py.av_external == co.av_external
    assert py.ever_cbv == co.ever_cbv and py.ever_cbv


def test_hand_built_scene_on_the_compiled_backend():
    """place() after reset(populate=False) and a vehicle edited by hand (invalidate_core) on both backends."""
    worlds = []
    for backend in BACKENDS:
        cfg = make_config(scenario="intersection", traffic_backend=backend, cbv_warmup_s=1e5)
        world = World(cfg, build_scenario(cfg.scenario, cfg.scenario_config))
        world.reset(0, populate=False)
        av_route = world.scenario.av_route(np.random.default_rng(0))
        world.place(list(av_route.lanes), 5.0, 6.0, role="av")
        world.place([av_route.lanes[0]], 30.0, 2.0)
        worlds.append(world)
    for step in range(30):
        if step == 10:
            for world in worlds:
                world.vehicle(1).speed = 0.0
                world.invalidate_core()
        for world in worlds:
            world.advance({})
    a, b = worlds
    _assert_close([(v.vehicle_id, v.position.tolist(), v.speed) for v in a.road.vehicles],
                  [(v.vehicle_id, v.position.tolist(), v.speed) for v in b.road.vehicles], "vehicles")


def _world_state(world: World):
    vehicles = [(v.vehicle_id, v.role, tuple(v.position), v.heading, v.speed, v.s, v.lateral, v.lane_index,
                 v.target_lane_index, tuple(v.route), v.target_speed, v.timer, v.stop_distance, dict(v.action),
                 v.crashed, v.enable_lane_change, v.goal) for v in world.road.vehicles]
    return (vehicles, {k: list(d) for k, d in world.history.items()},
            {k: (repr(c.selection.as_info()), c.selected_step, c.goal_road) for k, c in world.cbvs.items()},
            dict(world.junction.holders), {k: repr(r) for k, r in world.junction.requests.items()},
            world.step_count, world.scenario_over, world._next_id, world.av_blocked_s, sorted(world.ever_cbv))


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_the_reset_mirrors_the_compiled_fast_forward_once_with_the_same_result(scenario, monkeypatch):
    """The reset's advance to the first CBV defers the mirroring into the vehicle objects; the world it
    leaves (objects, histories, CBVs, junction) and the episode after it are those of mirroring every step."""
    deferred = rift_env.parallel_env(scenario=scenario, traffic_backend="compiled")
    every_step = rift_env.parallel_env(scenario=scenario, traffic_backend="compiled")
    monkeypatch.setattr(every_step.sim.world, "deferred_mirroring",
                        lambda enabled=True: World.deferred_mirroring(every_step.sim.world, False))
    calls = []
    original = World._flush_deferred
    monkeypatch.setattr(World, "_flush_deferred", lambda self: (calls.append(bool(self._deferred and self._deferred.frames)),
                                                                original(self))[1])
    policy = rift_env.ReferenceLineFollower()
    for seed in (0, 1):
        a, _ = deferred.reset(seed=seed)
        b, _ = every_step.reset(seed=seed)
        assert any(calls)  # the fast-forward was deferred and mirrored at its end
        calls.clear()
        assert _world_state(deferred.sim.world) == _world_state(every_step.sim.world)
        for agent in a:
            for key in a[agent]:
                np.testing.assert_array_equal(a[agent][key], b[agent][key])
        for _ in range(20):
            if not deferred.agents:
                break
            actions = {agent: policy(a[agent]) for agent in deferred.agents}
            a, *_ = deferred.step(actions)
            b, *_ = every_step.step(actions)
        assert _world_state(deferred.sim.world) == _world_state(every_step.sim.world)


def test_nothing_is_deferred_where_something_reads_the_objects(monkeypatch):
    seen = []
    original = World._defer
    monkeypatch.setattr(World, "_defer", lambda self, events: (seen.append(1), original(self, events))[1])
    observed = rift_env.parallel_env(traffic_backend="compiled")
    MetricsRecorder().attach(observed.sim)  # an observer reads the objects every step
    observed.reset(seed=0)
    driven = rift_env.parallel_env(traffic_backend="compiled", av_policy=rift_env.ReferenceLineFollower())
    driven.reset(seed=0)  # so does an AV policy
    assert not seen
    rift_env.parallel_env(traffic_backend="compiled").reset(seed=0)
    assert seen
