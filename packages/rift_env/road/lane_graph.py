"""The lane graph of a highway-env road network, and A* on it.

highway-env's ``RoadNetwork.shortest_path`` is a breadth-first search over nodes (hop count), and the
node graph of its intersection is cyclic (an exit node is also an entry node). Here the vertices are
*lanes* and the edges *joints*: lane ``b`` succeeds lane ``a`` when ``b`` starts at ``a``'s end node
and physically continues it (:func:`is_joint`), or when an explicit joint says so.

**Joint rule.** With ``g`` the vector from ``a``'s end to ``b``'s start and ``turn`` the heading change
between them, ``b`` continues ``a`` when ``|g| <= joint_tolerance``, ``turn <= heading_tolerance`` and

* the lanes touch (``|g| <= 1e-6`` m), or
* ``g`` runs along both lanes (lateral components ``<= LATERAL_TOLERANCE``: a short gap or overlap), or
* ``g`` points forward from ``a`` and into ``b`` and its direction lies between the two headings
  (within ``SWEEP_MARGIN``): a gap that turns with the lanes, as a connecting arc would;

and, among the parallel lanes of ``b``'s road, ``b`` is the nearest to ``a``'s end, and among those of
``a``'s road, ``a`` is the nearest to ``b``'s start (so one lane is not joined to its neighbours too).

Gaps measured in highway-env 1.12's networks (``env.reset(seed=0)``), which set the defaults
(``joint_tolerance = 6 m``, ``heading_tolerance = 70 deg``):

* ``intersection-v0``, ``merge-v0``, ``exit-v0``, ``u-turn-v0``: every continuation touches (0 m, 0 deg);
  ``highway-v0`` has one road and no joints;
* ``roundabout-v0``: entries end 5.60 m before the outer ring lane's start and exits start 5.60 m after
  its end, turning 46.6 deg, the gap 15.7 / 30.9 deg off the two headings (an arc); the inner ring lane
  is 7.71 m away (not the nearest);
* ``roundabout-generic-v0``: entries and exits touch the outer ring with a 66.0 deg kink;
* ``racetrack-v0``: consecutive lanes overlap by up to 2.62 m, 0.22 m laterally, turning up to 5 deg.

The nearest lanes that must *not* be joined: parallel neighbours one lane width (4-5 m) to the side
(``g`` perpendicular to both lanes), intersection-v0's U-turns (4 m, 180 deg), lane-keeping-v0's loop
(135 m).

Lanes of the same road (same ``from``/``to`` nodes) are *side lanes* of each other; lanes of any road
running alongside within a lane width are *adjacent* (:meth:`LaneGraph.adjacent_lanes`).

Costs are lane lengths plus the straight gap of each joint (0 where lanes touch); distances are
measured from a longitudinal position on a lane to a longitudinal position on another.
"""

from __future__ import annotations

import heapq
import itertools
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cache, lru_cache

import numpy as np
from highway_env.road.lane import AbstractLane
from highway_env.road.road import LaneIndex, RoadNetwork

from rift_env.road.geometry import (
    CONTACT_TOLERANCE,
    LanePath,
    lane_half_widths,
    lane_headings,
    lane_local_coordinates,
    lane_positions,
)
from rift_env.sim.geometry import wrap_angle

JOINT_TOLERANCE = 6.0  # [m] max gap between a lane's end and its successor's start
HEADING_TOLERANCE = np.radians(70.0)  # [rad] max heading change at a joint
LATERAL_TOLERANCE = 0.5  # [m] max lateral offset of a gap (or overlap) running along both lanes
SWEEP_MARGIN = np.radians(10.0)  # [rad] slack of "the gap's direction lies between the headings"
ADJACENT_STEP = 0.5  # [m] sampling step of adjacent-lane intervals (their end points are this accurate)
ADJACENT_HEADING = np.radians(15.0)  # [rad] max heading difference of adjacent lanes
ADJACENT_TOLERANCE = 0.5  # [m] centre lines at most (half widths summed + this) apart are adjacent ...
ADJACENT_MIN_LENGTH = 1.0  # [m] ... over at least this length
PATH_CACHE_SIZE = 4096  # lane sequences whose LanePath a graph keeps


def _wrap(angle: float) -> float:
    return float(wrap_angle(angle))


