"""The array traffic core (:mod:`rift_env.sim.core`) against highway-env's lanes and the current
object-based traffic (:class:`rift_env.sim.world.World`) as oracles."""

from __future__ import annotations

import numpy as np
import pytest
from highway_env.road.lane import CircularLane, PolyLane, PolyLaneFixedWidth, SineLane, StraightLane
from highway_env.road.road import RoadNetwork

from rift_env.road.lane_graph import LaneGraph
from rift_env.scenario import SCENARIOS, build_scenario, default_config
from rift_env.sim.core import lanes as cl

GEOMETRY_TOL = 1e-9  # [m], [rad] compiled lane functions against highway-env's lane methods


def _mixed_network() -> RoadNetwork:
    """One lane of every highway-env lane class, chained."""
    net = RoadNetwork()
    net.add_lane("a", "b", StraightLane([0.0, 0.0], [50.0, 10.0], width=4.0, speed_limit=15.0))
    net.add_lane("b", "c", SineLane([50.0, 10.0], [120.0, 10.0], amplitude=2.0, pulsation=0.2, phase=0.3))
    net.add_lane("c", "d", CircularLane([120.0, 40.0], 30.0, -np.pi / 2, 0.4, clockwise=True))
    net.add_lane("d", "e", CircularLane([200.0, 40.0], 25.0, np.pi, 2.0, clockwise=False))
    pts = [(200.0 + 3.0 * t, 60.0 + 8.0 * np.sin(t / 4.0)) for t in range(25)]
    net.add_lane("e", "f", PolyLaneFixedWidth(pts, width=3.5))
    left = [(x - 2.0 * np.sin(0.1 * k), y + 2.0 + 0.05 * k) for k, (x, y) in enumerate(pts)]
    right = [(x, y - 2.0) for x, y in pts]
    net.add_lane("f", "g", PolyLane(pts, left, right))
    return net


def _lane_cases():
    nets = {"mixed": _mixed_network()}
    for name in sorted(SCENARIOS):
        nets[name] = build_scenario(name, default_config(name)).network
    return nets


@pytest.mark.parametrize("name", ["mixed", *sorted(SCENARIOS)])
def test_compiled_lanes_match_highway_env(name):
    net = _lane_cases()[name]
    graph = LaneGraph(net)
    lanes = cl.compile_lanes(graph)
    rng = np.random.default_rng(0)
    for k, idx in enumerate(lanes.indices):
        lane = net.get_lane(idx)
        p = lanes.params[k]
        assert lanes.ids[idx] == k and p[cl.P_LENGTH] == pytest.approx(lane.length, abs=0.0)
        for s, r in zip(rng.uniform(-5.0, lane.length + 5.0, 12), rng.uniform(-3.0, 3.0, 12), strict=True):
            x, y = cl.lane_position(p, lanes.poses, lanes.knots, s, r)
            np.testing.assert_allclose([x, y], lane.position(s, r), atol=GEOMETRY_TOL)
            assert abs(cl.wrap_to_pi(cl.lane_heading(p, lanes.poses, s) - lane.heading_at(s))) < GEOMETRY_TOL
            assert cl.lane_width(p, lanes.widths, s) == pytest.approx(lane.width_at(s), abs=GEOMETRY_TOL)
            point = np.array([x, y]) + rng.normal(0.0, 1.0, 2)
            np.testing.assert_allclose(cl.lane_local(p, lanes.poses, point[0], point[1]),
                                       lane.local_coordinates(point), atol=GEOMETRY_TOL)
            heading = float(rng.uniform(-np.pi, np.pi))
            assert cl.distance_with_heading(p, lanes.poses, point[0], point[1], heading) == pytest.approx(
                lane.distance_with_heading(point, heading), abs=GEOMETRY_TOL)
        # topology
        assert [lanes.indices[j] for j in lanes.successors(k)] == graph.successors(idx)
        side = [lanes.indices[lanes.road_first[k] + lanes.road_index[k] + d] for d in (-1, 1)
                if 0 <= lanes.road_index[k] + d < lanes.road_count[k]]
        assert side == graph.side_lanes(idx)


