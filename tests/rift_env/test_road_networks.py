"""The road layer on highway-env's own road networks: joints, reachability, A*, converging conflicts,
sine and poly lane geometry, equidistant sampling and the drivable area."""

from __future__ import annotations

import warnings
from types import SimpleNamespace

import gymnasium
import highway_env  # noqa: F401 - registers the environments
import numpy as np
import pytest
from highway_env.road.lane import PolyLane, PolyLaneFixedWidth, SineLane
from highway_env.road.road import RoadNetwork
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from rift_env.road.drivable import DrivableArea, lane_margin
from rift_env.road.geometry import (
    LanePath,
    chord_step,
    lane_headings,
    lane_local_coordinates,
    lane_positions,
)
from rift_env.road.lane_graph import LaneGraph
from rift_env.sim.junction import (
    JunctionManager,
    junction_lanes,
    lane_conflicts,
    yield_relations,
)
from rift_env.sim.kernels import lane_margins

ENV_IDS = ["intersection-v0", "roundabout-v0", "merge-v0", "highway-v0", "exit-v0", "u-turn-v0"]
RING = ["se", "ex", "ee", "nx", "ne", "wx", "we", "sx"]  # roundabout-v0's ring nodes, in driving order
ARMS = {"s": ("ser", "ses", "se", "sx", "sxs", "sxr"), "e": ("eer", "ees", "ee", "ex", "exs", "exr"),
        "n": ("ner", "nes", "ne", "nx", "nxs", "nxr"), "w": ("wer", "wes", "we", "wx", "wxs", "wxr")}


def _wrap(angle):
    return (angle + np.pi) % (2 * np.pi) - np.pi


def _poly_network() -> RoadNetwork:
    """Poly lanes (fixed and varying width, gentle and tight curves) and a steep sine lane."""
    net = RoadNetwork()
    pts = [(x, 3 * np.sin(x / 15.0) + 0.02 * x ** 1.5) for x in np.linspace(0.0, 90.0, 23)]
    net.add_lane("p0", "p1", PolyLaneFixedWidth(pts, width=4.0))
    shifted = [(x, y + 30.0) for x, y in pts]
    left = [(x, y + 2.0 + 0.8 * np.sin(x / 9.0)) for x, y in shifted]
    right = [(x, y - 2.2) for x, y in shifted]
    net.add_lane("q0", "q1", PolyLane(shifted, left, right))
    arc = [(60 + 25 * np.cos(t), 30 + 25 * np.sin(t)) for t in np.linspace(-np.pi / 2, np.pi, 40)]
    net.add_lane("r0", "r1", PolyLaneFixedWidth(arc, width=3.5))
    net.add_lane("s0", "s1", SineLane([0.0, -30.0], [120.0, -30.0], 6.0, 2 * np.pi / 40, 0.3, width=4.0))
    return net


@pytest.fixture(scope="module")
def networks() -> dict[str, RoadNetwork]:
    out = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for env_id in ENV_IDS:
            env = gymnasium.make(env_id).unwrapped
            env.reset(seed=0)
            out[env_id] = env.road.network
            env.close()
    out["poly"] = _poly_network()
    return out


@pytest.fixture(scope="module")
def graphs(networks) -> dict[str, LaneGraph]:
    return {name: LaneGraph(net) for name, net in networks.items()}


@pytest.fixture(scope="module")
def managers(graphs) -> dict[str, JunctionManager]:
    return {name: JunctionManager(graphs[name]) for name in ENV_IDS}


