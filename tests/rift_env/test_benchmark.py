"""The frozen AV route benchmark (rift_env.benchmark) and the non-learned AVs under test (rift_env.avs)."""

from __future__ import annotations

import dataclasses
import subprocess
import sys

import numpy as np
import pytest

import rift_env
from rift_env.avs import ConstantVelocityAV, GapAcceptanceAV, IDMOnlyAV, RuleBasedAV, speed_limit_ahead
from rift_env.benchmark import ROUTES_V1, ROUTES_V1_SHA256, BenchmarkRoute, RouteSet, RuleBasedCBVs
from rift_env.config import Policies, make_config
from rift_env.envs.core import RiftSimulation
from rift_env.metrics import MetricsRecorder
from rift_env.scenario import SCENARIOS, build_scenario, default_config

PINNED_SHA256 = "adbacc263937266b25d0ae320868fe6485487c08e0d39fb985b6b3d8e7cb380e"
AV_ROUTE = [("o0", "ir0", 0), ("ir0", "il2", 0), ("il2", "o2", 0)]  # intersection, straight through


# --- the frozen set ----------------------------------------------------------------------------------
def test_routes_v1_is_frozen():
    """The digest of the set is pinned here and in the package: any change to a route shows."""
    assert ROUTES_V1_SHA256 == PINNED_SHA256 == ROUTES_V1.digest()
    assert ROUTES_V1.name == "ROUTES_V1" and len(ROUTES_V1) >= 100
    assert set(ROUTES_V1.scenarios) == set(SCENARIOS)  # every registered scenario
    assert all(len(ROUTES_V1.of(name)) == 20 for name in SCENARIOS)
    with pytest.raises(dataclasses.FrozenInstanceError):
        ROUTES_V1[0].seed = 1


def test_the_digest_sees_every_field_and_the_order():
    first, second = ROUTES_V1[0], ROUTES_V1[1]
    small = RouteSet("x", (first, second))
    assert RouteSet("y", (first, second), "other description").digest() == small.digest()  # the routes only
    assert RouteSet("x", (second, first)).digest() != small.digest()
    for change in ({"seed": first.seed + 1}, {"num_vehicles": 17}, {"time_limit_s": 51.0}, {"start_s": 1.0},
                   {"lanes": first.lanes[:-1]}, {"route_id": "renamed"}):
        assert RouteSet("x", (dataclasses.replace(first, **change), second)).digest() != small.digest(), change
    assert RouteSet.from_dict(small.to_dict()) == small
    assert BenchmarkRoute.from_dict(first.to_dict()) == first


def test_route_sets_refuse_bad_content(tmp_path):
    route = ROUTES_V1[0]
    with pytest.raises(ValueError, match="unique"):
        RouteSet("x", (route, dataclasses.replace(route, route_id="other")))
    with pytest.raises(ValueError, match="num_vehicles"):
        dataclasses.replace(route, num_vehicles=0)
    with pytest.raises(ValueError, match="unknown fields"):
        BenchmarkRoute.from_dict({**route.to_dict(), "weather": "rain"})
    path = tmp_path / "routes.json"
    RouteSet("x", (route,)).save(path)
    assert RouteSet.load(path) == RouteSet("x", (route,))
    with pytest.raises(ValueError, match="must not change"):
        RouteSet.load(path, sha256=ROUTES_V1_SHA256)


def test_every_seed_draws_its_route():
    """World.reset(seed) draws the AV's route first: each entry's seed gives its lanes and start."""
    for route in ROUTES_V1:
        route.check(build_scenario(route.scenario, default_config(route.scenario)))
    bad = dataclasses.replace(ROUTES_V1[0], seed=ROUTES_V1[0].seed + 1)
    with pytest.raises(ValueError, match="gives the AV route"):
        bad.check(build_scenario(bad.scenario, default_config(bad.scenario)))


class _RouteAtReset:
    def __init__(self):
        self.routes = []

    def on_world_reset(self, sim):
        self.routes.append((tuple(sim.world.av.route), float(sim.world.av.s)))

    def on_advance(self, sim, events):
        pass