def test_polylines_and_arc_length_tables():
    net = _mixed_network()
    lanes = cl.compile_lanes(LaneGraph(net))
    for k, idx in enumerate(lanes.indices):
        lane = net.get_lane(idx)
        pts, arc = lanes.polyline(k)
        s = lanes.line_s[lanes.line_ptr[k]:lanes.line_ptr[k + 1]]
        np.testing.assert_allclose(pts, [lane.position(si, 0.0) for si in s], atol=GEOMETRY_TOL)
        assert s[0] == 0.0 and s[-1] == pytest.approx(lane.length)
        # arc length against a fine numerical integration of the centre line
        fine = np.linspace(0.0, lane.length, 20001)
        xy = np.array([lane.position(si, 0.0) for si in fine])
        true_arc = float(np.sum(np.hypot(*np.diff(xy, axis=0).T)))
        sag = cl.POLYLINE_STEP ** 2 / 8.0 / 20.0  # sagitta bound per chord for curvature radius >= 20 m
        assert arc[-1] == pytest.approx(true_arc, abs=len(arc) * sag + 1e-6)
        for a in np.linspace(0.0, arc[-1], 7):
            s_a = cl.arc_to_s(lanes.line_ptr, lanes.line_arc, lanes.line_s, k, a)
            assert 0.0 <= s_a <= lane.length + 1e-9
        assert cl.arc_to_s(lanes.line_ptr, lanes.line_arc, lanes.line_s, k, arc[-1]) == pytest.approx(lane.length)


# --- kernels against highway-env's vehicles ------------------------------------------------------------
def _road(net):
    from highway_env.road.road import Road

    return Road(network=net, vehicles=[], np_random=np.random.RandomState(0), record_history=False)


def test_controllers_and_bicycle_match_highway_env():
    from highway_env.vehicle.controller import ControlledVehicle
    from highway_env.vehicle.kinematics import Vehicle

    from rift_env.sim import kernels as sim_kernels
    from rift_env.sim.core import kernels as ck

    net = _mixed_network()
    lanes = cl.compile_lanes(LaneGraph(net))
    road = _road(net)
    rng = np.random.default_rng(1)
    for k, idx in enumerate(lanes.indices):
        lane = net.get_lane(idx)
        for _ in range(10):
            s, r = rng.uniform(0.0, lane.length), rng.uniform(-2.0, 2.0)
            heading = lane.heading_at(s) + rng.uniform(-0.6, 0.6)
            speed = float(rng.choice([0.0, 0.005, rng.uniform(0.5, 30.0)]))
            v = ControlledVehicle(road, lane.position(s, r), heading, speed, target_lane_index=idx)
            x, y = v.position
            assert ck.lane_steering(lanes.params[k], lanes.poses, x, y, heading, speed) == pytest.approx(
                v.steering_control(idx), abs=1e-12)
            target = float(rng.uniform(0.0, 30.0))
            assert ck.speed_control(target, speed) == pytest.approx(v.speed_control(target), abs=1e-12)
            acc, steer = rng.uniform(-6.0, 6.0), rng.uniform(-1.0, 1.0)
            w = Vehicle(road, lane.position(s, r), heading, speed)
            w.act({"acceleration": acc, "steering": steer})
            w.step(0.1)
            out = sim_kernels.bicycle_scalar(x, y, heading, speed, acc, steer, 0.1, ck.VEHICLE_LENGTH)
            np.testing.assert_allclose(out, [*w.position, w.heading, w.speed], atol=1e-12)


def test_collision_kernel_matches_highway_env_polygons():
    from highway_env import utils
    from highway_env.vehicle.kinematics import Vehicle

    from rift_env.sim.core import kernels as ck
    from rift_env.sim.core.state import F_HEADING, F_X, F_Y, I_CRASHED, TrafficState

    rng = np.random.default_rng(2)
    road = _road(_mixed_network())
    st = TrafficState.empty(2, 4)
    checked = 0
    for _ in range(400):
        a = Vehicle(road, rng.uniform(-1, 1, 2), rng.uniform(-np.pi, np.pi))
        b = Vehicle(road, rng.uniform(-7, 7, 2), rng.uniform(-np.pi, np.pi))
        hit = bool(utils.are_polygons_intersecting(a.polygon(), b.polygon(), np.zeros(2), np.zeros(2))[0])
        st.f[F_X, :], st.f[F_Y, :] = [a.position[0], b.position[0]], [a.position[1], b.position[1]]
        st.f[F_HEADING, :] = [a.heading, b.heading]
        st.i[I_CRASHED, :] = 0
        pairs = ck.collisions(2, st.f, st.i)
        assert (pairs.shape[0] == 1) == hit
        checked += hit
    assert checked > 20


