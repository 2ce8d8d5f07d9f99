"""Every registered scenario (and highway-env's roads through the adapter) against the same tests, so
that a new scenario is tested for free."""

from __future__ import annotations

import dataclasses
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from pettingzoo.test import parallel_api_test, parallel_seed_test

import rift_env
from rift_env.config import make_config
from rift_env.envs.core import RiftSimulation
from rift_env.scenario import SCENARIOS, ScenarioConfig, build_scenario, default_config, register

NAMES = sorted(SCENARIOS)
HIGHWAY_ENV_ROADS = ["intersection-v0", "merge-v0", "highway-v0", "exit-v0", "u-turn-v0", "roundabout-v0"]
SHORT = dict(num_vehicles=16)


def _traffic_run(name: str, seeds: range, duration_s: float) -> dict:
    """Rule-based traffic alone (no CBV is ever selected): collisions, distance, off-road and stops."""
    cfg = make_config(scenario=name, cbv_warmup_s=1e5, episode_duration_s=duration_s)
    sim = RiftSimulation(cfg)
    out = {"collisions": 0, "km": 0.0, "offroad": 0, "longest_stop_s": 0.0}
    for seed in seeds:
        sim.reset_traffic(seed)
        world = sim.world
        stopped: dict[int, float] = {}
        while not world.scenario_over:
            events = sim.advance({})
            out["collisions"] += sum(1 for a, b in events.collisions if 0 not in (a, b))
            for v in world.road.vehicles:
                if v.role != "bv":
                    continue
                out["km"] += abs(v.speed) * cfg.episode.dt / 1000.0
                out["offroad"] += int(sim.is_offroad(v.vehicle_id))
                leader, gap = world.road.leader(v)
                waiting = v.stop_distance is not None or (leader is not None and gap < 30.0)
                stopped[v.vehicle_id] = stopped.get(v.vehicle_id, 0.0) + cfg.episode.dt if abs(v.speed) < 0.1 and not waiting else 0.0
                out["longest_stop_s"] = max(out["longest_stop_s"], stopped[v.vehicle_id])
    return out


@pytest.mark.parametrize("name", NAMES)
def test_scenario_builds_and_validates(name):
    spec = SCENARIOS[name]
    scenario = build_scenario(name, default_config(name))
    assert scenario.name == name and spec.env_id in gym.registry
    assert scenario.speed_limit >= scenario.cruise_speed > 0
    graph = scenario.graph
    for lane in scenario.entrance_lanes:
        assert scenario.reachable_exits(lane), f"entrance {lane} reaches no exit"
    for lane in scenario.exit_lanes:
        assert not graph.successors(lane)
    with pytest.raises(ValueError, match="episode_duration_s"):
        make_config(scenario=name, episode_duration_s=-1.0)


ACTION_TYPES = ("trajectory", "candidates", "continuous")
# every scenario once and every action type at least once by default; the full grid with -m slow
CHECK_ENV_GRID = [pytest.param(name, action, marks=() if action == ACTION_TYPES[i % len(ACTION_TYPES)]
                               else pytest.mark.slow)
                  for i, name in enumerate(NAMES) for action in ACTION_TYPES]


@pytest.mark.parametrize("name, action_type", CHECK_ENV_GRID)
def test_gymnasium_check_env(name, action_type):
    env = gym.make(SCENARIOS[name].env_id, action_type=action_type, **SHORT)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        check_env(env.unwrapped, skip_render_check=True)
    env.close()


@pytest.mark.parametrize("name", NAMES)
def test_pettingzoo_api(name):
    # (the seed tests of every scenario: tests/integrations/test_pettingzoo.py)
    env = rift_env.parallel_env(scenario=name, **SHORT)
    assert env.metadata["name"] == f"rift_{name}_v0"
    parallel_api_test(env, num_cycles=60)


