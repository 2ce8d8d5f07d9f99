"""CBV selection (SPEC section 4) on hand-built scenes, release rules and the selection rate."""

import math

import numpy as np
import pytest

from rift_env.cbv.selection import interaction_points, select_cbvs
from rift_env.config import EnvConfig, make_config
from rift_env.sim.world import World

AV_ROUTE = [("o0", "ir0", 0), ("ir0", "il2", 0), ("il2", "o2", 0)]  # straight through, x = 2
BV_ROUTE = [("o1", "ir1", 0), ("ir1", "il3", 0), ("il3", "o3", 0)]  # crossing, y = 2


def scene(scenario, bv_s, **overrides):
    cfg = make_config(num_vehicles=0, **overrides)
    world = World(cfg, scenario)
    world.reset(0, populate=False)
    world.place(AV_ROUTE, 125.0, 8.0, role="av")
    bv = world.place(BV_ROUTE, bv_s, 8.0)
    return world, bv


def independent_min_difference(world, bv):
    """min |D_bv - D_av| over the AV's route points, with brute-force lane-path distances."""
    cfg, graph, av = world.config, world.graph, world.av
    best = np.inf
    path = graph.path(av.route)
    for k in range(1, int(cfg.cbv.interaction_horizon / cfg.cbv.interaction_spacing) + 1):
        d_av = k * cfg.cbv.interaction_spacing
        d = av.s + d_av
        lane_no = int(np.searchsorted(path.offsets, d, side="right") - 1)
        lane, s = av.route[lane_no], d - path.offsets[lane_no]
        p = graph.lanes[lane].position(s, 0.0)
        rel = p - bv.position
        dist = np.linalg.norm(rel)
        if dist > cfg.cbv.interaction_max_distance or rel @ [np.cos(bv.heading), np.sin(bv.heading)] < np.cos(
                np.radians(cfg.cbv.interaction_cone_deg)) * dist:
            continue
        for start in [bv.lane_index] + graph.side_lanes(bv.lane_index):
            # walk the lane sequence by hand: start lane remainder + whole lanes + s on the goal lane
            frontier = [(start, graph.lengths[start] - bv.s)]
            if start == lane and s >= bv.s:
                best = min(best, abs((s - bv.s) - d_av))
            while frontier:
                cur, cost = frontier.pop()
                for nxt in graph.successors(cur):
                    if nxt == lane:
                        best = min(best, abs(cost + s - d_av))
                    frontier.append((nxt, cost + graph.lengths[nxt]))
    return best


def test_bv_matching_the_av_within_delta_is_selected(scenario):
    world, bv = scene(scenario, bv_s=129.0)  # both ~39 m from the crossing at (2, 2)
    assert 10.0 <= np.linalg.norm(bv.position - world.av.position) <= 60.0
    diff = independent_min_difference(world, bv)
    assert diff < world.config.cbv.delta
    new = world.select_new_cbvs()
    assert new == [bv.vehicle_id]
    sel = world.cbvs[bv.vehicle_id].selection
    assert sel.distance_difference == pytest.approx(diff, abs=1e-9)
    assert abs(sel.bv_distance - sel.av_distance) == pytest.approx(sel.distance_difference)
    assert world.vehicle(bv.vehicle_id).role == "cbv"
    # the CBV's route: A* path to the interaction point, extended to about cbv_route_length
    assert sel.route[0] == bv.lane_index and sel.interaction_lane in sel.route
    assert world.vehicle(bv.vehicle_id).route_remaining() >= world.config.cbv.cbv_route_length - 1.0 or \
        not world.graph.successors(sel.route[-1])
    info = sel.as_info()
    assert set(info) >= {"interaction_point", "distance_difference", "route"}


@pytest.mark.parametrize("bv_s, delta", [(129.0, 1e-3), (129.0, 2.0), (140.0, 15.0), (110.0, 15.0)])
def test_selection_agrees_with_an_independent_computation(scenario, bv_s, delta):
    world, bv = scene(scenario, bv_s=bv_s, delta=delta)
    in_range = 10.0 <= np.linalg.norm(bv.position - world.av.position) <= 60.0
    expected = in_range and independent_min_difference(world, bv) < delta
    assert (world.select_new_cbvs() == [bv.vehicle_id]) == expected


