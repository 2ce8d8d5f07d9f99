"""Reference lines (SPEC section 3)."""

import numpy as np
import pytest

from rift_env.road.reference_lines import reference_lines
from rift_env.scenario import SCENARIOS

KW = dict(max_lines=4, n_points=120, spacing=1.0, merge_distance=0.5)


def line_points(lines, r):
    return lines.points[r][lines.point_mask[r]]


def test_spacing_is_exactly_one_metre_across_lane_joints(scenario):
    graph = scenario.graph
    # Inner lane of arm 0 close to the junction, turning left: straight -> arc -> straight joints.
    route = [("o0", "ir0", 0), ("ir0", "il1", 0), ("il1", "o1", 0)]
    position = graph.lanes[route[0]].position(100.0, 0.0)
    lines = reference_lines(graph, route[0], position, route, **KW)
    pts = line_points(lines, 0)
    assert len(pts) == 120
    spacing = np.linalg.norm(np.diff(pts[:, :2], axis=0), axis=1)
    assert np.max(np.abs(spacing - 1.0)) < 1e-6
    # the line really crosses both joints
    arc = graph.lanes[route[1]]
    local = np.array([arc.local_coordinates(p) for p in pts[:, :2]])
    on_arc = (local[:, 0] > 0) & (local[:, 0] < arc.length) & (np.abs(local[:, 1]) < 1e-6)
    assert on_arc.sum() > 20 and on_arc[0] == False and on_arc[-1] == False  # noqa: E712


def test_headings_are_continuous_and_unit(scenario):
    graph = scenario.graph
    route = [("o2", "ir2", 1), ("ir2", "il1", 0), ("il1", "o1", 1)]  # right turn, radius 10 m
    position = graph.lanes[route[0]].position(130.0, 0.0)
    lines = reference_lines(graph, route[0], position, route, **KW)
    pts = line_points(lines, 0)
    assert np.allclose(np.hypot(pts[:, 2], pts[:, 3]), 1.0)
    heading = np.unwrap(np.arctan2(pts[:, 3], pts[:, 2]))
    # a 1 m chord on the 10 m radius turns the heading by 2 arcsin(1/20) at most
    assert np.max(np.abs(np.diff(heading))) < 2 * np.arcsin(1 / 20) + 1e-9
    assert abs(heading[-1] - heading[0]) == pytest.approx(np.pi / 2, abs=1e-6)
    # heading matches the direction of travel between points
    chord = np.arctan2(np.diff(pts[:, 1]), np.diff(pts[:, 0]))
    assert np.max(np.abs(np.angle(np.exp(1j * (chord - heading[:-1]))))) < 0.06


def test_route_lane_change_and_fork_lines_on_a_two_lane_approach(scenario):
    graph = scenario.graph
    route = [("o1", "ir1", 0), ("ir1", "il3", 0), ("il3", "o3", 0)]  # straight from the inner lane
    position = graph.lanes[route[0]].position(40.0, 0.3)
    lines = reference_lines(graph, route[0], position, route, **KW)
    # the route, the lane change to the outer lane (straight on), the inner lane's other movement (left)
    assert lines.mask.tolist() == [True, True, True, False]
    assert lines.lanes[0] == tuple(route)
    assert lines.lanes[1] == (("o1", "ir1", 1), ("ir1", "il3", 1), ("il3", "o3", 1))
    assert lines.lanes[2][:2] == (("o1", "ir1", 0), ("ir1", "il2", 0))
    assert np.all(lines.point_mask[:3]) and not np.any(lines.point_mask[3:])
    assert np.all(lines.points[3:] == 0.0)
    # the branch shares the route's line up to the fork (the end of the approach lane)
    to_fork = int(graph.lengths[route[0]] - 40.0)
    assert np.allclose(lines.points[2, :to_fork], lines.points[0, :to_fork])
    assert np.linalg.norm(lines.points[2, -1, :2] - lines.points[0, -1, :2]) > 2.0  # 10 m past the fork
    # both lines start at the vehicle's projection onto their lane
    for r in range(2):
        lane = graph.lanes[lines.lanes[r][0]]
        s, lat = lane.local_coordinates(lines.points[r, 0, :2])
        assert abs(lat) < 1e-9 and s == pytest.approx(40.0)
    # 4 m apart, parallel
    assert np.allclose(np.linalg.norm(lines.points[0, :, :2] - lines.points[1, :, :2], axis=1), 4.0)