@pytest.mark.parametrize("name", sorted(SCENARIOS))
def test_a_route_is_reproduced_when_run(name):
    """The env, reset from the route's seed with its density and time limit, builds the scenario at the
    first attempt with the AV on the route; the recorder measures the route's length."""
    route = ROUTES_V1.of(name)[1]
    env = rift_env.parallel_env(scenario=name, **route.env_overrides())
    assert env.config.traffic.num_vehicles == route.num_vehicles and env.config.episode_duration_s == route.time_limit_s
    watch, recorder = _RouteAtReset(), MetricsRecorder()
    env.sim.add_observer(watch)
    recorder.attach(env.sim)
    env.reset(seed=route.seed)
    assert env.sim.reset_attempts == 1 and len(watch.routes) == 1
    assert watch.routes[0][0] == route.lanes and watch.routes[0][1] == pytest.approx(route.start_s, abs=1e-9)
    assert env.agents  # the first CBVs
    recorder.end_episode(env.sim)
    assert recorder.episodes[0].av_route_length == pytest.approx(route.length(env.sim.graph), rel=1e-12)


# --- the AVs under test ------------------------------------------------------------------------------
def test_the_rule_based_av_is_the_worlds_planner():
    assert Policies.of(av_policy=RuleBasedAV()).av_policy is None
    assert RiftSimulation(make_config(), av_policy="rift_env.avs:RuleBasedAV").policies.av_policy is None
    with pytest.raises(RuntimeError, match="world's own AV planner"):
        RuleBasedAV()({})


def _observation(speed_limits, on_route):
    """A map of 2 segments of 3 points each: segment 0 on the route 10 m ahead, segment 1 beside it."""
    m = np.zeros((4, 3, 7), np.float32)
    for k, (limit, flag, y) in enumerate(zip(speed_limits, on_route, (0.0, 3.5), strict=True)):
        m[k, :, 0], m[k, :, 1], m[k, :, 2] = (10.0, 11.0, 12.0), y, 1.0
        m[k, :, 5], m[k, :, 6] = flag, limit
    return {"map": m, "map_mask": np.array([1, 1, 0, 0], np.float32)}


def test_speed_limit_ahead_reads_the_nearest_route_point():
    assert speed_limit_ahead(_observation((13.9, 7.0), (1.0, 0.0))) == pytest.approx(13.9)
    assert speed_limit_ahead(_observation((13.9, 7.0), (0.0, 1.0))) == pytest.approx(7.0)  # on-route first
    assert speed_limit_ahead(_observation((13.9, 7.0), (0.0, 0.0))) == pytest.approx(13.9)  # else the nearest
    empty = _observation((13.9, 7.0), (1.0, 0.0))
    empty["map_mask"][:] = 0.0
    assert speed_limit_ahead(empty) is None


def _drive(av_policy, leader_s=None, steps=120):
    sim = RiftSimulation(make_config(num_vehicles=0, delta=1e-3), av_policy=av_policy)
    world = sim.world
    world.reset(0, populate=False)
    world.place(AV_ROUTE, 20.0, 5.0, role="av")
    if leader_s is not None:
        world.place(AV_ROUTE, leader_s, 0.0, params=rift_env.sim.vehicles.DriverParams(speed_factor=0.01))
    speeds = []
    for _ in range(steps):
        events = sim.advance({})
        speeds.append(world.av.speed)
        if world.scenario_over or events.collisions:
            break
    return world, np.array(speeds), events


def test_the_idm_only_av_drives_at_the_speed_limit_and_stops_behind_a_standing_vehicle():
    limit = build_scenario("intersection", default_config("intersection")).graph.lanes[AV_ROUTE[0]].speed_limit
    world, speeds, _ = _drive(IDMOnlyAV(), steps=80)  # 8 s on the 150 m approach, alone
    assert limit == pytest.approx(13.9) and speeds[-1] == pytest.approx(limit, abs=0.5) and speeds.max() < limit + 0.5
    world, speeds, events = _drive(IDMOnlyAV(), leader_s=70.0, steps=150)
    assert not events.collisions and speeds[-1] < 0.5  # IDM: it stops behind the vehicle
    gap = np.linalg.norm(world.vehicles[1].position - world.av.position)
    assert 5.0 < gap < 15.0
    world, speeds, events = _drive(ConstantVelocityAV, leader_s=70.0, steps=150)
    assert events.collisions and speeds.min() > 5.0  # the constant-velocity variant drives into it