def test_bv_outside_the_distance_band_is_not_a_candidate(scenario):
    world, bv = scene(scenario, bv_s=40.0)  # ~130 m away
    assert world.cbv_candidates() == []
    assert world.select_new_cbvs() == []


def test_pure_selection_ranks_by_difference_then_distance(scenario):
    world, bv = scene(scenario, bv_s=129.0)
    other = world.place(BV_ROUTE, 120.0, 8.0)
    candidates = world.cbv_candidates()
    av = world.av
    points = interaction_points(world.graph, av.route, av.s, 80.0, 4.0)
    assert [p.av_distance for p in points[:3]] == [4.0, 8.0, 12.0]
    sels = select_cbvs(world.graph, av.position, points, candidates, delta=15.0, max_distance=90.0, cone_deg=75.0,
                       route_length=160.0, rng=np.random.default_rng(0))
    diffs = [s.distance_difference for s in sels]
    assert diffs == sorted(diffs) and {s.vehicle_id for s in sels} <= {bv.vehicle_id, other.vehicle_id}


def test_release_on_collision_removes_and_never_reselects(scenario):
    world, bv = scene(scenario, bv_s=129.0)
    world.select_new_cbvs()
    vid = bv.vehicle_id
    blocker = world.place([("o1", "ir1", 0)], 140.0, 0.0)  # parked right ahead of the CBV
    released = None
    for _ in range(40):
        events = world.advance({vid: (3.0, 0.0)} if vid in world.cbvs else {})
        if vid in events.released:
            released = events.released[vid]
            break
    assert released == "collision"
    assert vid in world.vehicles  # still observable during this step ...
    world.flush_removals()
    assert vid not in world.vehicles  # ... then removed
    assert blocker.vehicle_id not in world.vehicles  # the crashed BV leaves the road as well
    assert vid in world.ever_cbv


def test_release_on_route_end_hands_back_to_rule_based_driver(scenario):
    world, bv = scene(scenario, bv_s=129.0)
    world.select_new_cbvs()
    vid = bv.vehicle_id
    v = world.vehicle(vid)
    v.route = [v.lane_index]  # the route now ends at the end of this lane, ~21 m ahead
    world.cbvs[vid].goal_road = v.lane_index[:2]
    released = None
    for _ in range(60):
        events = world.advance({vid: (0.0, 0.0)} if vid in world.cbvs else {})
        released = events.released.get(vid, released)
        if released:
            break
    assert released == "route_end"
    assert world.vehicle(vid).role == "bv" and vid not in world.cbvs
    for _ in range(5):
        world.advance({})
        assert all(c.vehicle_id != vid for c in world.cbv_candidates())


def test_at_least_one_cbv_in_90_percent_of_20_default_episodes(scenario):
    cfg = EnvConfig()
    world = World(cfg, scenario)
    selected = 0
    for seed in range(20):
        world.reset(seed)
        ever = False
        while not world.scenario_over and not ever:
            world.advance({i: (0.0, 0.0) for i in world.cbvs})
            ever = bool(world.ever_cbv)
        selected += ever
    print(f"episodes with a CBV: {selected}/20")
    assert selected >= 18