# --- joints --------------------------------------------------------------------------------------------
def _expected_gap_joints(env_id: str) -> set[tuple]:
    """Joints with a gap: roundabout-v0's entries onto and exits off the outer ring lane (5.60 m)."""
    if env_id != "roundabout-v0":
        return set()
    out = set()
    for _, entry, join, exit_node, exit_end, _ in ARMS.values():
        before = RING[RING.index(exit_node) - 1]
        out.add(((entry, join, 0), (join, RING[(RING.index(join) + 1) % 8], 1)))
        out.add(((before, exit_node, 1), (exit_node, exit_end, 0)))
    return out


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_continuous_node_graph_successors_are_joined_and_nothing_else(env_id, graphs):
    graph = graphs[env_id]
    for lane in graph.lane_indices:
        end, heading = graph.end_point(lane), graph.lanes[lane].heading_at(graph.lengths[lane])
        for b, lanes in graph.network.graph.get(lane[1], {}).items():
            for i, nxt in enumerate(lanes):
                cand = (lane[1], b, i)
                touching = np.linalg.norm(graph.start_point(cand) - end) < 1e-6
                if touching and abs(_wrap(nxt.heading_at(0.0) - heading)) < np.radians(1.0):
                    assert cand in graph.successors(lane), (lane, cand)
    gapped = set()
    for lane in graph.lane_indices:
        for nxt in graph.successors(lane):
            gap = np.linalg.norm(graph.start_point(nxt) - graph.end_point(lane))
            if gap >= 1e-6:
                assert gap == pytest.approx(5.597, abs=1e-3)
                assert graph.joint_gaps[(lane, nxt)] == pytest.approx(gap)
                gapped.add((lane, nxt))
            else:
                assert graph.joint_gaps[(lane, nxt)] == 0.0
    assert gapped == _expected_gap_joints(env_id)


def test_roundabout_and_merge_joints(graphs):
    rb = graphs["roundabout-v0"]
    for _, entry, join, *_ in ARMS.values():
        ring_next = RING[(RING.index(join) + 1) % 8]
        assert rb.successors((entry, join, 0)) == [(join, ring_next, 1)]  # the outer ring lane only
    for k, node in enumerate(RING):  # the ring lanes continue lane by lane, never sideways
        for i in (0, 1):
            succ = rb.successors((node, RING[(k + 1) % 8], i))
            assert (RING[(k + 1) % 8], RING[(k + 2) % 8], i) in succ
            assert (RING[(k + 1) % 8], RING[(k + 2) % 8], 1 - i) not in succ
    assert rb.cyclic_lanes == {(RING[k], RING[(k + 1) % 8], i) for k in range(8) for i in (0, 1)}
    merge = graphs["merge-v0"]
    assert merge.successors(("j", "k", 0)) == [("k", "b", 0)]
    assert merge.successors(("k", "b", 0)) == [("b", "c", 2)]
    assert merge.successors(("b", "c", 2)) == []  # the acceleration lane ends: change lanes
    assert merge.cyclic_lanes == frozenset()


def test_merge_adjacent_lanes_across_roads(graphs):
    merge = graphs["merge-v0"]
    adjacent = {a.lane: a for a in merge.adjacent_lanes(("k", "b", 0))}
    assert set(adjacent) == {("a", "b", 1)}
    a = adjacent[("a", "b", 1)]
    lane = merge.lanes[("k", "b", 0)]
    # where the merging lane is within one lane width (plus the tolerance) of the main lane
    assert a.side == -1 and a.s_end == pytest.approx(lane.length)
    assert 60.0 < a.s_start < 70.0 and a.other_s_end == pytest.approx(230.0)
    for s in np.linspace(a.s_start, a.s_end, 7):
        offset = lane_positions(lane, np.array([s]))[0][1] - 4.0
        assert 4.0 - 1e-9 <= offset <= 4.5 + 1e-9
    acceleration = {x.lane: x for x in merge.adjacent_lanes(("b", "c", 2))}
    assert set(acceleration) == {("b", "c", 1)}
    assert acceleration[("b", "c", 1)].s_start == 0.0 and acceleration[("b", "c", 1)].s_end == pytest.approx(80.0)
    assert {x.lane for x in merge.adjacent_lanes(("b", "c", 1))} == {("b", "c", 0), ("b", "c", 2)}
    assert merge.adjacent_lanes(("j", "k", 0)) == ()


