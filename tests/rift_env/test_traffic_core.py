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