def _scene(name: str, seed: int, num_vehicles: int = 24):
    from rift_env.config import make_config
    from rift_env.sim.world import World

    cfg = make_config(scenario=name, num_vehicles=num_vehicles, cbv_warmup_s=1e5)
    world = World(cfg, build_scenario(cfg.scenario, cfg.scenario_config))
    world.reset(seed)
    return world


def test_idm_and_mobil_match_route_vehicles():
    """highway-env's IDMVehicle.acceleration and mobil (through RouteVehicle) against the kernels, for
    every vehicle and side lane of a populated highway."""
    from rift_env.sim.core import kernels as ck
    from rift_env.sim.core.stepper import TrafficCore

    world = _scene("highway", 3, num_vehicles=40)
    for _ in range(30):
        world.advance({})
    world.road.refresh_index()
    core = TrafficCore.from_world(world)
    la, st = core.net.lanes, core.state
    occ_ptr, occ = ck.build_occupancy(core.n, st.f, st.i, la.params, la.poses, la.widths, la.road_first,
                                      la.road_index, la.road_count)
    column = {v.vehicle_id: k for k, v in enumerate(world.road.vehicles)}
    checked = 0
    for v in world.road.vehicles:
        k = column[v.vehicle_id]
        front, rear = world.road.neighbour_vehicles(v, v.lane_index)
        kf, kr, *_ = ck.neighbours(k, la.ids[v.lane_index], st.f, la.params, la.poses, occ_ptr, occ, la.succ_ptr,
                                   la.succ, la.pred_ptr, la.pred)
        assert kf == (column[front.vehicle_id] if front else -1) and kr == (column[rear.vehicle_id] if rear else -1)
        assert ck.he_idm(k, k, kf, st.f, st.i, la.params, la.poses) == pytest.approx(
            v.acceleration(v, front), abs=1e-12)
        lead, gap = world.road.leader(v)
        kl, kgap = ck.leader(k, st.f, st.i, st.route, la.params, la.poses, occ_ptr, occ)
        assert kl == (column[lead.vehicle_id] if lead else -1) and kgap == pytest.approx(gap, abs=1e-12)
        for side in world.graph.side_lanes(v.lane_index):
            expected = v._mobil(side)
            assert ck.mobil(k, la.ids[side], st.f, st.i, la.params, la.poses, occ_ptr, occ, la.succ_ptr, la.succ,
                            la.pred_ptr, la.pred) == expected
            checked += 1
    assert checked > 20


# --- the core against the object traffic ----------------------------------------------------------------
TRAJECTORY_TOL = 1e-9  # [m], [rad], [m/s] per step, over EQUIVALENCE_STEPS
EQUIVALENCE_STEPS = 150  # 15 s at dt 0.1


def _compare(world, core, steps: int) -> tuple[int, float, int]:
    """Step both; returns (steps done, worst state difference, vehicles that entered or left)."""
    worst, turnover = 0.0, 0
    for done in range(steps):
        if world.scenario_over:
            assert core.scenario_over and core.end_reason == world.end_reason
            return done, worst, turnover
        events = world.advance({})
        core_events = core.advance()
        assert sorted(core_events.collisions) == sorted(events.collisions)
        snap = core.snapshot()
        assert sorted(snap) == sorted(v.vehicle_id for v in world.road.vehicles), f"step {done}"
        turnover += len(core_events.entered) + len(core_events.left)
        for v in world.road.vehicles:
            x, y, h, speed, lane = snap[v.vehicle_id]
            assert lane == v.lane_index, f"step {done}, vehicle {v.vehicle_id}"
            worst = max(worst, abs(x - v.position[0]), abs(y - v.position[1]), abs(h - v.heading),
                        abs(speed - v.speed))
        assert worst < TRAJECTORY_TOL, f"step {done}"
    return steps, worst, turnover


@pytest.mark.parametrize("name", sorted(SCENARIOS))
def test_core_reproduces_world_trajectories(name):
    from rift_env.sim.core.stepper import TrafficCore

    world = _scene(name, 1)
    core = TrafficCore.from_world(world)
    done, worst, _ = _compare(world, core, EQUIVALENCE_STEPS)
    assert done > 50 and worst < TRAJECTORY_TOL


def test_core_is_deterministic():
    from rift_env.sim.core.stepper import TrafficCore

    runs = []
    for _ in range(2):
        core = TrafficCore.from_world(_scene("roundabout", 5))
        for _ in range(60):
            core.advance()
        runs.append((core.n, core.state.f[:, :core.n].copy(), core.state.i[:, :core.n].copy()))
    assert runs[0][0] == runs[1][0]
    np.testing.assert_array_equal(runs[0][1], runs[1][1])
    np.testing.assert_array_equal(runs[0][2], runs[1][2])