def is_joint(end: np.ndarray, end_heading: float, start: np.ndarray, start_heading: float,
             joint_tolerance: float = JOINT_TOLERANCE, heading_tolerance: float = HEADING_TOLERANCE) -> bool:
    """Whether a lane starting at ``start`` (heading ``start_heading`` [rad]) physically continues a
    lane ending at ``end`` (``(2,)`` [m], heading ``end_heading``): the geometric part of the joint rule
    (see the module docstring; the nearest-lane part is applied by :class:`LaneGraph`)."""
    g = np.asarray(start, dtype=np.float64) - np.asarray(end, dtype=np.float64)
    gap = float(np.hypot(g[0], g[1]))
    turn = abs(_wrap(start_heading - end_heading))
    if gap > joint_tolerance or turn > heading_tolerance:
        return False
    if gap <= CONTACT_TOLERANCE:
        return True
    ta = np.array([np.cos(end_heading), np.sin(end_heading)])
    tb = np.array([np.cos(start_heading), np.sin(start_heading)])
    lateral_a = abs(-g[0] * ta[1] + g[1] * ta[0])
    lateral_b = abs(-g[0] * tb[1] + g[1] * tb[0])
    if lateral_a <= LATERAL_TOLERANCE and lateral_b <= LATERAL_TOLERANCE:
        return True
    if g @ ta <= 0.0 or g @ tb <= 0.0:
        return False
    direction = float(np.arctan2(g[1], g[0]))
    return abs(_wrap(direction - end_heading)) + abs(_wrap(direction - start_heading)) <= turn + SWEEP_MARGIN


@dataclass(frozen=True)
class LaneRoute:
    """A sequence of consecutive lanes and its length from a start to an end position.

    Attributes:
        lanes: lane indices, first = start lane, last = goal lane.
        length: distance along the lanes (and joint gaps) from ``(lanes[0], s_start)`` to
            ``(lanes[-1], s_goal)`` [m].
    """

    lanes: tuple[LaneIndex, ...]
    length: float


@dataclass(frozen=True)
class Adjacency:
    """A lane running alongside another one (same direction, within a lane width).

    Attributes:
        lane: the adjacent lane.
        side: +1 when it lies on the positive-lateral side (``lane.position(s, r > 0)``), -1 otherwise.
        s_start, s_end: where it is adjacent, on the queried lane [m] (to within ``ADJACENT_STEP``).
        other_s_start, other_s_end: the same stretch on the adjacent lane [m].
        offset: mean distance between the two centre lines over the stretch [m].
    """

    lane: LaneIndex
    side: int
    s_start: float
    s_end: float
    other_s_start: float
    other_s_end: float
    offset: float


