"""Junction right of way: first-come-first-served reservations of conflicting junction lanes.

A *junction lane* starts at a node with several outgoing roads (the movements of an intersection).
Two junction lanes *conflict* when their centre lines come closer than ``CONFLICT_DISTANCE`` (they
cross or merge) and they do not start at the same point (lanes diverging from one approach lane are
handled by car following).

Every step, each rule-based vehicle whose next route lane is a junction lane requests it once it is
within its decision distance of the entry (comfortable braking distance plus a margin). Requests are
served in arrival order (the rule-based AV first, then by request time, lane priority, distance): a request is granted when its lane
conflicts with no lane held or requested earlier; a granted vehicle holds its lane until it leaves it.
Vehicles without a grant stop before the entry. Vehicles driven from outside (CBVs, a learned AV) never
ask: the lane they are on, or are about to enter, counts as held, so rule-based traffic does not count
on them yielding. Holders always leave, so the rule cannot deadlock.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from highway_env.road.road import LaneIndex

from rift_env.road.geometry import lane_positions
from rift_env.road.lane_graph import LaneGraph
from rift_env.sim.vehicles import RouteVehicle

CONFLICT_DISTANCE = 3.0  # [m] junction lanes closer than this conflict
DECISION_BRAKING = 3.5  # [m/s2] a vehicle requests its lane when it could still stop at this deceleration ...
DECISION_MARGIN = 6.0  # [m] ... plus this margin
EXTERNAL_ENTRY_DISTANCE = 15.0  # [m] an external vehicle this close to an entry holds the lane it approaches,
EXTERNAL_ENTRY_TIME = 3.0  # [s] ... or this close in time at its current speed
STOP_BEFORE_ENTRY = 3.0  # [m] a vehicle without a grant stops its centre this far before the entry


def junction_lanes(graph: LaneGraph) -> set[LaneIndex]:
    """Lanes that start at a node with several outgoing roads."""
    return {idx for idx in graph.lane_indices if len(graph.network.graph[idx[0]]) > 1}


def lane_conflicts(graph: LaneGraph, lanes: set[LaneIndex], spacing: float = 0.5) -> dict[LaneIndex, set[LaneIndex]]:
    """For each junction lane, the junction lanes it crosses or merges with."""
    samples = {}
    for idx in lanes:
        lane = graph.lanes[idx]
        s = np.linspace(0.0, lane.length, max(2, int(np.ceil(lane.length / spacing)) + 1))
        samples[idx] = lane_positions(lane, s)
    out: dict[LaneIndex, set[LaneIndex]] = {idx: set() for idx in lanes}
    ordered = sorted(lanes)
    for n, a in enumerate(ordered):
        for b in ordered[n + 1:]:
            if np.linalg.norm(samples[a][0] - samples[b][0]) < 0.5:
                continue  # diverging from the same point
            pa, pb = samples[a], samples[b]
            d = np.linalg.norm(pa[:, None, :] - pb[None, :, :], axis=-1).min()
            if d < CONFLICT_DISTANCE:
                out[a].add(b)
                out[b].add(a)
    return out


@dataclass
class Request:
    vehicle_id: int
    lane: LaneIndex
    since_step: int


class JunctionManager:
    """First-come-first-served reservations of junction lanes (see the module docstring)."""

    def __init__(self, graph: LaneGraph) -> None:
        self.graph = graph
        self.lanes = junction_lanes(graph)
        self.conflicts = lane_conflicts(graph, self.lanes)
        self.holders: dict[int, LaneIndex] = {}
        self.requests: dict[int, Request] = {}

    def reset(self) -> None:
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
        held: list[LaneIndex] = list(self.holders.values())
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
        for v in vehicles:
            v.stop_distance, v.yield_to = None, None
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
        for _, _, _, distance, vid, v, lane in pending:
            blockers = self.conflicts[lane]
            if not any(h in blockers for h in held):
                self.holders[vid] = lane
                self.requests.pop(vid, None)
            else:
                v.stop_distance = max(distance - STOP_BEFORE_ENTRY, 0.0)
            held.append(lane)  # granted or waiting: later requests must not cut across it
