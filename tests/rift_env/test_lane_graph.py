"""Lane graph and A*: distances equal a brute-force minimum over all simple paths."""

import itertools

import numpy as np
import pytest


def brute_force_distance(graph, start, goal, s_start, s_goal):
    """Minimum over every simple lane path (depth-first enumeration), costs = lane lengths."""
    best = np.inf
    if start == goal and s_goal >= s_start:
        best = s_goal - s_start

    def dfs(lane, visited, cost):
        nonlocal best
        for nxt in graph.successors(lane):
            if nxt in visited:
                continue
            if nxt == goal:
                best = min(best, cost + s_goal)
            dfs(nxt, visited | {nxt}, cost + graph.lengths[nxt])

    dfs(start, {start}, graph.lengths[start] - s_start)
    return best


def test_network_has_two_lanes_per_direction_and_all_movements(scenario):
    graph = scenario.graph
    for k in range(4):
        assert len(graph.network.graph[f"o{k}"][f"ir{k}"]) == 2
        assert len(graph.network.graph[f"il{k}"][f"o{k}"]) == 2
        exits = {route[-1][1] for lane in (0, 1) for route in scenario.movements_from((f"o{k}", f"ir{k}", lane))}
        assert exits == {f"o{(k + 1) % 4}", f"o{(k + 2) % 4}", f"o{(k - 1) % 4}"}  # left, straight, right
    approach = graph.lanes[("o0", "ir0", 0)]
    assert approach.length >= 10.0 * approach.speed_limit  # 10 s of driving at the limit
    priorities = {graph.lanes[(f"o{k}", f"ir{k}", 0)].priority for k in range(4)}
    assert len(priorities) == 2  # major and minor road


def test_successors_are_geometrically_continuous(scenario):
    graph = scenario.graph
    for lane in graph.lane_indices:
        for nxt in graph.successors(lane):
            assert np.linalg.norm(graph.end_point(lane) - graph.start_point(nxt)) < 1e-6


def test_astar_equals_brute_force_over_all_lane_pairs(scenario):
    graph = scenario.graph
    rng = np.random.default_rng(0)
    checked = 0
    for start, goal in itertools.product(graph.lane_indices, repeat=2):
        s_start = float(rng.uniform(0, graph.lengths[start]))
        s_goal = float(rng.uniform(0, graph.lengths[goal]))
        expected = brute_force_distance(graph, start, goal, s_start, s_goal)
        route = graph.shortest_route(start, goal, s_start, s_goal)
        if np.isinf(expected):
            assert route is None
            continue
        checked += 1
        assert route.length == pytest.approx(expected, abs=1e-9)
        assert route.lanes[0] == start and route.lanes[-1] == goal
        # the returned lanes are a real path whose length is the reported one
        for a, b in zip(route.lanes[:-1], route.lanes[1:], strict=False):
            assert b in graph.successors(a)
        if len(route.lanes) > 1:
            inner = sum(graph.lengths[x] for x in route.lanes[1:-1])
            assert graph.lengths[start] - s_start + inner + s_goal == pytest.approx(route.length)
    assert checked >= 50


def test_route_lengths_are_the_shortest_routes_lengths_bit_for_bit(scenario):
    """The batched lengths (CBV selection's) equal one shortest_route call per goal, unreachable as inf,
    the same lane ahead and behind the start included."""
    graph = scenario.graph
    rng = np.random.default_rng(1)
    lanes = list(graph.lane_indices)
    for start in lanes[::3]:
        s_start = float(rng.uniform(0, graph.lengths[start]))
        goals = [start, start] + [lanes[int(k)] for k in rng.integers(len(lanes), size=30)]
        s_goals = np.array([s_start + 1.0, max(s_start - 1.0, 0.0)] + [float(rng.uniform(0, graph.lengths[g]))
                                                                      for g in goals[2:]])
        got = graph.route_lengths(start, s_start, goals, s_goals)
        routes = [graph.shortest_route(start, g, s_start, float(sg)) for g, sg in zip(goals, s_goals, strict=True)]
        expected = np.array([np.inf if r is None else r.length for r in routes])
        np.testing.assert_array_equal(got, expected)
        assert np.isfinite(got[0]) and got[0] == pytest.approx(1.0)


def test_a_lane_sequence_has_one_path_object(scenario):
    graph = scenario.graph
    route = [("o0", "ir0", 0), ("ir0", "il1", 0), ("il1", "o1", 0)]
    assert graph.path(route) is graph.path(tuple(route))
    assert graph.path(route).length == pytest.approx(sum(graph.lengths[lane] for lane in route))