def test_cbv_released_at_the_end_of_the_road_is_still_observable_in_that_step(scenario):
    cfg = make_config(num_vehicles=0)
    world = World(cfg, scenario)
    world.reset(0, populate=False)
    world.place(AV_ROUTE, 125.0, 8.0, role="av")
    exit_lane = ("il3", "o3", 0)
    bv = world.place([exit_lane], 140.0, 10.0)  # 10 m before the end of an exit (no successor)
    world.ever_cbv.add(bv.vehicle_id)
    from rift_env.cbv.selection import CBVSelection
    from rift_env.sim.world import CBVState

    world.cbvs[bv.vehicle_id] = CBVState(bv.vehicle_id, CBVSelection(bv.vehicle_id, bv.position, exit_lane, 140.0,
                                                                      0.0, 0.0, 0.0, 0.0, (exit_lane,)), 0)
    bv.role = "cbv"
    for _ in range(30):
        events = world.advance({bv.vehicle_id: (0.0, 0.0)} if bv.vehicle_id in world.cbvs else {})
        if bv.vehicle_id in events.released:
            assert bv.vehicle_id in world.vehicles  # not removed before its agent's last look
            break
    else:
        raise AssertionError("the CBV was never released")
    world.advance({})
    world.advance({})
    assert bv.vehicle_id not in world.vehicles  # then it leaves the road like any BV


def test_a_cbv_that_takes_another_branch_of_a_fork_gets_a_route_along_it(scenario):
    from rift_env.cbv.selection import CBVSelection
    from rift_env.features.observation import MapPolylines, observe
    from rift_env.policies import ReferenceLineFollower
    from rift_env.road.reference_lines import reference_lines
    from rift_env.sim.world import CBVState

    cfg = make_config(num_vehicles=0)
    world = World(cfg, scenario)
    world.reset(0, populate=False)
    world.place([("o0", "ir0", 0)], 20.0, 0.0, role="av")  # parked far from the CBV's way
    route = [("o1", "ir1", 0), ("ir1", "il3", 0), ("il3", "o3", 0)]  # straight on from the inner lane
    start = scenario.graph.lengths[route[0]] - 30.0
    cbv = world.place(route, start, 8.0)
    world.cbvs[cbv.vehicle_id] = CBVState(cbv.vehicle_id, CBVSelection(cbv.vehicle_id, cbv.position, route[-1], 100.0,
                                                                        0.0, 0.0, 0.0, 0.0, tuple(route)), 0)
    cbv.role = "cbv"
    polylines = MapPolylines.build(scenario.graph, cfg.observation.polyline_length, cfg.observation.polyline_points)
    kw = dict(max_lines=cfg.observation.max_reference_lines, n_points=cfg.observation.reference_line_points,
              spacing=cfg.observation.reference_line_spacing, merge_distance=cfg.observation.reference_line_merge_distance)
    lines = reference_lines(scenario.graph, cbv.lane_index, cbv.position, cbv.route, **kw)
    assert lines.lanes[2][1] == ("ir1", "il2", 0)  # line 2: the left turn, a branch of the fork
    left = {("ir1", "il2", 0), ("il2", "o2", 0)}
    for _ in range(100):  # 10 s: through the junction and onto the exit
        lines = reference_lines(scenario.graph, cbv.lane_index, cbv.position, cbv.route, **kw)
        line = next(r for r, lanes in enumerate(lines.lanes) if left & set(lanes))  # follow the left turn
        driver = ReferenceLineFollower(target_speed=8.0, line=line, action_type="continuous")
        action = driver(observe(world, cbv.vehicle_id, lines, polylines))
        events = world.advance({cbv.vehicle_id: (5.0 * float(action[0]), np.pi / 4 * float(action[1]))})
        assert not events.released  # it stays a CBV: it left its route, not the road
    assert cbv.lane_index[:2] == ("il2", "o2") and abs(cbv.lateral) < 1.0  # it turned left
    lines = reference_lines(scenario.graph, cbv.lane_index, cbv.position, cbv.route, **kw)
    assert lines.lanes[0][0] == cbv.lane_index  # its line 0 follows the branch it took
    assert cbv.route[0] == cbv.lane_index and world.cbvs[cbv.vehicle_id].goal_road == cbv.route[-1][:2]
    assert cbv.route_remaining() > 2.0