# --- reachability ------------------------------------------------------------------------------------------
def _expected_reach(env_id: str, graph: LaneGraph) -> dict:
    if env_id == "intersection-v0":
        return {(f"o{k}", f"ir{k}", 0): {(f"il{m}", f"o{m}", 0) for m in range(4) if m != k} for k in range(4)}
    if env_id == "roundabout-v0":  # every entry reaches every exit, its own included (a U-turn)
        exits = {(arm[4], arm[5], 0) for arm in ARMS.values()}
        return {(arm[0], arm[1], 0): exits for arm in ARMS.values()}
    if env_id == "merge-v0":
        return {("a", "b", 0): {("c", "d", 0)}, ("a", "b", 1): {("c", "d", 1)}, ("j", "k", 0): {("b", "c", 2)}}
    if env_id == "highway-v0":
        return {("0", "1", i): {("0", "1", i)} for i in range(4)}
    if env_id == "exit-v0":
        return {**{("0", "1", i): {("2", "3", i)} for i in range(6)}, ("1", "2", 6): {("2", "exit", 0)}}
    return {("a", "b", i): {("c", "d", i)} for i in (0, 1)}  # u-turn-v0


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_entrances_reach_the_exits_the_geometry_allows(env_id, graphs):
    graph = graphs[env_id]
    entrances = [lane for lane in graph.lane_indices if not graph.predecessors(lane)]
    exits = {lane for lane in graph.lane_indices if not graph.successors(lane)}
    reach = {}
    for entrance in entrances:
        seen, stack = {entrance}, [entrance]
        while stack:
            for nxt in graph.successors(stack.pop()):
                if nxt not in seen:
                    seen.add(nxt)
                    stack.append(nxt)
        reach[entrance] = seen & exits
    assert reach == _expected_reach(env_id, graph)
    for entrance, targets in reach.items():
        for goal in targets:
            route = graph.shortest_route(entrance, goal)
            assert route is not None and route.lanes[0] == entrance and route.lanes[-1] == goal


# --- A* ------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("env_id", ENV_IDS)
def test_astar_equals_dijkstra_over_the_lane_graph(env_id, graphs):
    graph = graphs[env_id]
    lanes = graph.lane_indices
    index = {lane: k for k, lane in enumerate(lanes)}
    rows, cols, weights = [], [], []
    for a in lanes:
        for b in graph.successors(a):
            rows.append(index[a])
            cols.append(index[b])
            weights.append(graph.lengths[a] + graph.joint_gaps[(a, b)])
    dist = dijkstra(csr_matrix((weights, (rows, cols)), shape=(len(lanes), len(lanes))))  # start to start
    rng = np.random.default_rng(0)
    reachable = 0
    for _ in range(300):
        start, goal = lanes[rng.integers(len(lanes))], lanes[rng.integers(len(lanes))]
        s_start = float(rng.uniform(0.0, graph.lengths[start]))
        s_goal = float(rng.uniform(0.0, graph.lengths[goal]))
        expected = s_goal - s_start if start == goal and s_goal >= s_start else np.inf
        for nxt in graph.successors(start):
            expected = min(expected, graph.lengths[start] - s_start + graph.joint_gaps[(start, nxt)]
                           + dist[index[nxt], index[goal]] + s_goal)
        route = graph.shortest_route(start, goal, s_start, s_goal)
        if np.isinf(expected):
            assert route is None
            continue
        reachable += 1
        assert route.length == pytest.approx(expected, abs=1e-9)
        for a, b in zip(route.lanes[:-1], route.lanes[1:], strict=False):
            assert b in graph.successors(a)
        if len(route.lanes) > 1:
            inner = sum(graph.lengths[x] for x in route.lanes[1:-1])
            gaps = sum(graph.joint_gaps[(a, b)] for a, b in zip(route.lanes[:-1], route.lanes[1:], strict=False))
            assert graph.lengths[start] - s_start + inner + gaps + s_goal == pytest.approx(route.length)
    assert reachable >= 20


