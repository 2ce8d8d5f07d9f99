"""The lane graph of a highway-env road network, and A* on it with lane lengths as costs.

highway-env's ``RoadNetwork.shortest_path`` is a breadth-first search over nodes (hop count), and the
node graph of its intersection is cyclic (an exit node is also an entry node). Here the vertices are
*lanes*; lane ``b`` succeeds lane ``a`` when ``b`` starts at ``a``'s end node *and* where ``a`` ends
(within 0.1 m, headings within 10 degrees), so successors are physically drivable continuations.
Lanes of the same road (same ``from``/``to`` nodes) are *side lanes* of each other.

Distances are measured along lane centre lines, from a longitudinal position on a lane to a
longitudinal position on another.
"""

from __future__ import annotations

import heapq
import itertools
from dataclasses import dataclass
from functools import cache

import numpy as np
from highway_env.road.lane import AbstractLane
from highway_env.road.road import LaneIndex, RoadNetwork

from rift_env.road.geometry import LanePath, lane_positions

JOINT_TOLERANCE = 0.1  # [m] max gap between a lane's end and its successor's start
HEADING_TOLERANCE = np.radians(10.0)  # [rad] max heading jump at a joint


@dataclass(frozen=True)
class LaneRoute:
    """A sequence of consecutive lanes and its length from a start to an end position.

    Attributes:
        lanes: lane indices, first = start lane, last = goal lane.
        length: distance along the lanes from ``(lanes[0], s_start)`` to ``(lanes[-1], s_goal)`` [m].
    """

    lanes: tuple[LaneIndex, ...]
    length: float


class LaneGraph:
    """Lane-level directed graph of a :class:`RoadNetwork` with A* search."""

    def __init__(self, network: RoadNetwork) -> None:
        self.network = network
        self.lane_indices: list[LaneIndex] = [
            (a, b, i) for a, to in network.graph.items() for b, lanes in to.items() for i in range(len(lanes))
        ]
        self.lanes: dict[LaneIndex, AbstractLane] = {idx: network.get_lane(idx) for idx in self.lane_indices}
        self.lengths = {idx: float(lane.length) for idx, lane in self.lanes.items()}
        self._start = {idx: lane_positions(lane, np.array([0.0]))[0] for idx, lane in self.lanes.items()}
        self._end = {idx: lane_positions(lane, np.array([lane.length]))[0] for idx, lane in self.lanes.items()}
        self._successors: dict[LaneIndex, list[LaneIndex]] = {}
        for idx, lane in self.lanes.items():
            out = []
            for b, lanes in network.graph.get(idx[1], {}).items():
                for i, nxt in enumerate(lanes):
                    cand = (idx[1], b, i)
                    gap = np.linalg.norm(self._start[cand] - self._end[idx])
                    turn = abs((nxt.heading_at(0.0) - lane.heading_at(lane.length) + np.pi) % (2 * np.pi) - np.pi)
                    if gap < JOINT_TOLERANCE and turn < HEADING_TOLERANCE:
                        out.append(cand)
            self._successors[idx] = out
        self._predecessors: dict[LaneIndex, list[LaneIndex]] = {idx: [] for idx in self.lane_indices}
        for idx, succ in self._successors.items():
            for nxt in succ:
                self._predecessors[nxt].append(idx)

    # --- topology ----------------------------------------------------------------------------------
    def successors(self, lane: LaneIndex) -> list[LaneIndex]:
        """Lanes that physically continue ``lane``."""
        return self._successors[lane]

    def predecessors(self, lane: LaneIndex) -> list[LaneIndex]:
        return self._predecessors[lane]

    def side_lanes(self, lane: LaneIndex) -> list[LaneIndex]:
        """Adjacent lanes of the same road (same direction), ordered by lane id."""
        a, b, i = lane
        count = len(self.network.graph[a][b])
        return [(a, b, j) for j in (i - 1, i + 1) if 0 <= j < count]

    def start_point(self, lane: LaneIndex) -> np.ndarray:
        return self._start[lane]

    def end_point(self, lane: LaneIndex) -> np.ndarray:
        return self._end[lane]

    def path(self, lanes: tuple[LaneIndex, ...] | list[LaneIndex]) -> LanePath:
        """The lanes as one :class:`LanePath` curve."""
        return LanePath([self.lanes[idx] for idx in lanes])

    # --- search ------------------------------------------------------------------------------------
    def shortest_route(self, start: LaneIndex, goal: LaneIndex, s_start: float = 0.0,
                       s_goal: float = 0.0) -> LaneRoute | None:
        """A* from ``(start, s_start)`` to ``(goal, s_goal)`` along lanes.

        The cost of a route is the remaining length of the start lane, plus the lengths of the lanes in
        between, plus ``s_goal``; on the same lane ahead it is ``s_goal - s_start``. The heuristic is
        the Euclidean distance from the start of a lane to the goal point (admissible).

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
        """A* from the end of ``start`` to the start of ``goal``: (length of lanes between, lanes)."""
        goal_point = self._start[goal]
        counter = itertools.count()
        frontier: list[tuple[float, int, float, LaneIndex, tuple[LaneIndex, ...]]] = []
        for nxt in self._successors[start]:
            h = float(np.linalg.norm(self._start[nxt] - goal_point))
            heapq.heappush(frontier, (h, next(counter), 0.0, nxt, (start, nxt)))
        settled: dict[LaneIndex, float] = {}
        while frontier:
            _, _, g, lane, lanes = heapq.heappop(frontier)
            if lane == goal:
                return g, lanes
            if lane in settled and settled[lane] <= g:
                continue
            settled[lane] = g
            g_next = g + self.lengths[lane]
            for nxt in self._successors[lane]:
                if nxt in settled and settled[nxt] <= g_next:
                    continue
                h = float(np.linalg.norm(self._start[nxt] - goal_point))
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
