"""Junction right of way: first-come-first-served reservations of conflicting lanes, and yielding
where a lane joins a major one.

**Junction lanes**, found from the geometry of any road network:

* *movements*: lanes starting at a node with several outgoing roads (the movements of an
  intersection, the ring lanes and exits after a roundabout's exit node);
* *converging* lanes: two lanes of different roads that join: they share a successor (a roundabout
  entry and the ring lane before the point where it joins), their ends lie within ``CONFLICT_DISTANCE``,
  or their successors are parallel lanes of one road and their ends lie side by side, within the two
  half widths plus ``ADJACENT_TOLERANCE`` (merge-v0: the merging lane ``("k", "b", 0)``, continued by
  the acceleration lane ``("b", "c", 2)``, and the main lane ``("a", "b", 1)``). Converging lanes
  *meet* unless they only run side by side, never closer than ``CONFLICT_DISTANCE``;
* *crossing* lanes: lanes whose centre lines come closer than ``CONFLICT_DISTANCE`` though they are
  not consecutive (within two joints), do not diverge (same start point or a common predecessor), are
  not lanes of one road (either direction) and do not run alongside (:meth:`LaneGraph.adjacent_lanes`).

**Conflicts.** Two movements conflict when their centre lines come closer than ``CONFLICT_DISTANCE``
(they cross or merge) and they do not diverge (lanes diverging from one approach lane are handled by
car following): the rule of the intersection scenario. Any other pair conflicts when it converges or
crosses as above.

**Right of way.** Conflicts are first-come-first-served, except a converging pair that is not two
movements: there the lane with the larger key ``(highway-env priority, on a cycle of the lane graph,
not forbidden)`` is the *major* lane and the other *yields* (equal keys: first-come-first-served). A
roundabout's ring lanes lie on a cycle, its entries do not, so entries yield to the ring; merge-v0's
merging lane is ``forbidden`` (highway-env's mark of an auxiliary lane), the main lane is not.

A side-by-side pair (an on-ramp's converging lane and the main lane beside the acceleration lane
that continues it) is a conflict with a major and a minor lane too, but its traffic merges by the
mandatory lane change off the acceleration lane (gap acceptance, :mod:`rift_env.sim.vehicles`), not by
reservations: it is left out of them.

**Reservations.** Every step, each rule-based vehicle whose next route lane is a reserved lane requests
it once it is within its decision distance of the entry (comfortable braking distance plus a margin).
Requests are served in arrival order (the rule-based AV first, then by request time, lane priority,
distance): a request is granted when its lane conflicts first-come-first-served with no lane held or
requested earlier; for a lane that yields, while no vehicle on a major lane it yields to (or with that
lane among the next two of its route) is within ``YIELD_DISTANCE`` of where their conflict zone
starts (the first point of its centre line within ``CONFLICT_DISTANCE`` of the other's) or would
reach it, at its speed, less than ``YIELD_HEADWAY`` after the requesting vehicle reaches its own
(at its speed, at least ``YIELD_MIN_SPEED``); for a major lane, while no vehicle holds a lane that yields to it
(a yielding vehicle that has found its gap and entered is not cut off; waiting ones do not block major
traffic). A granted vehicle holds its lane until it leaves it.
Vehicles without a grant stop before the entry. Vehicles driven from outside (CBVs, a learned AV) never
ask: the lane they are on, or are about to enter, counts as held, so rule-based traffic does not count
on them yielding. Reserved lanes are the movements and the lanes of first-come-first-served conflicts
and of yield relations between lanes that meet. Holders always leave, and waiting vehicles block only
later requests of lanes they do not yield to, so the rule cannot deadlock.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass

import numpy as np
from highway_env.road.road import LaneIndex
from scipy.spatial import cKDTree

from rift_env.road.geometry import lane_half_widths, lane_positions
from rift_env.road.lane_graph import ADJACENT_TOLERANCE, LaneGraph
from rift_env.sim.vehicles import RouteVehicle

CONFLICT_DISTANCE = 3.0  # [m] junction lanes closer than this conflict
SAME_START = 0.5  # [m] lanes starting closer than this diverge from one point
DECISION_BRAKING = 3.5  # [m/s2] a vehicle requests its lane when it could still stop at this deceleration ...
DECISION_MARGIN = 6.0  # [m] ... plus this margin
EXTERNAL_ENTRY_DISTANCE = 15.0  # [m] an external vehicle this close to an entry holds the lane it approaches,
EXTERNAL_ENTRY_TIME = 3.0  # [s] ... or this close in time at its current speed
STOP_BEFORE_ENTRY = 3.0  # [m] a vehicle without a grant stops its centre this far before the entry
YIELD_DISTANCE = 20.0  # [m] a yielding lane waits for major traffic this close to where the lanes meet,
YIELD_HEADWAY = 3.0  # [s] ... or arriving there less than this after the yielding vehicle would,
YIELD_MIN_SPEED = 4.0  # [m/s] ... which is reckoned to drive there at its speed, at least this one


@dataclass(frozen=True)
class ConflictGeometry:
    """Junction structure of a lane graph (pairs as frozensets of two lane indices).

    Attributes:
        movements: lanes starting at a node with several outgoing roads.
        converging: pairs of converging lanes.
        side_by_side: those of them that do not meet: they continue side by side, never closer than
            ``CONFLICT_DISTANCE`` (an on-ramp and the main lane beside its acceleration lane).
        crossing: pairs of crossing lanes (none of them two movements).
        movement_conflicts: pairs of movements that conflict (the intersection rule).
        zones: for converging lanes ``(a, b)`` (both orders), where their conflict zone starts:
            ``(s on a, s on b)`` [m], the first points of each centre line within ``CONFLICT_DISTANCE``
            of the other (their ends where they never come that close).
    """

    movements: frozenset[LaneIndex]
    converging: frozenset[frozenset[LaneIndex]]
    side_by_side: frozenset[frozenset[LaneIndex]]
    crossing: frozenset[frozenset[LaneIndex]]
    movement_conflicts: frozenset[frozenset[LaneIndex]]
    zones: dict[tuple[LaneIndex, LaneIndex], tuple[float, float]]


_GEOMETRY: weakref.WeakKeyDictionary[LaneGraph, dict[float, ConflictGeometry]] = weakref.WeakKeyDictionary()


def movement_lanes(graph: LaneGraph) -> set[LaneIndex]:
    """Lanes that start at a node with several outgoing roads."""
    return {idx for idx in graph.lane_indices if len(graph.network.graph[idx[0]]) > 1}


def conflict_geometry(graph: LaneGraph, spacing: float = 0.5) -> ConflictGeometry:
    """The junction structure of ``graph`` (see the module docstring), centre lines sampled every
    ``spacing`` [m]; computed once per graph (``O(lanes^2)`` with bounding-box pruning)."""
    cached = _GEOMETRY.setdefault(graph, {})
    if spacing in cached:
        return cached[spacing]
    lanes = graph.lane_indices
    movements = frozenset(movement_lanes(graph))
    samples, stations = {}, {}
    for idx in lanes:
        lane = graph.lanes[idx]
        s = np.linspace(0.0, lane.length, max(2, int(np.ceil(lane.length / spacing)) + 1))
        samples[idx], stations[idx] = lane_positions(lane, s), s
    trees = {idx: cKDTree(pts) for idx, pts in samples.items()}
    box = {idx: (pts.min(axis=0) - CONFLICT_DISTANCE, pts.max(axis=0) + CONFLICT_DISTANCE)
           for idx, pts in samples.items()}
    succ = {idx: set(graph.successors(idx)) for idx in lanes}
    near = {idx: succ[idx] | {c for b in succ[idx] for c in succ[b]} for idx in lanes}  # within two joints
    pred = {idx: set(graph.predecessors(idx)) for idx in lanes}
    half_end = {idx: float(lane_half_widths(graph.lanes[idx], np.array([graph.lengths[idx]]))[0]) for idx in lanes}

    def min_distance(a: LaneIndex, b: LaneIndex) -> float:
        (alo, ahi), (blo, bhi) = box[a], box[b]
        if np.any(alo > bhi) or np.any(blo > ahi):
            return np.inf
        d, _ = trees[a].query(samples[b], k=1, distance_upper_bound=CONFLICT_DISTANCE)
        return float(d.min())

    def diverging(a: LaneIndex, b: LaneIndex) -> bool | np.bool_:
        return bool(pred[a] & pred[b]) or np.linalg.norm(samples[a][0] - samples[b][0]) < SAME_START

    def zone_start(a: LaneIndex, b: LaneIndex) -> float:
        """The first station of ``a`` within ``CONFLICT_DISTANCE`` of ``b`` (``a``'s end if none)."""
        d, _ = trees[b].query(samples[a], k=1, distance_upper_bound=CONFLICT_DISTANCE)
        close = np.flatnonzero(np.isfinite(d))
        return float(stations[a][close[0]]) if close.size else graph.lengths[a]

    converging, side, crossing, movement_conflicts = set(), set(), set(), set()
    zones: dict[tuple[LaneIndex, LaneIndex], tuple[float, float]] = {}
    ordered = sorted(lanes)
    for n, a in enumerate(ordered):
        for b in ordered[n + 1:]:
            pair = frozenset((a, b))
            if a in movements and b in movements:
                if not diverging(a, b) and min_distance(a, b) < CONFLICT_DISTANCE:
                    movement_conflicts.add(pair)
                continue
            if a[:2] == b[:2] or a[:2] == b[1::-1] or b in near[a] or a in near[b]:
                continue
            ends = float(np.linalg.norm(graph.end_point(a) - graph.end_point(b)))
            side_by_side = ends <= half_end[a] + half_end[b] + ADJACENT_TOLERANCE and any(
                sa[:2] == sb[:2] for sa in succ[a] for sb in succ[b])
            meet = bool(succ[a] & succ[b]) or ends < CONFLICT_DISTANCE
            if side_by_side and not meet and min_distance(a, b) < CONFLICT_DISTANCE:
                meet = True  # it cuts across the other lane on its way (an inner entry lane)
            if meet or side_by_side:
                converging.add(pair)
                if not meet:
                    side.add(pair)
                za, zb = zone_start(a, b), zone_start(b, a)
                zones[(a, b)], zones[(b, a)] = (za, zb), (zb, za)
                continue
            if diverging(a, b) or any(adj.lane == b for adj in graph.adjacent_lanes(a)):
                continue
            if min_distance(a, b) < CONFLICT_DISTANCE:
                crossing.add(pair)
    out = ConflictGeometry(movements, frozenset(converging), frozenset(side), frozenset(crossing),
                           frozenset(movement_conflicts), zones)
    cached[spacing] = out
    return out


def junction_lanes(graph: LaneGraph) -> set[LaneIndex]:
    """Movements, converging and crossing lanes (see the module docstring)."""
    geometry = conflict_geometry(graph)
    out = set(geometry.movements)
    for pair in geometry.converging | geometry.crossing:
        out |= pair
    return out


def lane_conflicts(graph: LaneGraph, lanes: set[LaneIndex] | None = None,
                   spacing: float = 0.5) -> dict[LaneIndex, set[LaneIndex]]:
    """For each of ``lanes`` (default: :func:`junction_lanes`), the lanes among them it crosses or
    merges with (symmetric)."""
    lanes = junction_lanes(graph) if lanes is None else set(lanes)
    geometry = conflict_geometry(graph, spacing)
    out: dict[LaneIndex, set[LaneIndex]] = {idx: set() for idx in lanes}
    for pair in geometry.movement_conflicts | geometry.converging | geometry.crossing:
        a, b = tuple(pair)
        if a in lanes and b in lanes:
            out[a].add(b)
            out[b].add(a)
    return out


def right_of_way_key(graph: LaneGraph, lane: LaneIndex) -> tuple[int, bool, bool]:
    """``(highway-env priority, on a cycle of the lane graph, not forbidden)``: larger keys have right of
    way over converging lanes."""
    this = graph.lanes[lane]
    return int(getattr(this, "priority", 0)), lane in graph.cyclic_lanes, not bool(getattr(this, "forbidden", False))


def yield_relations(graph: LaneGraph, conflicts: dict[LaneIndex, set[LaneIndex]]) -> dict[LaneIndex, set[LaneIndex]]:
    """For each lane that yields, the major lanes it yields to (converging pairs that are not two
    movements and whose :func:`right_of_way_key` differ)."""
    geometry = conflict_geometry(graph)
    out: dict[LaneIndex, set[LaneIndex]] = {}
    for pair in geometry.converging:
        a, b = tuple(pair)
        if a not in conflicts or b not in conflicts.get(a, ()) or (a in geometry.movements and b in geometry.movements):
            continue
        ka, kb = right_of_way_key(graph, a), right_of_way_key(graph, b)
        if ka != kb:
            minor, major = (a, b) if ka < kb else (b, a)
            out.setdefault(minor, set()).add(major)
    return out


@dataclass
class Request:
    """A vehicle's pending request for a junction lane, made at step ``since_step`` (earlier requests
    are served first)."""
    vehicle_id: int
    lane: LaneIndex
    since_step: int


class JunctionManager:
    """Reservations of junction lanes and yielding (see the module docstring).

    Attributes:
        junction_lanes: every junction lane.
        conflicts: symmetric conflicts between junction lanes.
        yields: for each yielding lane, the major lanes it yields to (lanes that meet).
        mutual: the first-come-first-served part of ``conflicts`` (without the yield relations and the
            side-by-side pairs).
        lanes: the reserved lanes (requested and held).
    """

    def __init__(self, graph: LaneGraph) -> None:
        self.graph = graph
        self.junction_lanes = junction_lanes(graph)
        self.conflicts = lane_conflicts(graph, self.junction_lanes)
        side_by_side = conflict_geometry(graph).side_by_side  # merged by lane changes, not reserved
        self.yields = {}
        for minor, majors in yield_relations(graph, self.conflicts).items():
            kept = {major for major in majors if frozenset((minor, major)) not in side_by_side}
            if kept:
                self.yields[minor] = kept
        self.mutual = {idx: {o for o in others if o not in self.yields.get(idx, ()) and idx not in self.yields.get(o, ())
                             and frozenset((idx, o)) not in side_by_side}
                       for idx, others in self.conflicts.items()}
        self._zones = conflict_geometry(graph).zones
        self.minors: dict[LaneIndex, set[LaneIndex]] = {}
        """For each major lane, the lanes that yield to it."""
        for minor, majors in self.yields.items():
            for major in majors:
                self.minors.setdefault(major, set()).add(minor)
        movements = movement_lanes(graph)
        self.lanes = {idx for idx in self.junction_lanes
                      if idx in movements or self.mutual[idx] or idx in self.yields or idx in self.minors}
        self.holders: dict[int, LaneIndex] = {}
        self.requests: dict[int, Request] = {}

    def reset(self) -> None:
        """Forget every reservation and request (a new episode)."""
        self.holders.clear()
        self.requests.clear()

    def _next_junction_lane(self, v: RouteVehicle) -> tuple[LaneIndex | None, float]:
        """The first junction lane on the route after the current lane, and the distance to its entry."""
        if v.lane_index in self.lanes:
            return None, 0.0
        offset = self.graph.lengths[v.lane_index] - v.s
        for lane in v.route[1:3]:
            if lane in self.lanes:
                return lane, offset
            offset += self.graph.lengths[lane]
        return None, np.inf

    def _distance_to(self, v: RouteVehicle, lane: LaneIndex, s: float) -> float | None:
        """Distance of ``v`` along its route to station ``s`` of ``lane`` [m] (0 when past it but still on
        the lane), None when ``lane`` is not its current lane or one of the next two on its route."""
        if v.lane_index == lane:
            return max(s - v.s, 0.0)
        route = v.route[v.route.index(v.lane_index):] if v.lane_index in v.route else [v.lane_index]
        offset = self.graph.lengths[v.lane_index] - v.s
        for nxt in route[1:3]:
            if nxt == lane:
                return offset + s
            offset += self.graph.lengths[nxt]
        return None

    def _major_traffic(self, lane: LaneIndex, vehicles: list[RouteVehicle], distance: float, speed: float) -> bool:
        """Whether major traffic leaves no gap for a vehicle ``distance`` [m] before the entry of the
        yielding lane ``lane`` at ``speed`` [m/s]: a vehicle on a major lane within ``YIELD_DISTANCE`` of
        the start of their conflict zone, or arriving there less than ``YIELD_HEADWAY`` after the
        yielding one."""
        for major in self.yields.get(lane, ()):
            s_minor, s_major = self._zones[(lane, major)]
            arrival = (distance + s_minor) / max(speed, YIELD_MIN_SPEED)
            for v in vehicles:
                d = self._distance_to(v, major, s_major)
                if d is not None and (d < YIELD_DISTANCE or d / max(v.speed, 0.1) < arrival + YIELD_HEADWAY):
                    return True
        return False

    def _external_lanes(self, present: dict[int, RouteVehicle], external: set[int]) -> list[LaneIndex]:
        """The lanes that vehicles driven from outside count as holding: the reserved lane they are on, or
        the one they are about to enter (within ``EXTERNAL_ENTRY_DISTANCE`` or ``EXTERNAL_ENTRY_TIME``)."""
        held = []
        for vid in sorted(external):
            v = present.get(vid)
            if v is None or v.crashed:
                continue
            if v.lane_index in self.lanes:
                held.append(v.lane_index)
            else:
                lane, distance = self._next_junction_lane(v)
                reach = max(EXTERNAL_ENTRY_DISTANCE, EXTERNAL_ENTRY_TIME * v.speed)
                if lane is not None and distance < reach and v.speed > 0.5:
                    held.append(lane)
        return held

    def wait_distance(self, v: RouteVehicle, vehicles: list[RouteVehicle], external: set[int]) -> float | None:
        """Where a rule-based vehicle in ``v``'s place would stop now: the distance to its stop point before
        the next reserved lane of its route when its request would not be granted, else None.

        The request is judged as :meth:`update` judges a new one (it is the latest): it waits while a lane
        held or requested by any other vehicle (those driven from outside count as holding the lane they
        are on or about to enter) conflicts first-come-first-served with it, while a granted lane that
        yields to it is held (a major lane), or while major traffic leaves no gap (a lane that yields).
        Changes nothing. ``external`` names the vehicles driven from outside (``v`` may be one of them).
        """
        lane, distance = self._next_junction_lane(v)
        if lane is None or distance > max(v.speed, 0.0) ** 2 / (2 * DECISION_BRAKING) + DECISION_MARGIN:
            return None
        present = {o.vehicle_id: o for o in vehicles}
        others = set(external) - {v.vehicle_id}
        granted = [h for vid, h in self.holders.items() if vid != v.vehicle_id] + self._external_lanes(present, others)
        held = granted + [r.lane for vid, r in self.requests.items() if vid != v.vehicle_id]
        blocked = any(h in self.mutual.get(lane, ()) for h in held)
        if not blocked and lane in self.minors:
            blocked = any(h in self.minors[lane] for h in granted)
        if not blocked and lane in self.yields:
            blocked = self._major_traffic(lane, [o for o in vehicles if o is not v], distance, v.speed)
        return max(distance - STOP_BEFORE_ENTRY, 0.0) if blocked else None

    def update(self, vehicles: list[RouteVehicle], step: int, external: set[int]) -> None:
        """Refresh holders and grants and set the stop points of vehicles that must wait.

        Args:
            vehicles: every vehicle on the road.
            step: the current step (orders requests).
            external: ids of vehicles driven from outside (CBVs, a learned AV).
        """
        present = {v.vehicle_id: v for v in vehicles}
        for vid, lane in list(self.holders.items()):
            v = present.get(vid)
            if v is None or vid in external or (v.lane_index != lane and v.lane_index not in self.lanes
                                                 and lane not in v.route):
                del self.holders[vid]
        held: list[LaneIndex] = list(self.holders.values()) + self._external_lanes(present, external)
        for v in vehicles:
            v.stop_distance = None
        pending = []
        for v in vehicles:
            vid = v.vehicle_id
            if vid in external or vid in self.holders or v.crashed:
                self.requests.pop(vid, None)
                continue
            if v.lane_index in self.lanes:  # already inside (e.g. a released CBV): it holds its lane
                self.holders[vid] = v.lane_index
                held.append(v.lane_index)
                continue
            lane, distance = self._next_junction_lane(v)
            if lane is None or distance > max(v.speed, 0.0) ** 2 / (2 * DECISION_BRAKING) + DECISION_MARGIN:
                self.requests.pop(vid, None)
                continue
            request = self.requests.get(vid)
            if request is None or request.lane != lane:
                request = self.requests[vid] = Request(vid, lane, step)
            privileged = 0 if v.role == "av" else 1  # the AV's planner is privileged: served first
            pending.append((privileged, request.since_step, -self.graph.lanes[lane].priority, distance, vid, v, lane))
        pending.sort(key=lambda item: item[:5])
        granted = list(held)
        for _, _, _, distance, vid, v, lane in pending:
            blocked = any(h in self.mutual[lane] for h in held)
            if not blocked and lane in self.minors:  # a major lane waits only for granted minor ones
                blocked = any(h in self.minors[lane] for h in granted)
            if not blocked and lane in self.yields:
                blocked = self._major_traffic(lane, vehicles, distance, v.speed)
            if not blocked:
                self.holders[vid] = lane
                self.requests.pop(vid, None)
                granted.append(lane)
            else:
                v.stop_distance = max(distance - STOP_BEFORE_ENTRY, 0.0)
            held.append(lane)  # granted or waiting: later requests must not cut across it
