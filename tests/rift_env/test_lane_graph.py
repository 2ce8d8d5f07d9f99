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


def test_distance_from_side_lane_and_unreachable(scenario):
    graph = scenario.graph
    # From the outer lane of arm 0 the left turn needs the inner lane: reachable only with a side start.
    goal = ("il1", "o1", 0)
    assert np.isinf(graph.distance(("o0", "ir0", 1), 10.0, goal, 5.0, allow_side_start=False))
    d = graph.distance(("o0", "ir0", 1), 10.0, goal, 5.0)
    assert d == pytest.approx(graph.lengths[("o0", "ir0", 0)] - 10.0 + graph.lengths[("ir0", "il1", 0)] + 5.0)