# --- conflicts -------------------------------------------------------------------------------------------
def _frozen_junction_rule(graph: LaneGraph, spacing: float = 0.5):
    """The intersection rule as it was before converging lanes: movements only, pairs not starting at
    one point whose centre lines come within 3 m."""
    lanes = {idx for idx in graph.lane_indices if len(graph.network.graph[idx[0]]) > 1}
    samples = {}
    for idx in lanes:
        lane = graph.lanes[idx]
        s = np.linspace(0.0, lane.length, max(2, int(np.ceil(lane.length / spacing)) + 1))
        samples[idx] = lane_positions(lane, s)
    out = {idx: set() for idx in lanes}
    ordered = sorted(lanes)
    for n, a in enumerate(ordered):
        for b in ordered[n + 1:]:
            if np.linalg.norm(samples[a][0] - samples[b][0]) < 0.5:
                continue
            d = np.linalg.norm(samples[a][:, None, :] - samples[b][None, :, :], axis=-1).min()
            if d < 3.0:
                out[a].add(b)
                out[b].add(a)
    return lanes, out


def test_intersection_conflicts_are_unchanged(scenario, graphs, managers):
    for graph in (scenario.graph, graphs["intersection-v0"]):
        lanes, conflicts = _frozen_junction_rule(graph)
        assert junction_lanes(graph) == lanes
        assert lane_conflicts(graph, lanes) == conflicts
        manager = JunctionManager(graph) if graph is scenario.graph else managers["intersection-v0"]
        assert manager.lanes == lanes and manager.yields == {} and manager.mutual == conflicts
    assert sum(len(v) for v in lane_conflicts(scenario.graph).values()) > 0


def test_roundabout_entries_yield_to_the_ring(graphs, managers):
    graph, manager = graphs["roundabout-v0"], managers["roundabout-v0"]
    conflicts = lane_conflicts(graph)
    yields = yield_relations(graph, conflicts)
    for _, entry, join, *_ in ARMS.values():
        lane = (entry, join, 0)
        ring = (RING[RING.index(join) - 1], join, 1)  # the outer ring lane the entry joins after
        assert graph.successors(lane)[0] in graph.successors(ring)  # they join into one lane
        assert ring in conflicts[lane] and lane in conflicts[ring]
        assert yields[lane] == {ring} and ring not in yields
        assert ring in graph.cyclic_lanes and lane not in graph.cyclic_lanes
        assert lane in manager.lanes
    assert yields == manager.yields


def test_merging_lane_conflicts_with_the_main_lane(graphs, managers):
    graph, manager = graphs["merge-v0"], managers["merge-v0"]
    merging, main = ("k", "b", 0), ("a", "b", 1)
    assert junction_lanes(graph) == {merging, main}
    conflicts = lane_conflicts(graph)
    assert conflicts == {merging: {main}, main: {merging}}
    assert yield_relations(graph, conflicts) == {merging: {main}}  # the merging lane gives way
    # ... by the lane change off the acceleration lane it leads to: no reservation, nobody stops
    assert manager.yields == {} and manager.lanes == set()


def _vehicle(vid, lane, s, speed, route, role="bv"):
    return SimpleNamespace(vehicle_id=vid, lane_index=lane, s=s, speed=speed, route=route, role=role,
                           crashed=False, stop_distance=None)