def _episode_stats(stepper, dt: float, max_steps: int) -> dict[str, float]:
    speeds, collisions, left, steps = [], 0, 0, 0
    while steps < max_steps:
        out = stepper()
        if out is None:
            break
        mean_speed, n_collisions, n_left = out
        speeds.append(mean_speed)
        collisions += n_collisions
        left += n_left
        steps += 1
    return {"mean_speed": float(np.mean(speeds)), "collisions": collisions, "flow": left / (steps * dt),
            "steps": steps}


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(SCENARIOS))
def test_core_episode_statistics_match_world(name):
    """Whole episodes on several seeds: mean speed, collisions and flow (vehicles leaving per second)."""
    from rift_env.sim.core.state import F_SPEED
    from rift_env.sim.core.stepper import TrafficCore

    for seed in (10, 11, 12):
        world = _scene(name, seed, num_vehicles=40)
        core = TrafficCore.from_world(world)
        dt, steps = world.config.episode.dt, world.config.episode_steps

        def world_step(world=world):
            if world.scenario_over:
                return None
            before = {v.vehicle_id for v in world.road.vehicles}
            events = world.advance({})
            after = {v.vehicle_id for v in world.road.vehicles}
            return np.mean([v.speed for v in world.road.vehicles]), len(events.collisions), len(before - after)

        def core_step(core=core):
            if core.scenario_over:
                return None
            events = core.advance()
            return float(np.mean(core.state.f[F_SPEED, :core.n])), len(events.collisions), len(events.left)

        a, b = _episode_stats(world_step, dt, steps), _episode_stats(core_step, dt, steps)
        assert a["steps"] == b["steps"] and a["collisions"] == b["collisions"]
        assert b["mean_speed"] == pytest.approx(a["mean_speed"], rel=1e-6)
        assert b["flow"] == pytest.approx(a["flow"], rel=1e-6)


def test_bench_traffic_smoke(capsys):
    import importlib.util
    import sys
    from pathlib import Path

    path = Path(__file__).resolve().parents[2] / "benchmarks" / "bench_traffic.py"
    spec = importlib.util.spec_from_file_location("bench_traffic", path)
    bench = importlib.util.module_from_spec(spec)
    sys.modules.setdefault("bench_traffic", bench)
    spec.loader.exec_module(bench)
    args = bench.parse_args(["--steps", "3", "--repeats", "1", "--cases", "intersection:6", "--no-sumo",
                             "--env-cases", "intersection:6"])
    assert not args.sumo
    assert bench.main(args) == 0
    out = capsys.readouterr().out
    assert out.count("| intersection | 6 |") == 2 and "compiled / python" in out


def test_core_takes_cbv_controls_and_refuses_bad_ones():
    """A core built from a world with CBVs needs a control for each of them; an external AV is flagged."""
    from rift_env.config import make_config
    from rift_env.sim.core.stepper import TrafficCore
    from rift_env.sim.world import World

    cfg = make_config(scenario="intersection")
    world = World(cfg, build_scenario(cfg.scenario, cfg.scenario_config))
    world.reset(3)
    while not world.cbvs:
        world.advance({})
    core = TrafficCore.from_world(world)
    assert list(core.cbvs) == list(world.cbvs) and core.ever_cbv == world.ever_cbv
    vid = next(iter(core.cbvs))
    with pytest.raises(ValueError, match=f"no control given for CBV\\(s\\) \\[{vid}\\]"):
        core.advance({})
    with pytest.raises(ValueError, match="must be a pair"):
        core.advance({v: "fast" for v in core.cbvs})
    with pytest.raises(ValueError, match="the AV"):
        core.advance({v: (0.0, 0.0) for v in core.cbvs}, av_control=(1.0,))
    controls = {v: (1.0, 0.05) for v in core.cbvs}
    events, world_events = core.advance(controls, av_control=(0.5, 0.0)), world.advance(controls, av_control=(0.5, 0.0))
    assert core.av_external and world.av_external
    assert events.released == world_events.released and events.new_cbvs == world_events.new_cbvs
    snap = core.snapshot()
    for v in world.road.vehicles:
        assert snap[v.vehicle_id][4] == v.lane_index
        np.testing.assert_allclose(snap[v.vehicle_id][:4], [*v.position, v.heading, v.speed], atol=TRAJECTORY_TOL)