@pytest.mark.parametrize("backend", ["python", "compiled"])
def test_a_cbv_far_off_its_lane_stays_a_cbv_and_its_off_road_steps_count(backend):
    """A CBV more than 10 m off its lane is not released (it was, as "lost", so its time off the road
    went uncounted): it stays with its agent, and every step it spends off the road counts in ORR."""
    import rift_env
    from rift_env.metrics import MetricsRecorder

    env = rift_env.parallel_env(scenario="intersection", traffic_backend=backend, max_cycles=12)
    recorder = MetricsRecorder()
    recorder.attach(env.sim)
    obs, _ = env.reset(seed=3)
    agent = env.agents[0]
    vid = env.vehicle_of(agent)
    world = env.sim.world
    v = world.vehicle(vid)
    normal = np.array([-np.sin(v.heading), np.cos(v.heading)])
    v.position = v.position - 16.0 * normal  # 16 m to the right: beyond the kerb, over 10 m from any lane
    v.on_state_update()
    world.invalidate_core()
    assert abs(v.lateral) > 10.0 and env.sim.is_offroad(vid)
    stay = np.zeros((80, 2), dtype=np.float32)  # hold still: it stays where it was put
    steps = 0
    while env.agents:
        actions = {a: (stay if a == agent else rift_env.ReferenceLineFollower()(obs[a])) for a in env.agents}
        obs, _, terms, truncs, infos = env.step(actions)
        if agent in infos:
            assert not terms[agent] and infos[agent]["offroad"]  # not released, off the road
            assert "released" not in infos[agent] or not infos[agent]["released"]
            steps += 1
    assert steps >= 10 and vid in world.vehicles
    record = recorder.episodes[-1] if recorder.episodes else recorder.end_episode(env.sim)
    mine = record.cbv_id == vid
    assert mine.sum() == steps and record.offroad[mine].all()  # every one of its steps counts off-road


def test_the_cone_test_of_many_candidates_is_the_scalar_rule_point_by_point():
    from rift_env.cbv.selection import in_cone, points_in_cones

    rng = np.random.default_rng(3)
    points = rng.uniform(-100.0, 100.0, (40, 2))
    origins = rng.uniform(-60.0, 60.0, (9, 2))
    headings = rng.uniform(-np.pi, np.pi, 9)
    directions = np.array([[np.cos(h), np.sin(h)] for h in headings])
    cos_cone = np.cos(np.radians(75.0))
    # points on the bounds: at exactly the distance limit, on the cone's edge, on the origin itself
    points[0] = origins[0] + 90.0 * directions[0]
    edge = np.radians(75.0)
    points[1] = origins[1] + 50.0 * np.array([np.cos(headings[1] + edge), np.sin(headings[1] + edge)])
    points[2] = origins[2]
    got = points_in_cones(points, origins, directions, 90.0, cos_cone)
    want = [[n for n in range(len(points)) if in_cone(points[n] - origins[c], directions[c], 90.0, cos_cone)]
            for c in range(len(origins))]
    assert got == want and any(got) and points_in_cones(points, origins[:0], directions[:0], 90.0, cos_cone) == []
    # the rule itself, from angles instead of the cosine (SPEC section 4): 0 < distance <= 90 m and at
    # most 75 degrees off the heading; points within 1e-6 of a bound are left to the exact test above
    for c in range(len(origins)):
        for n in range(3, len(points)):
            rel = points[n] - origins[c]
            dist = math.hypot(*rel)
            off = abs((math.atan2(rel[1], rel[0]) - headings[c] + math.pi) % (2 * math.pi) - math.pi)
            if abs(dist - 90.0) > 1e-6 and abs(math.degrees(off) - 75.0) > 1e-6:
                assert (n in got[c]) == (dist <= 90.0 and math.degrees(off) <= 75.0), (c, n)
    assert 2 not in got[2]  # a point on the candidate itself never counts