def test_entering_traffic_waits_for_ring_traffic_and_not_the_reverse(graphs):
    graph = graphs["roundabout-v0"]
    manager = JunctionManager(graph)
    approach, entry, joined = ("ser", "ses", 0), ("ses", "se", 0), ("se", "ex", 1)
    ring = ("sx", "se", 1)
    entering = _vehicle(1, approach, graph.lengths[approach] - 5.0, 8.0, [approach, entry, joined])
    circling = _vehicle(2, ("we", "sx", 1), graph.lengths[("we", "sx", 1)] - 10.0, 8.0,
                        [("we", "sx", 1), ring, joined])
    manager.update([entering, circling], 0, set())
    assert entering.stop_distance is not None and 1 not in manager.holders  # ring traffic 30 m away
    assert circling.stop_distance is None and manager.holders.get(2) == ring  # not held up by the waiting one
    far = _vehicle(3, ("ne", "wx", 1), 0.0, 8.0, [("ne", "wx", 1), ("wx", "we", 1), ("we", "sx", 1)])
    manager.reset()
    manager.update([entering, far], 1, set())
    assert manager.holders.get(1) == entry and entering.stop_distance is None  # a gap: it enters
    manager.update([entering, circling], 2, set())  # ring traffic arriving now lets it finish
    assert circling.stop_distance is not None and 2 not in manager.holders
    manager.reset()
    gone = _vehicle(1, joined, 3.0, 8.0, [joined])
    manager.update([gone, circling], 3, set())
    assert circling.stop_distance is None and manager.holders.get(2) == ring


# --- sine and poly lanes ---------------------------------------------------------------------------------
def _curved_lanes(networks):
    rb = networks["roundabout-v0"]
    lanes = [rb.get_lane(("ses", "se", 0)), rb.get_lane(("ex", "exs", 0)), networks["merge-v0"].get_lane(("k", "b", 0))]
    poly = networks["poly"]
    return lanes + [poly.get_lane(idx) for idx in (("p0", "p1", 0), ("q0", "q1", 0), ("r0", "r1", 0), ("s0", "s1", 0))]


def test_vectorised_geometry_equals_highway_env(networks):
    rng = np.random.default_rng(0)
    rb = networks["roundabout-v0"]
    for lane in [rb.get_lane(("ser", "ses", 0)), rb.get_lane(("se", "ex", 1)), *_curved_lanes(networks)]:
        s = rng.uniform(-3.0, lane.length + 3.0, 400)
        r = rng.uniform(-5.0, 5.0, 400)
        reference = np.array([lane.position(a, b) for a, b in zip(s, r, strict=True)])
        np.testing.assert_allclose(lane_positions(lane, s, r), reference, atol=1e-9)
        np.testing.assert_allclose(lane_headings(lane, s), [lane.heading_at(a) for a in s], atol=1e-12)
        xy = reference + rng.normal(0.0, 3.0, reference.shape)
        s_local, r_local = lane_local_coordinates(lane, xy)
        expected = np.array([lane.local_coordinates(p) for p in xy])
        np.testing.assert_allclose(s_local, expected[:, 0], atol=1e-9)
        np.testing.assert_allclose(r_local, expected[:, 1], atol=1e-9)
        # the margin's sign is highway-env's on_lane wherever 0 <= s <= length (on_lane also accepts
        # a vehicle length beyond both ends)
        inside = (expected[:, 0] >= 0.0) & (expected[:, 0] <= lane.length)
        on_lane = np.array([lane.on_lane(p) for p in xy])
        np.testing.assert_array_equal((lane_margin(lane, xy) >= 0.0)[inside], on_lane[inside])
        assert 0.1 < on_lane[inside].mean() < 0.9


def _assert_equidistant(path: LanePath, d0: float, spacing: float) -> None:
    pts, d = path.sample_equidistant(d0, 2000, spacing)
    assert len(d) > 5 and np.all(np.diff(d) > 0.0)
    np.testing.assert_allclose(np.linalg.norm(np.diff(pts, axis=0), axis=1), spacing, atol=1e-6)
    np.testing.assert_array_equal(pts, path.positions(d))
    end = path.positions(np.array([path.length]))[0]
    assert np.linalg.norm(end - pts[-1]) < spacing + 1e-9  # the path is used to its end