def test_lane_change_option_that_cannot_follow_the_route_is_dropped(scenario):
    graph = scenario.graph
    route = [("o0", "ir0", 1), ("ir0", "il3", 0), ("il3", "o3", 1)]  # right turn from the outer lane
    position = graph.lanes[route[0]].position(100.0, 0.0)
    lines = reference_lines(graph, route[0], position, route, **KW)
    # the inner lane cannot turn right; the outer lane's other movement (straight on) is a branch
    assert lines.mask.tolist() == [True, True, False, False]
    assert lines.lanes == (tuple(route), (("o0", "ir0", 1), ("ir0", "il2", 1), ("il2", "o2", 1)))


def test_a_lane_that_leaves_the_route_gives_its_movements(scenario):
    graph = scenario.graph
    # the route turns left from the inner lane; the vehicle is still on the outer lane
    route = [("o0", "ir0", 0), ("ir0", "il1", 0), ("il1", "o1", 0)]
    lane = ("o0", "ir0", 1)
    position = graph.lanes[lane].position(100.0, 0.0)
    lines = reference_lines(graph, lane, position, route, **KW)
    # the outer lane ends at the junction: its first movement (straight on) takes the place of the
    # line that ends there, then the lane change to the route, then the outer lane's right turn
    assert lines.mask.tolist() == [True, True, True, False]
    assert lines.lanes[0] == (lane, ("ir0", "il2", 1), ("il2", "o2", 1))
    assert lines.lanes[1] == tuple(route)
    assert lines.lanes[2] == (lane, ("ir0", "il3", 0), ("il3", "o3", 1))
    assert lines.point_mask[:3].all()


def test_forks_beyond_the_line_length_give_no_branch(scenario):
    graph = scenario.graph
    route = [("o1", "ir1", 0), ("ir1", "il3", 0), ("il3", "o3", 0)]
    far = graph.lengths[route[0]] - 121.0  # the fork 121 m ahead: beyond the 119 m line
    assert far > 0
    lines = reference_lines(graph, route[0], graph.lanes[route[0]].position(far, 0.0), route, **KW)
    assert lines.mask.tolist() == [True, True, False, False]
    near = reference_lines(graph, route[0], graph.lanes[route[0]].position(far + 15.0, 0.0), route, **KW)
    assert near.mask.tolist() == [True, True, True, False]


def test_fork_branches_by_hand(scenario):
    from rift_env.road.reference_lines import fork_branches

    graph = scenario.graph
    path = [("o1", "ir1", 0), ("ir1", "il3", 0), ("il3", "o3", 0)]
    s0 = graph.lengths[path[0]] - 30.0
    # one fork (30 m ahead); the exit lanes end the map, so a branch stops there
    assert fork_branches(graph, path, s0, 119.0) == [[("o1", "ir1", 0), ("ir1", "il2", 0), ("il2", "o2", 0)]]
    assert fork_branches(graph, path, s0, 29.0) == []
    # a path that stops at the fork: both movements with open_end, none without
    assert fork_branches(graph, path[:1], s0, 119.0) == []
    assert fork_branches(graph, path[:1], s0, 119.0, open_end=True) == [
        [("o1", "ir1", 0), ("ir1", "il3", 0), ("il3", "o3", 0)], [("o1", "ir1", 0), ("ir1", "il2", 0), ("il2", "o2", 0)]]