def test_the_interaction_point_arrays_are_the_points(scenario):
    from rift_env.cbv.selection import InteractionPoints, interaction_point_arrays

    world, bv = scene(scenario, bv_s=129.0)
    av = world.av
    arrays = interaction_point_arrays(world.graph, av.route, av.s, 80.0, 4.0)
    points = interaction_points(world.graph, av.route, av.s, 80.0, 4.0)
    assert len(arrays) == len(points) == 20
    for n, p in enumerate(points):
        q = arrays.point(n)
        assert (q.lane, q.s, q.av_distance) == (p.lane, p.s, p.av_distance) and np.array_equal(q.position, p.position)
    again = InteractionPoints.of(points)
    assert again.lanes == arrays.lanes and np.array_equal(again.s, arrays.s)
    assert np.array_equal(again.positions, arrays.positions) and np.array_equal(again.av_distance, arrays.av_distance)
    kwargs = dict(delta=15.0, max_distance=90.0, cone_deg=75.0, route_length=160.0)
    candidates = world.cbv_candidates()
    by_list = select_cbvs(world.graph, av.position, points, candidates, rng=np.random.default_rng(0), **kwargs)
    by_arrays = select_cbvs(world.graph, av.position, arrays, candidates, rng=np.random.default_rng(0), **kwargs)
    assert [s.as_info() for s in by_list] == [s.as_info() for s in by_arrays] and by_list


def scalar_best_points(graph, points, candidates, max_distance, cos_cone):
    """Each candidate's best ``(|D_bv - D_av|, point, D_bv, start)`` by one A* per (point, start), in a
    loop over points then starts with a strict "<" (the selection's rule, one pair at a time)."""
    from rift_env.cbv.selection import in_cone

    out = []
    for cand in candidates:
        direction = np.array([np.cos(cand.heading), np.sin(cand.heading)])
        best = None
        for n in range(len(points)):
            if not in_cone(points.positions[n] - cand.position, direction, max_distance, cos_cone):
                continue
            for start in [cand.lane] + graph.side_lanes(cand.lane):
                route = graph.shortest_route(start, points.lanes[n], cand.s, float(points.s[n]))
                if route is None:
                    continue
                diff = abs(route.length - float(points.av_distance[n]))
                if best is None or diff < best[0]:
                    best = (diff, n, route.length, start)
        out.append(best)
    return out


def test_the_batched_scoring_is_the_scalar_loop_on_traffic_of_every_scenario():
    """Every candidate's best point, difference, D_bv and start lane, over the states a reset passes
    through, equal to one shortest_route per (point, start) pair."""
    import gymnasium as gym

    import rift_env
    from rift_env.cbv.selection import _best_points, interaction_point_arrays

    compared = found = 0
    for env_id in ("RIFT-Intersection-v0", "RIFT-Roundabout-v0", "RIFT-Merge-v0", "RIFT-Town-v0"):
        env = gym.make(env_id, num_vehicles=20)
        sim = env.unwrapped.sim
        cfg = sim.world.config.cbv
        cos_cone = np.cos(np.radians(cfg.interaction_cone_deg))
        follower = rift_env.ReferenceLineFollower()
        for seed in range(2):
            obs, _ = env.reset(seed=seed)
            for _ in range(30):
                world = sim.world
                av = world.av
                points = interaction_point_arrays(world.graph, av.route, min(max(av.s, 0.0), av.lane.length),
                                                  cfg.interaction_horizon, cfg.interaction_spacing)
                candidates = [rift_env.cbv.selection.CBVCandidate(v.vehicle_id, v.lane_index, v.s, v.position.copy(),
                                                                  float(v.heading))
                              for v in world.road.vehicles if v.vehicle_id != 0]
                got = _best_points(world.graph, points, candidates, cfg.interaction_max_distance, cos_cone)
                want = scalar_best_points(world.graph, points, candidates, cfg.interaction_max_distance, cos_cone)
                for g, w in zip(got, want, strict=True):
                    assert (g is None) == (w is None)
                    if w is not None:
                        assert (g[0], g[1].lane, g[1].s, g[2], g[3]) == (w[0], points.lanes[w[1]], points.s[w[1]], w[2],
                                                                         w[3])
                        found += 1
                compared += len(candidates)
                obs, _, terminated, truncated, _ = env.step(follower(obs))
                if terminated or truncated:
                    break
    assert compared > 1000 and found > 100