@pytest.mark.parametrize("name", NAMES)
def test_a_cbv_is_selected_after_reset_and_every_episode_ends(name):
    env = rift_env.parallel_env(scenario=name, action_type="continuous")
    first_try = 0
    for seed in range(10):
        env.reset(seed=seed)
        first_try += env.sim.reset_attempts == 1
    assert first_try >= 9, f"{name}: a CBV after reset in only {first_try} of 10 scenarios"
    short = rift_env.parallel_env(scenario=name, action_type="continuous", episode_duration_s=6.0)
    for seed in range(2):
        short.reset(seed=seed)
        steps = 0
        while short.agents:
            short.step({a: np.zeros(2, np.float32) for a in short.agents})
            steps += 1
        assert short.sim.world.scenario_over and steps <= short.config.episode_steps


@pytest.mark.parametrize("name", NAMES)
def test_rule_based_traffic_is_collision_free_and_on_road(name):
    stats = _traffic_run(name, range(3), duration_s=20.0)
    per_km = stats["collisions"] / max(stats["km"], 1e-9)
    assert per_km <= 0.05, f"{name}: {stats}"
    assert stats["offroad"] == 0, f"{name}: {stats}"
    assert stats["longest_stop_s"] <= 30.0, f"{name}: {stats}"


@pytest.mark.slow
@pytest.mark.parametrize("name", NAMES)
def test_rule_based_traffic_over_20_full_episodes(name):
    stats = _traffic_run(name, range(20), duration_s=default_config(name).episode_duration_s)
    assert stats["collisions"] / stats["km"] <= 0.05 and stats["offroad"] == 0, f"{name}: {stats}"
    assert stats["longest_stop_s"] <= 30.0, f"{name}: {stats}"


@pytest.mark.parametrize("name", NAMES)
def test_reference_lines_are_continuous_and_follow_lane_centres(name):
    env = rift_env.parallel_env(scenario=name, action_type="continuous")
    env.reset(seed=3)
    sim = env.sim
    checked = 0
    for _ in range(30):
        for agent in env.agents:
            lines = sim.reference_lines(int(agent.split("_")[1]))
            for r in np.flatnonzero(lines.mask):
                pts = lines.points[r][lines.point_mask[r]]
                gaps = np.linalg.norm(np.diff(pts[:, :2], axis=0), axis=1)
                np.testing.assert_allclose(gaps, env.config.observation.reference_line_spacing, atol=1e-6)
                path = sim.graph.path(lines.lanes[r])
                for p in pts[::10, :2]:
                    lane_no = min(range(len(path.lanes)), key=lambda j: abs(path.lanes[j].local_coordinates(p)[1]))
                    assert abs(path.lanes[lane_no].local_coordinates(p)[1]) < 1e-6
                checked += 1
        if not env.agents:
            break
        env.step({a: np.zeros(2, np.float32) for a in env.agents})
    assert checked > 0


def test_highway_cbvs_have_three_or_more_lines_in_at_least_30_percent_of_steps():
    env = rift_env.parallel_env(scenario="highway", action_type="continuous", episode_duration_s=15.0)
    counts = []
    for seed in range(4):
        obs, _ = env.reset(seed=seed)
        while env.agents:
            counts += [int(obs[a]["reference_lines_mask"].sum()) for a in env.agents]
            obs, *_ = env.step({a: np.zeros(2, np.float32) for a in env.agents})
    counts = np.array(counts)
    assert counts.size > 50 and np.mean(counts >= 3) >= 0.3 and counts.max() == 4