class LaneGraph:
    """Lane-level directed graph of a :class:`RoadNetwork` with A* search.

    Args:
        network: the road network.
        joint_tolerance: max gap between a lane's end and a successor's start [m].
        heading_tolerance: max heading change at a joint [rad].
        joints: explicit successors ``{lane: [successors]}``; for the lanes listed they replace the
            geometric ones (any lanes, even not starting at the end node; ``[]`` removes them all).
    """

    def __init__(self, network: RoadNetwork, joint_tolerance: float = JOINT_TOLERANCE,
                 heading_tolerance: float = HEADING_TOLERANCE,
                 joints: dict[LaneIndex, list[LaneIndex]] | None = None) -> None:
        self.network = network
        self.joint_tolerance = float(joint_tolerance)
        self.heading_tolerance = float(heading_tolerance)
        self.lane_indices: list[LaneIndex] = [
            (a, b, i) for a, to in network.graph.items() for b, lanes in to.items() for i in range(len(lanes))
        ]
        self.lanes: dict[LaneIndex, AbstractLane] = {idx: network.get_lane(idx) for idx in self.lane_indices}
        self.lengths = {idx: float(lane.length) for idx, lane in self.lanes.items()}
        self.lane_numbers: dict[LaneIndex, int] = {idx: n for n, idx in enumerate(self.lane_indices)}
        """The number of each lane: its position in ``lane_indices``."""
        self.length_array = np.array([self.lengths[idx] for idx in self.lane_indices], dtype=np.float64)
        """``lengths`` by lane number [m]."""
        self._start = {idx: lane_positions(lane, np.array([0.0]))[0] for idx, lane in self.lanes.items()}
        self._end = {idx: lane_positions(lane, np.array([lane.length]))[0] for idx, lane in self.lanes.items()}
        self._start_heading = {idx: float(lane_headings(lane, np.array([0.0]))[0]) for idx, lane in self.lanes.items()}
        self._end_heading = {idx: float(lane_headings(lane, np.array([lane.length]))[0])
                             for idx, lane in self.lanes.items()}
        self._successors = self._geometric_successors()
        for lane, succ in (joints or {}).items():
            for idx in (lane, *succ):
                if idx not in self.lanes:
                    raise KeyError(f"joint lane {idx!r} is not in the network")
            self._successors[lane] = list(succ)
        self._predecessors: dict[LaneIndex, list[LaneIndex]] = {idx: [] for idx in self.lane_indices}
        self.joint_gaps: dict[tuple[LaneIndex, LaneIndex], float] = {}
        """Straight gap of every joint [m] (0 where the lanes touch)."""
        for idx, succ in self._successors.items():
            for nxt in succ:
                self._predecessors[nxt].append(idx)
                gap = float(np.linalg.norm(self._start[nxt] - self._end[idx]))
                self.joint_gaps[(idx, nxt)] = gap if gap > CONTACT_TOLERANCE else 0.0
        # Euclidean distances over (length + gap) sums: 1 unless a lane is shorter than its chord
        # (a sine lane's length is its base line's), which keeps the A* heuristic admissible.
        ratios = [self.lengths[i] / max(float(np.linalg.norm(self._end[i] - self._start[i])), 1e-12)
                  for i in self.lane_indices]
        self._heuristic_scale = float(min([1.0, *ratios]))
        self._adjacent: dict[LaneIndex, tuple[Adjacency, ...]] = {}
        self._boxes: dict[LaneIndex, tuple[np.ndarray, np.ndarray, float]] = {}
        self._cyclic: frozenset[LaneIndex] | None = None
        # _between's cost by lane numbers, filled as pairs are asked for (nan: not yet; inf: unreachable)
        self._between_cost = np.full((len(self.lane_indices),) * 2, np.nan)

    def _geometric_successors(self) -> dict[LaneIndex, list[LaneIndex]]:
        """Successors by the joint rule (module docstring), nearest lanes only on both sides."""
        candidates: dict[LaneIndex, list[tuple[float, LaneIndex]]] = {}
        for idx in self.lane_indices:
            out = []
            for b, lanes in self.network.graph.get(idx[1], {}).items():
                for i in range(len(lanes)):
                    cand = (idx[1], b, i)
                    if is_joint(self._end[idx], self._end_heading[idx], self._start[cand], self._start_heading[cand],
                                self.joint_tolerance, self.heading_tolerance):
                        out.append((float(np.linalg.norm(self._start[cand] - self._end[idx])), cand))
            candidates[idx] = out

        def nearest(pairs: list[tuple[float, LaneIndex]]) -> list[tuple[float, LaneIndex]]:
            best: dict[tuple[str, str], float] = {}
            for gap, lane in pairs:
                best[lane[:2]] = min(best.get(lane[:2], np.inf), gap)
            return [(gap, lane) for gap, lane in pairs if gap <= best[lane[:2]] + CONTACT_TOLERANCE]

        forward = {idx: nearest(pairs) for idx, pairs in candidates.items()}
        backward: dict[LaneIndex, list[tuple[float, LaneIndex]]] = {idx: [] for idx in self.lane_indices}
        for idx, pairs in forward.items():
            for gap, nxt in pairs:
                backward[nxt].append((gap, idx))
        kept = {(prev, nxt) for nxt, pairs in backward.items() for _, prev in nearest(pairs)}
        return {idx: [nxt for _, nxt in forward[idx] if (idx, nxt) in kept] for idx in self.lane_indices}

    # --- topology ----------------------------------------------------------------------------------
    def successors(self, lane: LaneIndex) -> list[LaneIndex]:
        """Lanes that physically continue ``lane``."""
        return self._successors[lane]

    def predecessors(self, lane: LaneIndex) -> list[LaneIndex]:
        """Lanes that ``lane`` physically continues."""
        return self._predecessors[lane]

    def side_lanes(self, lane: LaneIndex) -> list[LaneIndex]:
        """Adjacent lanes of the same road (same direction), ordered by lane id."""
        a, b, i = lane
        count = len(self.network.graph[a][b])
        return [(a, b, j) for j in (i - 1, i + 1) if 0 <= j < count]

    def adjacent_lanes(self, lane: LaneIndex) -> tuple[Adjacency, ...]:
        """Lanes of any road running alongside ``lane`` in the same direction, with the stretch.

        A point of ``lane``'s centre line (sampled every ``ADJACENT_STEP``) is alongside another lane
        when it projects inside that lane, the headings differ by at most ``ADJACENT_HEADING`` and its
        lateral offset from the other centre line is between half and all of the two half widths summed
        (plus ``ADJACENT_TOLERANCE``); stretches of at least ``ADJACENT_MIN_LENGTH`` are returned, in
        order of the other lane then ``s_start``. On highway-env's merge-v0 the merging lane
        ``("k", "b", 0)`` is adjacent to ``("a", "b", 1)`` over its last metres, and the acceleration
        lane ``("b", "c", 2)`` to ``("b", "c", 1)`` all along. Computed once per lane (build time
        ``O(lanes)``), then a dictionary look-up.
        """
        if lane not in self._adjacent:
            self._adjacent[lane] = self._compute_adjacent(lane)
        return self._adjacent[lane]

    def _compute_adjacent(self, lane: LaneIndex) -> tuple[Adjacency, ...]:
        this = self.lanes[lane]
        s = np.linspace(0.0, this.length, max(2, int(np.ceil(this.length / ADJACENT_STEP)) + 1))
        pts = lane_positions(this, s)
        headings = lane_headings(this, s)
        half = lane_half_widths(this, s)
        box_lo, box_hi = pts.min(axis=0), pts.max(axis=0)
        out: list[Adjacency] = []
        for other in self.lane_indices:
            if other == lane:
                continue
            o = self.lanes[other]
            o_lo, o_hi, o_half = self._bounds(other)
            reach = float(half.max()) + o_half + ADJACENT_TOLERANCE
            if np.any(o_lo > box_hi + reach) or np.any(o_hi < box_lo - reach):
                continue
            so, ro = lane_local_coordinates(o, pts)
            inside = (so >= -CONTACT_TOLERANCE) & (so <= o.length + CONTACT_TOLERANCE)
            turn = np.abs(wrap_angle(headings - lane_headings(o, np.clip(so, 0.0, o.length))))
            both = half + lane_half_widths(o, so)
            ok = inside & (turn <= ADJACENT_HEADING) & (np.abs(ro) >= 0.5 * both) & (np.abs(ro) <= both + ADJACENT_TOLERANCE)
            side = -np.sign(ro).astype(np.int64)
            k = 0
            while k < s.size:
                if not ok[k]:
                    k += 1
                    continue
                first = k
                while k + 1 < s.size and ok[k + 1] and side[k + 1] == side[first]:
                    k += 1
                if s[k] - s[first] >= ADJACENT_MIN_LENGTH:
                    out.append(Adjacency(other, int(side[first]), float(s[first]), float(s[k]), float(so[first]),
                                         float(so[k]), float(np.mean(np.abs(ro[first:k + 1])))))
                k += 1
        return tuple(out)

    def _bounds(self, lane: LaneIndex) -> tuple[np.ndarray, np.ndarray, float]:
        """Bounding box ``(lo (2,), hi (2,))`` of a lane's centre line (sampled every metre, grown by
        0.5 m for the sagitta between samples) [m] and its largest half width [m]."""
        if lane not in self._boxes:
            this = self.lanes[lane]
            s = np.linspace(0.0, this.length, max(2, int(np.ceil(this.length)) + 1))
            pts = lane_positions(this, s)
            self._boxes[lane] = (pts.min(axis=0) - 0.5, pts.max(axis=0) + 0.5, float(lane_half_widths(this, s).max()))
        return self._boxes[lane]

    @property
    def cyclic_lanes(self) -> frozenset[LaneIndex]:
        """Lanes on a directed cycle of the lane graph (a roundabout's ring, a racetrack's loop)."""
        if self._cyclic is None:
            self._cyclic = frozenset(_cyclic_vertices(self.lane_indices, self._successors))
        return self._cyclic

    def start_point(self, lane: LaneIndex) -> np.ndarray:
        """``(2,)`` first centre-line point of ``lane`` [m]."""
        return self._start[lane]

    def end_point(self, lane: LaneIndex) -> np.ndarray:
        """``(2,)`` last centre-line point of ``lane`` [m]."""
        return self._end[lane]

    def path(self, lanes: tuple[LaneIndex, ...] | list[LaneIndex]) -> LanePath:
        """The lanes as one :class:`LanePath` curve (joint gaps bridged by connectors); built once per
        lane sequence (the most recent ``PATH_CACHE_SIZE`` are kept; treat the path as read-only)."""
        return self._path(tuple(lanes))

    @lru_cache(maxsize=PATH_CACHE_SIZE)  # noqa: B019 - the graph is immutable and lives as long as its cache
    def _path(self, lanes: tuple[LaneIndex, ...]) -> LanePath:
        return LanePath([self.lanes[idx] for idx in lanes])

    # --- search ------------------------------------------------------------------------------------
    def shortest_route(self, start: LaneIndex, goal: LaneIndex, s_start: float = 0.0,
                       s_goal: float = 0.0) -> LaneRoute | None:
        """A* from ``(start, s_start)`` to ``(goal, s_goal)`` along lanes.

        The cost of a route is the remaining length of the start lane, plus the lengths of the lanes in
        between and the gaps of the joints, plus ``s_goal``; on the same lane ahead it is
        ``s_goal - s_start``. The heuristic is the Euclidean distance from the start of a lane to the
        goal point (scaled down where a lane is shorter than its chord: admissible).

        Returns:
            The shortest :class:`LaneRoute`, or None when the goal cannot be reached.
        """
        if start == goal and s_goal >= s_start:
            return LaneRoute((start,), float(s_goal - s_start))
        between = self._between(start, goal)
        if between is None:
            return None
        cost, lanes = between
        return LaneRoute(lanes, self.lengths[start] - s_start + cost + s_goal)

    def route_lengths(self, start: LaneIndex, s_start: float, goals: Sequence[LaneIndex],
                      s_goals: np.ndarray) -> np.ndarray:
        """``shortest_route(start, goals[n], s_start, s_goals[n]).length`` for every goal at once,
        ``inf`` where a goal cannot be reached: ``(N,)`` [m], the same floats as the one-at-a-time calls."""
        s_goals = np.asarray(s_goals, dtype=np.float64).reshape(-1)
        numbers = np.array([self.lane_numbers[goal] for goal in goals], dtype=np.int64)
        return self.numbered_route_lengths(np.full(numbers.size, self.lane_numbers[start]),
                                           np.full(numbers.size, float(s_start)), numbers, s_goals)

    def numbered_route_lengths(self, starts: np.ndarray, s_starts: np.ndarray, goals: np.ndarray,
                               s_goals: np.ndarray) -> np.ndarray:
        """Element by element, ``shortest_route(lane_indices[starts[n]], lane_indices[goals[n]], s_starts[n],
        s_goals[n]).length`` of lane numbers ``starts``, ``goals`` ``(N,)``, ``inf`` where unreachable:
        ``(N,)`` [m], the same floats as the one-at-a-time calls (each pair's A* runs once per graph)."""
        starts, goals = np.asarray(starts, dtype=np.int64), np.asarray(goals, dtype=np.int64)
        s_starts, s_goals = np.asarray(s_starts, dtype=np.float64), np.asarray(s_goals, dtype=np.float64)
        costs = self._between_cost[starts, goals]
        for n in np.flatnonzero(np.isnan(costs)):
            a, b = int(starts[n]), int(goals[n])
            if np.isnan(self._between_cost[a, b]):
                between = self._between(self.lane_indices[a], self.lane_indices[b])
                self._between_cost[a, b] = between[0] if between is not None else np.inf
            costs[n] = self._between_cost[a, b]
        out = self.length_array[starts] - s_starts + costs + s_goals
        ahead = (starts == goals) & (s_goals >= s_starts)
        out[ahead] = s_goals[ahead] - s_starts[ahead]
        return out

    def distance(self, start: LaneIndex, s_start: float, goal: LaneIndex, s_goal: float,
                 allow_side_start: bool = True) -> float:
        """Shortest distance along lanes [m], ``inf`` when unreachable.

        With ``allow_side_start`` the vehicle may start from a side lane of ``start`` at the same
        longitudinal position (a lane change at the start costs nothing).
        """
        starts = [start] + (self.side_lanes(start) if allow_side_start else [])
        best = np.inf
        for lane in starts:
            route = self.shortest_route(lane, goal, s_start, s_goal)
            if route is not None:
                best = min(best, route.length)
        return best

    @cache  # noqa: B019 - the graph is immutable and lives as long as its cache
    def _between(self, start: LaneIndex, goal: LaneIndex) -> tuple[float, tuple[LaneIndex, ...]] | None:
        """A* from the end of ``start`` to the start of ``goal``: (lengths and gaps between, lanes)."""
        goal_point = self._start[goal]
        scale = self._heuristic_scale
        counter = itertools.count()
        frontier: list[tuple[float, int, float, LaneIndex, tuple[LaneIndex, ...]]] = []
        for nxt in self._successors[start]:
            g = self.joint_gaps[(start, nxt)]
            h = scale * float(np.linalg.norm(self._start[nxt] - goal_point))
            heapq.heappush(frontier, (g + h, next(counter), g, nxt, (start, nxt)))
        settled: dict[LaneIndex, float] = {}
        while frontier:
            _, _, g, lane, lanes = heapq.heappop(frontier)
            if lane == goal:
                return g, lanes
            if lane in settled and settled[lane] <= g:
                continue
            settled[lane] = g
            g_lane = g + self.lengths[lane]
            for nxt in self._successors[lane]:
                g_next = g_lane + self.joint_gaps[(lane, nxt)]
                if nxt in settled and settled[nxt] <= g_next:
                    continue
                h = scale * float(np.linalg.norm(self._start[nxt] - goal_point))
                heapq.heappush(frontier, (g_next + h, next(counter), g_next, nxt, lanes + (nxt,)))
        return None

    def extend_route(self, lanes: list[LaneIndex], s_start: float, length: float,
                     rng: np.random.Generator) -> list[LaneIndex]:
        """Extend a lane route along successors (seeded random choice at forks) to about ``length`` [m]
        from ``s_start`` on its first lane, or until a lane has no successor."""
        lanes = list(lanes)
        covered = sum(self.lengths[idx] for idx in lanes) - s_start
        while covered < length:
            succ = self._successors[lanes[-1]]
            if not succ:
                break
            nxt = succ[int(rng.integers(len(succ)))]
            lanes.append(nxt)
            covered += self.lengths[nxt]
        return lanes

    def closest_lane(self, position: np.ndarray, heading: float | None,
                     candidates: list[LaneIndex] | None = None) -> LaneIndex:
        """The lane minimising highway-env's distance-with-heading, over ``candidates`` (default: all)."""
        candidates = candidates if candidates is not None else self.lane_indices
        return min(candidates, key=lambda idx: self.lanes[idx].distance_with_heading(position, heading))