@pytest.mark.parametrize("spacing", [0.5, 1.0, 2.5])
def test_equidistant_sampling_on_sine_lanes_and_across_gaps(networks, graphs, spacing):
    rb = graphs["roundabout-v0"]
    u_turn = rb.shortest_route(("ser", "ses", 0), ("sxs", "sxr", 0), 100.0, 10.0)  # entry, ring, own exit
    path = rb.path(u_turn.lanes)
    assert path.length > sum(rb.lengths[x] for x in u_turn.lanes)  # the two 5.6 m gaps are bridged
    _assert_equidistant(path, 95.0, spacing)
    merge = graphs["merge-v0"]
    _assert_equidistant(merge.path([("j", "k", 0), ("k", "b", 0), ("b", "c", 2)]), 140.0, spacing)
    poly = graphs["poly"]
    for lane in poly.lane_indices:
        _assert_equidistant(poly.path([lane]), 0.3, spacing)
    for lane in _curved_lanes(networks):
        for s in (0.0, 0.37 * lane.length):
            step = chord_step(lane, spacing, s)
            p = lane_positions(lane, np.array([s, s + step]))
            assert np.linalg.norm(p[1] - p[0]) == pytest.approx(spacing, abs=1e-9)


def test_headings_are_continuous_across_gap_joints(graphs):
    rb = graphs["roundabout-v0"]
    path = rb.path([("ses", "se", 0), ("se", "ex", 1), ("ex", "exs", 0)])
    d = np.linspace(0.0, path.length, 4000)
    jumps = np.abs(_wrap(np.diff(path.headings(d))))
    assert jumps.max() < 0.05  # no kink where a connector bridges a joint
    assert np.linalg.norm(np.diff(path.positions(d), axis=0), axis=1).max() < 2 * path.length / 4000


# --- drivable area ---------------------------------------------------------------------------------------
def _on_some_lane(lanes, pts) -> np.ndarray:
    """The definition, point by point with highway-env's own lane coordinates."""
    out = np.zeros(len(pts), dtype=bool)
    for k, p in enumerate(pts):
        for lane in lanes:
            s, r = lane.local_coordinates(p)
            if 0.0 <= s <= lane.length and abs(r) <= lane.width_at(s) / 2.0:
                out[k] = True
                break
    return out


@pytest.mark.parametrize("name", [*ENV_IDS, "poly"])
def test_drivable_area_equals_the_exact_test(name, graphs):
    graph = graphs[name]
    area = DrivableArea.build(graph)
    assert area.lane_kind is not None  # every lane compiled
    lanes = [graph.lanes[i] for i in graph.lane_indices]
    rng = np.random.default_rng(1)
    near = []
    for _ in range(3000):
        lane = lanes[rng.integers(len(lanes))]
        near.append(lane.position(rng.uniform(-2.0, lane.length + 2.0), rng.uniform(-6.0, 6.0)))
    near = np.array(near)
    reference = _on_some_lane(lanes, near)
    assert 0.2 < reference.mean() < 0.95
    np.testing.assert_array_equal(area.exact(near), reference)
    np.testing.assert_array_equal(area.is_drivable(near), reference)
    # the boxed early-exit test (exact) is the max-margin test of every lane
    everywhere = np.concatenate([near, area.origin + rng.uniform(0.0, 1.0, (20_000, 2))
                                 * np.array(area.grid.shape[::-1]) * area.cell])
    margins = lane_margins(everywhere, area.lane_kind, area.lane_params, area.lane_poses, area.lane_widths)
    np.testing.assert_array_equal(area.exact(everywhere), margins >= 0.0)
    uniform = area.origin + rng.uniform(0.0, 1.0, (200_000, 2)) * np.array(area.grid.shape[::-1]) * area.cell
    np.testing.assert_array_equal(area.is_drivable(uniform), area.exact(uniform))
    # exact where it matters: cells whose centre is close to an edge defer to the lane geometry
    known = area.grid[np.floor((uniform[:, 1] - area.origin[1]) / area.cell).astype(int),
                      np.floor((uniform[:, 0] - area.origin[0]) / area.cell).astype(int)] != 2
    assert known.mean() > 0.8