def _merge_ramp_vehicles(seeds: range, duration_s: float) -> tuple[int, int]:
    """(ramp vehicles that reached the acceleration lane, of them those that left it for the motorway)."""
    cfg = make_config(scenario="merge", num_vehicles=30, cbv_warmup_s=1e5, episode_duration_s=duration_s)
    sim = RiftSimulation(cfg)
    acceleration_lane = ("m1", "m2", 3)
    reached, merged = set(), set()
    for seed in seeds:
        sim.reset_traffic(seed)
        on_lane: set[int] = set()
        while not sim.world.scenario_over:
            sim.advance({})
            for v in sim.world.road.vehicles:
                if v.lane_index == acceleration_lane:
                    on_lane.add(v.vehicle_id)
                    reached.add((seed, v.vehicle_id))
                elif v.vehicle_id in on_lane and v.lane_index[:2] in (("m1", "m2"), ("m2", "m3")):
                    merged.add((seed, v.vehicle_id))
                    on_lane.discard(v.vehicle_id)
        # vehicles still on the lane when the episode ends have not failed yet
        reached -= {(seed, vid) for vid in on_lane if vid in sim.world.vehicles
                    and sim.world.vehicles[vid].lane_index == acceleration_lane}
    return len(reached), len(merged)


def test_merge_ramp_vehicles_reach_the_motorway_before_the_acceleration_lane_ends():
    reached, merged = _merge_ramp_vehicles(range(3), duration_s=30.0)
    assert reached >= 10 and merged >= 0.95 * reached, (reached, merged)


# three roads by default (a junction, a merge, a roundabout); every road with -m slow
@pytest.mark.parametrize("env_id", [pytest.param(e, marks=() if e in ("intersection-v0", "merge-v0", "roundabout-v0")
                                                 else pytest.mark.slow) for e in HIGHWAY_ENV_ROADS])
def test_highway_env_roads_pass_the_api_tests(env_id):
    name = f"highway-env:{env_id}"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        env = rift_env.parallel_env(scenario=name, **SHORT)
        parallel_api_test(env, num_cycles=40)
        parallel_seed_test(lambda: rift_env.parallel_env(scenario=name, **SHORT))
        gym_env = rift_env.RiftGymEnv(scenario=name, **SHORT)
        check_env(gym_env, skip_render_check=True)


def test_unknown_scenario_and_config_mismatch_are_refused():
    with pytest.raises(ValueError, match="scenario must be one of"):
        make_config(scenario="nowhere")
    with pytest.raises(ValueError, match="not a highway-env environment"):
        make_config(scenario="highway-env:nowhere-v0")
    with pytest.raises(ValueError, match="MergeConfig"):
        make_config(scenario="merge", scenario_config=default_config("highway"))
    with pytest.raises(ValueError, match="unknown config field"):
        make_config(scenario="highway", approach_length=100.0)  # an Intersection field
    cfg = make_config(scenario="highway", lanes=3)
    assert cfg.scenario_config.lanes == 3 and make_config(cfg, scenario="merge").scenario_config == default_config("merge")


def test_a_user_registered_scenario_runs_in_both_apis():
    from rift_env.scenario.highway import HighwayScenario, build_highway_network  # noqa: F401

    @dataclasses.dataclass(frozen=True)
    class TwoLaneConfig(rift_env.scenario.highway.HighwayConfig):
        lanes: int = 2

    def build(config: TwoLaneConfig):
        return dataclasses.replace(HighwayScenario.build(config), name="two_lane_test")

    register("two_lane_test", TwoLaneConfig, build, env_id="RIFT-TwoLaneTest-v0", replace=True)
    try:
        env = gym.make("RIFT-TwoLaneTest-v0", action_type="continuous")
        obs, info = env.reset(seed=0)
        assert env.unwrapped.config.scenario_config.lanes == 2 and issubclass(TwoLaneConfig, ScenarioConfig)
        env.step(np.zeros(2, np.float32))
        penv = rift_env.parallel_env(scenario="two_lane_test")
        penv.reset(seed=0)
        assert penv.agents
    finally:
        SCENARIOS.pop("two_lane_test", None)
        gym.registry.pop("RIFT-TwoLaneTest-v0", None)
    with pytest.raises(ValueError, match="already registered"):
        register("intersection", TwoLaneConfig, build)