def test_distance_from_side_lane_and_unreachable(scenario):
    graph = scenario.graph
    # From the outer lane of arm 0 the left turn needs the inner lane: reachable only with a side start.
    goal = ("il1", "o1", 0)
    assert np.isinf(graph.distance(("o0", "ir0", 1), 10.0, goal, 5.0, allow_side_start=False))
    d = graph.distance(("o0", "ir0", 1), 10.0, goal, 5.0)
    assert d == pytest.approx(graph.lengths[("o0", "ir0", 0)] - 10.0 + graph.lengths[("ir0", "il1", 0)] + 5.0)


def test_intersection_successors_are_those_of_the_touching_rule(scenario):
    """On the intersection the joint rule gives what 0.1 m / 10 degrees gave."""
    graph = scenario.graph
    for lane in graph.lane_indices:
        end, heading = graph.end_point(lane), graph.lanes[lane].heading_at(graph.lengths[lane])
        expected = []
        for b, lanes in graph.network.graph.get(lane[1], {}).items():
            for i, nxt in enumerate(lanes):
                turn = abs((nxt.heading_at(0.0) - heading + np.pi) % (2 * np.pi) - np.pi)
                if np.linalg.norm(graph.start_point((lane[1], b, i)) - end) < 0.1 and turn < np.radians(10.0):
                    expected.append((lane[1], b, i))
        assert graph.successors(lane) == expected
        assert all(graph.joint_gaps[(lane, nxt)] == 0.0 for nxt in expected)


def test_joint_rule_cases():
    from rift_env.road.lane_graph import is_joint

    origin = np.zeros(2)
    assert is_joint(origin, 0.0, origin, np.radians(66.0))  # touching with a kink (roundabout-generic)
    assert not is_joint(origin, 0.0, origin, np.radians(90.0))
    assert not is_joint(origin, 0.0, np.array([0.0, 4.0]), 0.0)  # the neighbour one lane to the side
    assert not is_joint(origin, 0.0, np.array([1.0, 4.0]), 0.0)  # ... even slightly ahead
    assert is_joint(origin, 0.0, np.array([2.0, 0.2]), 0.0)  # a short gap along the lanes
    assert is_joint(origin, 0.0, np.array([-2.6, 0.1]), np.radians(5.0))  # an overlap (racetrack)
    h0, h1 = np.radians(-70.6), np.radians(-24.0)  # roundabout-v0's entry onto the ring
    g = 5.6 * np.array([np.cos(np.radians(-39.7)), np.sin(np.radians(-39.7))])
    assert is_joint(origin, h0, g, h1)
    assert not is_joint(origin, h0, -g, h1)  # behind
    aside = 5.6 * np.array([np.cos(np.radians(-100.0)), np.sin(np.radians(-100.0))])
    assert not is_joint(origin, h0, aside, h1)  # a gap outside the turn's sweep
    assert not is_joint(origin, h0, 1.2 * g, h1)  # beyond 6 m
    assert is_joint(origin, h0, 1.2 * g, h1, joint_tolerance=8.0)


def test_explicit_joints_replace_geometric_ones(scenario):
    from rift_env.road.lane_graph import LaneGraph

    a, far = ("o0", "ir0", 1), ("il1", "o1", 0)
    graph = LaneGraph(scenario.network, joints={a: [far]})
    assert graph.successors(a) == [far] and a in graph.predecessors(far)
    gap = float(np.linalg.norm(graph.start_point(far) - graph.end_point(a)))
    assert graph.joint_gaps[(a, far)] == pytest.approx(gap) and gap > 1.0
    route = graph.shortest_route(a, far, 10.0, 1.0)
    assert route.lanes == (a, far)
    assert route.length == pytest.approx(graph.lengths[a] - 10.0 + gap + 1.0)
    other = ("o0", "ir0", 0)
    assert graph.successors(other) == scenario.graph.successors(other)
    assert LaneGraph(scenario.network, joints={a: []}).successors(a) == []
    with pytest.raises(KeyError):
        LaneGraph(scenario.network, joints={("x", "y", 0): []})


def test_side_lanes_are_the_adjacent_lanes_on_the_intersection(scenario):
    graph = scenario.graph
    for lane in graph.lane_indices:
        adjacent = graph.adjacent_lanes(lane)
        if lane[0].startswith("ir"):
            continue  # junction movements: straight lanes side by side, turns apart
        assert {a.lane for a in adjacent} == set(graph.side_lanes(lane))
        for a in adjacent:
            assert a.s_start == 0.0 and a.s_end == pytest.approx(graph.lengths[lane])
            assert a.offset == pytest.approx(scenario.config.lane_width)
            assert graph.lanes[lane].position(5.0, a.side * a.offset) == pytest.approx(
                graph.lanes[a.lane].position(5.0, 0.0))