def test_near_duplicates_are_merged(scenario):
    graph = scenario.graph
    route = [("o1", "ir1", 0), ("ir1", "il3", 0), ("il3", "o3", 0)]
    position = graph.lanes[route[0]].position(40.0, 0.0)
    merged = reference_lines(graph, route[0], position, route, **{**KW, "merge_distance": 4.5})
    assert merged.mask.tolist() == [True, False, False, False]  # the parallel line (4 m away) merged
    kept = reference_lines(graph, route[0], position, route, **{**KW, "merge_distance": 3.5})
    assert kept.mask.sum() == 2


def test_line_ends_with_the_route(scenario):
    graph = scenario.graph
    route = [("il3", "o3", 0)]
    position = graph.lanes[route[0]].position(100.0, 0.0)
    lines = reference_lines(graph, route[0], position, route, **KW)
    n = lines.point_mask[0].sum()
    assert n == 51  # points at s = 100 ... 150
    assert lines.points[0, n - 1, 0] == pytest.approx(graph.end_point(route[0])[0])


def _lane_chains(graph, length: int) -> list[tuple]:
    """Every chain of ``length`` consecutive lanes (by successors) of a lane graph."""
    chains = [(lane,) for lane in graph.lane_indices]
    for _ in range(length - 1):
        chains = [chain + (succ,) for chain in chains for succ in graph.successors(chain[-1])]
    return chains


def _segment_loop_poses(path, d):
    """The points and headings of ``LanePath`` distances ``d`` from the loop over its segments."""
    return (path._by_segment(d, "positions", np.empty((d.size, 2))), path._by_segment(d, "headings", np.empty(d.size)))


@pytest.mark.parametrize("name", sorted(SCENARIOS))
def test_the_compiled_path_kernels_give_the_segment_loops_floats_on_every_scenario(name):
    """``LanePath.sample_poses``, ``poses``, ``positions`` and ``headings`` on paths of straight and
    circular lanes (compiled) against the loop over segments they replaced (``_equidistant``, then each
    segment's lane functions), bit for bit, on every chain of 1 to 3 lanes of the scenario, from random
    starts, with several spacings and point counts, and at random distances (unsorted, beyond the ends)."""
    graph = SCENARIOS[name].build(SCENARIOS[name].default_config()).graph
    rng = np.random.default_rng(0)
    compiled = fallback = 0
    for length in (1, 2, 3):
        for chain in _lane_chains(graph, length):
            path = graph.path(chain)
            if path._segment_arrays() is None:
                fallback += 1
                continue
            compiled += 1
            d = rng.uniform(-5.0, path.length + 5.0, 7)
            expected_points, expected_headings = _segment_loop_poses(path, d)
            for got in (path.poses(d), (path.positions(d), path.headings(d))):
                np.testing.assert_array_equal(got[0], expected_points)
                np.testing.assert_array_equal(got[1], expected_headings)
            for spacing in (0.5, 1.0, 2.5):
                for d0 in (0.0, *rng.uniform(-1.0, path.length + 1.0, 2), path.length):
                    n = int(rng.choice([1, 2, 40, 120]))
                    points, headings, d = path.sample_poses(d0, n, spacing)
                    expected_d = path._equidistant(d0, n, spacing)
                    expected_points, expected_headings = _segment_loop_poses(path, expected_d)
                    np.testing.assert_array_equal(d, expected_d)
                    np.testing.assert_array_equal(points, expected_points)
                    np.testing.assert_array_equal(headings, expected_headings)
    assert compiled > 0
    if name in ("intersection", "highway", "town"):  # straight and circular lanes only
        assert fallback == 0


def test_the_merge_distance_is_the_array_formula():
    from rift_env.sim.kernels import max_point_distance

    rng = np.random.default_rng(0)
    for _ in range(200):
        a, b = rng.normal(0, 50, (int(rng.integers(1, 130)), 4)), rng.normal(0, 50, (int(rng.integers(1, 130)), 4))
        k = min(len(a), len(b))
        assert max_point_distance(a, b, k) == float(np.max(np.linalg.norm(a[:k, :2] - b[:k, :2], axis=1)))