@pytest.mark.parametrize("name", NAMES)
def test_astar_equals_dijkstra_on_the_lane_graph(name):
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import dijkstra

    graph = build_scenario(name, default_config(name)).graph
    index = {lane: i for i, lane in enumerate(graph.lane_indices)}
    rows, cols, costs = [], [], []
    for lane in graph.lane_indices:
        for nxt in graph.successors(lane):  # the cost of entering nxt from lane's start: lane's length
            rows.append(index[lane])
            cols.append(index[nxt])
            costs.append(graph.lengths[lane])
    n = len(index)
    matrix = csr_matrix((costs, (rows, cols)), shape=(n, n))
    rng = np.random.default_rng(0)
    starts = rng.choice(n, size=min(n, 12), replace=False)
    dist = dijkstra(matrix, indices=starts)
    for row, start in enumerate(starts):
        for goal in rng.choice(n, size=min(n, 15), replace=False):
            if goal == start:
                continue
            route = graph.shortest_route(graph.lane_indices[start], graph.lane_indices[goal])
            expected = dist[row, goal]
            if np.isinf(expected):
                assert route is None
            else:
                # the route's length is the lanes before the goal plus s_goal = 0, plus joint gaps (>= 0)
                assert route is not None and route.length == pytest.approx(expected, abs=0.5)


def test_roundabout_every_entrance_reaches_every_exit_including_its_own():
    scenario = build_scenario("roundabout", default_config("roundabout"))
    arms = {lane[0][0] for lane in scenario.exit_lanes}
    for entrance in scenario.entrance_lanes:
        reached = {lane[0][0] for lane in scenario.reachable_exits(entrance, lane_changes=False)}
        assert reached == arms == {"s", "e", "n", "w"}, entrance


def test_town_av_routes_have_the_stated_lengths_and_junctions():
    cfg = default_config("town")
    scenario = build_scenario("town", cfg)
    graph = scenario.graph
    assert len(scenario.av_routes) >= 8
    for lanes in scenario.av_routes:
        length = sum(graph.lengths[lane] for lane in lanes)
        assert cfg.av_route_length[0] <= length <= cfg.av_route_length[1] + 1.0
        assert scenario.junctions_crossed(lanes) >= cfg.min_av_junctions >= 4
    movements = {lane[0].split(":")[0] for lane in graph.lane_indices if ":" in lane[0]}
    assert len(movements - {"rb"}) >= 6 and "rb" in movements  # eight junctions and the roundabout
    env = rift_env.parallel_env(scenario="town", action_type="continuous")
    env.reset(seed=0)
    assert tuple(env.sim.world.av.route) in scenario.av_routes or env.sim.world.av.route[-1] in scenario.exit_lanes


def test_merge_vehicles_bound_for_the_off_ramp_change_lanes_in_time():
    cfg = make_config(scenario="merge", num_vehicles=30, cbv_warmup_s=1e5, episode_duration_s=30.0)
    sim = RiftSimulation(cfg)
    off_ramp = ("x0", "x1", 0)
    bound, took, missed = set(), set(), set()
    for seed in range(3):
        sim.reset_traffic(seed)
        while not sim.world.scenario_over:
            sim.advance({})
            for v in sim.world.road.vehicles:
                key = (seed, v.vehicle_id)
                if v.goal == off_ramp:
                    bound.add(key)
                if key in bound:
                    if v.lane_index[:2] in (("m3", "x0"), ("x0", "x1")):
                        took.add(key)
                    elif v.lane_index[:2] == ("m3", "m4"):
                        missed.add(key)
    assert any(v.goal is not None for v in sim.world.road.vehicles)
    # vehicles spawned near the fork in another lane may miss it; most change lanes in time
    assert len(took) >= 10 and len(took) >= 0.75 * (len(took) + len(missed)), (len(bound), len(took), len(missed))