def _cyclic_vertices(vertices: list[LaneIndex], successors: dict[LaneIndex, list[LaneIndex]]) -> set[LaneIndex]:
    """Vertices on a directed cycle: members of strongly connected components with more than one
    vertex, or with a self-loop (Tarjan's algorithm, iterative)."""
    index: dict[LaneIndex, int] = {}
    low: dict[LaneIndex, int] = {}
    on_stack: set[LaneIndex] = set()
    stack: list[LaneIndex] = []
    out: set[LaneIndex] = set()
    counter = itertools.count()
    for root in vertices:
        if root in index:
            continue
        work = [(root, iter(successors[root]))]
        index[root] = low[root] = next(counter)
        stack.append(root)
        on_stack.add(root)
        while work:
            v, it = work[-1]
            advanced = False
            for w in it:
                if w not in index:
                    index[w] = low[w] = next(counter)
                    stack.append(w)
                    on_stack.add(w)
                    work.append((w, iter(successors[w])))
                    advanced = True
                    break
                if w in on_stack:
                    low[v] = min(low[v], index[w])
            if advanced:
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
            if low[v] == index[v]:
                component = []
                while True:
                    w = stack.pop()
                    on_stack.discard(w)
                    component.append(w)
                    if w == v:
                        break
                if len(component) > 1 or v in successors[v]:
                    out.update(component)
    return out