def _straight_observation(speed: float, neighbours: list[tuple[float, float, float, float]]) -> dict:
    """The AV at ``speed`` on a straight reference line along its x axis; each neighbour (x, y, vx, vy)."""
    agents = np.zeros((4, 2, 8), np.float32)
    agents[0, :, 4] = speed
    for i, (x, y, vx, vy) in enumerate(neighbours, start=1):
        agents[i, :] = (x, y, 1.0, 0.0, vx, vy, 5.0, 2.0)
    mask = np.zeros(4, np.float32)
    mask[:1 + len(neighbours)] = 1.0
    lines = np.zeros((2, 60, 4), np.float32)
    lines[0, :, 0], lines[0, :, 2] = 2.0 * np.arange(60), 1.0
    return {"current_state": np.array([speed, 0, 0, 0, 0], np.float32), "agent_history": agents,
            "agent_mask": mask, "agent_history_mask": np.repeat(mask[:, None], 2, axis=1),
            "reference_lines": lines, "reference_lines_mask": np.array([1, 0], np.float32),
            "reference_line_points_mask": np.array([[1] * 60, [0] * 60], np.float32)}


def test_the_gap_acceptance_av_takes_the_fastest_candidate_that_keeps_the_margin():
    av = GapAcceptanceAV(speed_limit=13.9, horizon=30)  # target speeds 0, 2.48, ..., 17.375 m/s
    alone = _straight_observation(10.0, [])
    assert av.target_speed_index(alone) == 5  # 12.4 m/s, the fastest target within the speed limit
    assert np.array_equal(av(alone), av.lattice(alone).candidate(alone, 0, 5))
    # A vehicle standing 25 m ahead. From 10 m/s after 3 s (trapezoid, 3 m/s2 down, 2 up): target 4.96 m/s
    # is at 19.1 m (gap 5.9 m), target 7.45 m/s at 23.4 m (gap 1.6 m): index 2 is the fastest with 4 m.
    standing = _straight_observation(10.0, [(25.0, 0.0, 0.0, 0.0)])
    assert av.target_speed_index(standing) == 2
    assert GapAcceptanceAV(speed_limit=13.9, horizon=30, margin=7.0).target_speed_index(standing) == 1  # 8.1 m
    # Moving away at 10 m/s from 15 m ahead, it keeps more than 4 m even at the fastest target.
    fast = GapAcceptanceAV(speed_limit=13.9, horizon=30, cruise_factor=1.25)  # up to 1.25 times the limit
    assert fast.target_speed_index(alone) == 7
    assert fast.target_speed_index(_straight_observation(10.0, [(15.0, 0.0, 10.0, 0.0)])) == 7
    # Crossing: a vehicle 20 m to the side coming at 10 m/s is on the line at x = 20 after 2 s; the
    # fastest targets get there at the same time, a slower one lets it pass.
    crossing = _straight_observation(10.0, [(20.0, -20.0, 0.0, 10.0)])
    k = av.target_speed_index(crossing)
    assert 0 < k < 5
    # Nothing accepted (a vehicle 3 m ahead): the stop profile.
    assert av.target_speed_index(_straight_observation(5.0, [(3.0, 0.0, 0.0, 0.0)])) == 0
    for bad in ({"margin": 0.0}, {"look_ahead_s": -1.0}, {"n_lon": 1}, {"speed_limit": 0.0}, {"cruise_factor": np.nan}):
        with pytest.raises(ValueError):
            GapAcceptanceAV(**bad)


def test_the_gap_acceptance_av_drives_and_stops_behind_a_standing_vehicle():
    world, speeds, events = _drive(GapAcceptanceAV(), leader_s=70.0, steps=150)
    assert not events.collisions and speeds.max() > 5.0 and speeds[-1] < 0.5
    world, speeds, _ = _drive("rift_env.avs:GapAcceptanceAV", steps=60)  # as an import path, alone
    assert speeds[-1] > 10.0


def test_rule_based_cbvs_drive_at_each_scenarios_cruise_speed():
    cbvs = RuleBasedCBVs()
    for name in SCENARIOS:
        follower = cbvs.for_scenario(name)
        assert follower.target_speed == build_scenario(name, default_config(name)).cruise_speed
    assert cbvs.for_scenario("highway").target_speed == 20.0 and cbvs.for_scenario("roundabout").target_speed == 8.0
    with pytest.raises(RuntimeError, match="for_scenario"):
        cbvs({})


def test_the_benchmark_and_the_avs_import_no_torch():
    code = ("import sys\n"
            "from rift_env.benchmark import ROUTES_V1, RuleBasedCBVs\n"
            "from rift_env.avs import GapAcceptanceAV, IDMOnlyAV, RuleBasedAV\n"
            "import rift_env.metrics\n"
            "assert len(ROUTES_V1) == 100 and RuleBasedCBVs().for_scenario('town').target_speed == 10.0\n"
            "bad = sorted(m for m in sys.modules if m.split('.')[0] in ('torch', 'rift_agents'))\n"
            "print(bad)\n"
            "sys.exit(1 if bad else 0)\n")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stdout + result.stderr
