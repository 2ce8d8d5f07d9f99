"""Vehicles: highway-env IDM/MOBIL vehicles that follow explicit lane routes.

:class:`RouteVehicle` is a highway-env :class:`~highway_env.vehicle.behavior.IDMVehicle` (its IDM
constants, MOBIL lane changes and lane-keeping steering) with three changes that make a road of many
vehicles cheap to simulate and its routes exact:

* the lane is tracked locally (current lane, its side lanes and its successors) instead of searching
  every lane of the network at every step;
* the route is an explicit list of lanes (from A* or a scenario's movements), and the leader is searched
  along that route (also across lane joints) through the road's occupancy index;
* the desired speed looks ahead to slower lanes on the route, and the road may impose a stop point
  (yielding at conflicts, see :mod:`rift_env.sim.traffic`);
* on an *ending lane* (no successor, while a side lane continues: an acceleration lane) the vehicle
  changes to that side lane as soon as the gap is acceptable (neither it nor its new follower has to
  brake harder than ``MERGE_MAX_BRAKING_IMPOSED``), and stops before the lane's end while it cannot;
* a vehicle with a goal (:meth:`RouteVehicle.set_goal`, e.g. an off-ramp or a turn that needs another
  lane) changes towards a lane that reaches it in the same way, on every road where its lane does not.

Roles: ``"av"`` (the system under test; never changes lane), ``"bv"`` (background vehicle) and
``"cbv"`` (critical background vehicle, driven from outside; its rule-based driver is off).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from highway_env import utils
from highway_env.road.road import LaneIndex
from highway_env.vehicle.behavior import IDMVehicle
from highway_env.vehicle.kinematics import Vehicle

if TYPE_CHECKING:
    from rift_env.sim.traffic import TrafficRoad

ROLE_COLORS = {"av": (200, 0, 0), "bv": (50, 120, 220), "cbv": (150, 50, 200)}  # red, blue, purple
CURVE_DECELERATION = 2.0  # [m/s2] comfortable braking used to anticipate slower lanes
STOP_HORIZON = 0.1  # [s] braking never takes the speed below zero within this time (one step)
ROUTE_PREFERENCE = 1.0  # [m] a lane of the route is kept while at most this much further than the closest
STOP_MARGIN = 1.0  # [m] distance kept before a stop point
MERGE_MAX_BRAKING_IMPOSED = 3.0  # [m/s2] a mandatory lane change needs the new follower (and the vehicle
# itself, behind its new leader) to brake no harder than this
LANE_END_MARGIN = 3.0  # [m] a vehicle that could not leave an ending lane stops this far before its end
SPEED_LOOKAHEAD = 80.0  # [m] the desired speed anticipates the slower lanes of the route starting within this
# distance ahead (braking towards each at CURVE_DECELERATION)
STOP_BRAKING_ONSET = 0.5  # a stop point is braked for explicitly once stopping before it (STOP_MARGIN short)
# at constant deceleration takes more than this fraction of the comfortable braking (-COMFORT_ACC_MIN) ...
STOP_BRAKING_FACTOR = 1.2  # ... and then at least this many times that constant deceleration
STOP_MIN_ROOM = 0.1  # [m] the room left before a stop point is taken as at least this in that deceleration
MOBIL_LANE_END_DISTANCE = 30.0  # [m] no discretionary (MOBIL) lane change this close to the lane's end ...
MOBIL_LANE_START_DISTANCE = 15.0  # [m] ... nor this close to its start ...
MOBIL_MIN_SPEED = 1.0  # [m/s] ... nor below this speed
ALONGSIDE_LENGTHS = 1.5  # a vehicle on a side lane within this many vehicle lengths (along the lane) is
# alongside: it blocks a lane change into that lane
LANE_CHANGE_TIMER_PHASE = 0.37  # [s] per vehicle id: the MOBIL decision timers start staggered, at
# (vehicle_id * LANE_CHANGE_TIMER_PHASE) mod LANE_CHANGE_DELAY, so that vehicles do not all decide in one step
IDM_TIME_HEADWAY = float(IDMVehicle.TIME_WANTED)  # [s] highway-env's IDM desired time gap
IDM_DELTA = float(IDMVehicle.DELTA)  # highway-env's IDM acceleration exponent
IDM_DELTA_RANGE = (float(IDMVehicle.DELTA_RANGE[0]), float(IDMVehicle.DELTA_RANGE[1]))  # highway-env's range of
# the IDM acceleration exponent of randomised drivers (IDMVehicle.randomize_behavior)


@dataclass(frozen=True)
class DriverParams:
    """Per-vehicle driver parameters (randomised per BV)."""

    speed_factor: float = 1.0
    """Desired speed as a factor of the lane speed limit."""
    time_headway: float = IDM_TIME_HEADWAY
    """IDM desired time gap [s] (default highway-env's ``IDMVehicle.TIME_WANTED``)."""
    politeness: float = 0.0
    """MOBIL politeness in [0, 1]."""
    delta: float = IDM_DELTA
    """IDM acceleration exponent (default highway-env's ``IDMVehicle.DELTA``)."""


def idm_acceleration(speed: float, desired_speed: float, gap: float | None, closing_speed: float,
                     *, a_max: float, b_comf: float, s0: float, time_headway: float, delta: float) -> float:
    """highway-env's IDM: ``a_max (1 - (v/v0)^delta - (s*/s)^2)`` with
    ``s* = s0 + v T + v dv / (2 sqrt(a_max b))``; ``gap`` is centre to centre as in highway-env, None
    for a free road."""
    acc = a_max * (1.0 - np.power(max(speed, 0.0) / abs(utils.not_zero(desired_speed)), delta))
    if gap is not None:
        d_star = s0 + speed * time_headway + speed * closing_speed / (2.0 * np.sqrt(a_max * b_comf))
        acc -= a_max * (d_star / utils.not_zero(max(gap, 1e-3))) ** 2
    return float(acc)


class RouteVehicle(IDMVehicle):
    """A highway-env IDM/MOBIL vehicle on an explicit lane route.

    Attributes:
        vehicle_id: unique within an episode (the AV is 0).
        role: ``"av"``, ``"bv"`` or ``"cbv"``.
        route: lanes from the current one to the route's end.
        s, lateral: coordinates on the current lane [m].
        stop_distance: distance along the route to a point where the road wants the vehicle stopped
            (yielding), or None.
    """

    DISTANCE_WANTED = 2.0 + Vehicle.LENGTH  # [m] jam distance, centre to centre
    COMFORT_ACC_MAX = 3.0  # [m/s2]
    COMFORT_ACC_MIN = -5.0  # [m/s2]

    def __init__(self, road: TrafficRoad, route: list[LaneIndex], s: float, speed: float,
                 vehicle_id: int, role: str = "bv", params: DriverParams = DriverParams()) -> None:
        lane = road.network.get_lane(route[0])
        position = lane.position(s, 0.0)
        heading = lane.heading_at(s)
        self.vehicle_id = vehicle_id
        self.role = role
        self.route: list[LaneIndex] = list(route)
        self.params = params
        self.s, self.lateral = float(s), 0.0
        self.stop_distance: float | None = None
        self.goal: LaneIndex | None = None
        self.goal_lanes: frozenset[LaneIndex] | None = None
        self._road_graph = road.graph
        # Built without the road, which would search every lane of the network for the closest one
        # (highway-env's RoadObject); the lane is known: the route's first.
        Vehicle.__init__(self, None, position, heading, speed)
        self.road = road
        self.lane_index = route[0]
        self.lane = lane
        self.target_lane_index = route[0]
        self.target_speed = params.speed_factor * lane.speed_limit
        self.enable_lane_change = role == "bv"
        self.timer = (vehicle_id * LANE_CHANGE_TIMER_PHASE) % self.LANE_CHANGE_DELAY
        self.TIME_WANTED = params.time_headway
        self.POLITENESS = params.politeness
        self.DELTA = params.delta
        self.color = ROLE_COLORS[role]

    # --- lane tracking -------------------------------------------------------------------------
    def on_state_update(self) -> None:
        """Track the lane among the current lane, its side lanes, its successors and the other branches of
        the fork it came from (a vehicle that drives along another branch than its lane's)."""
        graph = self._road_graph
        current = self.lane_index
        siblings = [s for p in graph.predecessors(current) for s in graph.successors(p) if s != current]
        candidates = [current] + graph.side_lanes(current) + graph.successors(current) + siblings
        if len(self.route) > 1 and self.route[1] not in candidates:
            candidates.append(self.route[1])
        distances = {idx: graph.lanes[idx].distance_with_heading(self.position, self.heading) for idx in candidates}
        best = min(candidates, key=distances.__getitem__)
        # Lanes diverging from one point are equally close at first: keep to the route.
        on_route = [idx for idx in candidates if idx in self.route[:2]]
        if on_route:
            route_best = min(on_route, key=distances.__getitem__)
            if distances[route_best] <= distances[best] + ROUTE_PREFERENCE:
                best = route_best
        if best != current:
            self._enter_lane(best)
        self.s, self.lateral = self.lane.local_coordinates(self.position)

    def _enter_lane(self, lane_index: LaneIndex) -> None:
        graph = self._road_graph
        if lane_index in self.route:
            self.route = self.route[self.route.index(lane_index):]
        elif lane_index[:2] == self.route[0][:2]:  # lane change within the current road
            self.route = self.rebuild_route(lane_index)
            if self.goal_lanes is not None and lane_index in self.goal_lanes and self.route[-1] != self.goal:
                to_goal = graph.shortest_route(lane_index, self.goal)
                if to_goal is not None:
                    self.route = list(to_goal.lanes)
        else:
            self.route = [lane_index]
        self.lane_index = lane_index
        self.lane = graph.lanes[lane_index]
        if self.target_lane_index not in self.route and self.target_lane_index[:2] != lane_index[:2]:
            self.target_lane_index = lane_index

    def rebuild_route(self, lane_index: LaneIndex) -> list[LaneIndex]:
        """The route from ``lane_index`` following the roads of the current route where lanes connect."""
        graph = self._road_graph
        route = [lane_index]
        for nxt in self.route[1:]:
            options = [c for c in graph.successors(route[-1]) if c[:2] == nxt[:2]]
            if not options:
                break
            route.append(options[0])
        return route

    def route_remaining(self) -> float:
        """Distance from the vehicle to the end of its route [m]."""
        graph = self._road_graph
        return graph.lengths[self.route[0]] - self.s + sum(graph.lengths[idx] for idx in self.route[1:])

    # --- decisions -------------------------------------------------------------------------------
    def follow_road(self) -> None:
        """At the end of a lane, target the next lane of the route."""
        if self.target_lane_index == self.lane_index and len(self.route) > 1 and self.lane.after_end(
                self.position, self.s):
            self.target_lane_index = self.route[1]

    def change_lane_policy(self) -> None:
        """MOBIL, only on roads where the side lane continues the route just as well."""
        if self.lane_index != self.target_lane_index:
            if self.target_lane_index[:2] == self.lane_index[:2] and self._lane_blocked(self.target_lane_index):
                self.target_lane_index = self.lane_index  # someone alongside: abort
                self.route = self.rebuild_route(self.lane_index)
            return
        mandatory = self.mandatory_lane_change()
        if mandatory is not None:
            if self._gap_accepted(mandatory):
                self.target_lane_index = mandatory
            return
        if not utils.do_every(self.LANE_CHANGE_DELAY, self.timer):
            return
        self.timer = 0
        if (self.lane.length - self.s < MOBIL_LANE_END_DISTANCE or self.s < MOBIL_LANE_START_DISTANCE
                or abs(self.speed) < MOBIL_MIN_SPEED):
            return
        for side in self._road_graph.side_lanes(self.lane_index):
            if len(self.rebuild_route(side)) < len(self.route):
                continue  # the side lane cannot follow the route
            if not self._lane_blocked(side) and self._mobil(side):
                self.target_lane_index = side
                self.route = self.rebuild_route(side)
                return

    def set_goal(self, goal: LaneIndex | None, goal_lanes: frozenset[LaneIndex] | None) -> None:
        """Give the vehicle a destination lane and the lanes that reach it along successors; while it is
        on a road where its lane does not, it changes towards one that does (:meth:`mandatory_lane_change`)."""
        self.goal, self.goal_lanes = goal, goal_lanes

    def mandatory_lane_change(self) -> LaneIndex | None:
        """The adjacent lane to change to, or None: towards a lane of the road that reaches the goal when
        the current one does not (a destination that needs a lane change; a goal no lane of the road
        reaches any more is dropped), or towards a continuing lane when the current lane ends (no
        successor) while a side lane of the same road continues."""
        graph = self._road_graph
        a, b, own = self.lane_index
        count = len(graph.network.graph[a][b])
        if self.goal_lanes is not None and self.lane_index not in self.goal_lanes:
            towards = [i for i in range(count) if (a, b, i) in self.goal_lanes]
            if towards:
                nearest = min(towards, key=lambda i: (abs(i - own), i))
                return (a, b, own + (1 if nearest > own else -1))
            self.set_goal(None, None)  # missed: drive on along the route
        if graph.successors(self.lane_index):
            return None
        continuing = [i for i in range(count) if i != own and graph.successors((a, b, i))]
        if not continuing:
            return None  # the end of the road: traffic leaves here
        nearest = min(continuing, key=lambda i: (abs(i - own), i))
        return (a, b, own + (1 if nearest > own else -1))

    def _gap_accepted(self, lane_index: LaneIndex) -> bool:
        """Whether a lane change into ``lane_index`` is safe now: nobody alongside, and neither the
        vehicle behind its new leader nor its new follower behind it brakes harder than
        ``MERGE_MAX_BRAKING_IMPOSED`` (IDM with the driver's parameters)."""
        if self._lane_blocked(lane_index):
            return False
        front, rear = self.road.neighbour_vehicles(self, lane_index)
        lane = self._road_graph.lanes[lane_index]
        s = lane.local_coordinates(self.position)[0]
        kw = dict(a_max=self.COMFORT_ACC_MAX, b_comf=-self.COMFORT_ACC_MIN, s0=self.DISTANCE_WANTED,
                  time_headway=self.TIME_WANTED, delta=self.DELTA)
        if front is not None:
            gap = lane.local_coordinates(front.position)[0] - s
            if idm_acceleration(self.speed, self.desired_speed(), gap, self.speed - front.speed, **kw) \
                    < -MERGE_MAX_BRAKING_IMPOSED:
                return False
        if rear is not None:
            gap = s - lane.local_coordinates(rear.position)[0]
            v0 = getattr(rear, "target_speed", rear.speed) or rear.speed
            if idm_acceleration(rear.speed, v0, gap, rear.speed - self.speed, **kw) < -MERGE_MAX_BRAKING_IMPOSED:
                return False
        return True

    def _lane_blocked(self, lane_index: LaneIndex) -> bool:
        """Whether a vehicle on ``lane_index`` is alongside (within ``ALONGSIDE_LENGTHS`` car lengths)."""
        front, rear = self.road.neighbour_vehicles(self, lane_index)
        lane = self._road_graph.lanes[lane_index]
        s = lane.local_coordinates(self.position)[0]
        return any(v is not None and abs(lane.local_coordinates(v.position)[0] - s) < ALONGSIDE_LENGTHS * self.LENGTH
                   for v in (front, rear))

    def _mobil(self, side: LaneIndex) -> bool:
        # highway-env's MOBIL treats a route whose first lane has an explicit id as a mandatory
        # lane choice; ours always has ids and the side lane was checked to continue the route, so
        # MOBIL is asked as for a free route.
        route, self.route = self.route, None  # type: ignore[assignment]  # highway-env reads None as a free route
        try:
            return bool(self.mobil(side))
        finally:
            self.route = route

    def desired_speed(self) -> float:
        """Target speed, anticipating slower lanes ahead on the route at a comfortable deceleration."""
        graph = self._road_graph
        v0 = self.params.speed_factor * self.lane.speed_limit
        ahead = self.lane.length - self.s
        for idx in self.route[1:]:
            if ahead > SPEED_LOOKAHEAD:
                break
            limit = self.params.speed_factor * graph.lanes[idx].speed_limit
            v0 = min(v0, float(np.sqrt(limit ** 2 + 2.0 * CURVE_DECELERATION * max(ahead, 0.0))))
            ahead += graph.lengths[idx]
        return v0

    def longitudinal_acceleration(self) -> float:
        """IDM on the leader along the route, and on the stop point when yielding."""
        road: TrafficRoad = self.road  # type: ignore[assignment]
        v0 = self.desired_speed()
        self.target_speed = v0
        leader, gap = road.leader(self)
        closing = self.speed - leader.speed * np.cos(leader.heading - self.heading) if leader else 0.0
        kw = dict(a_max=self.COMFORT_ACC_MAX, b_comf=-self.COMFORT_ACC_MIN, s0=self.DISTANCE_WANTED,
                  time_headway=self.TIME_WANTED, delta=self.DELTA)
        acc = idm_acceleration(self.speed, v0, gap if leader else None, closing, **kw)
        stop_distance = self.stop_distance
        if (self.role == "bv" and self.target_lane_index == self.lane_index
                and not self._road_graph.successors(self.lane_index) and self.mandatory_lane_change()):
            end = self.lane.length - self.s - LANE_END_MARGIN  # could not merge yet: stop before the end
            stop_distance = end if stop_distance is None else min(stop_distance, end)
        if stop_distance is not None:
            virtual_gap = stop_distance - STOP_MARGIN + self.DISTANCE_WANTED
            acc = min(acc, idm_acceleration(self.speed, v0, virtual_gap, self.speed, **kw))
            # IDM brakes softly on a close stop point; make sure the vehicle stops before it.
            room = max(stop_distance - STOP_MARGIN, STOP_MIN_ROOM)
            required = self.speed ** 2 / (2.0 * room)
            if required > STOP_BRAKING_ONSET * -self.COMFORT_ACC_MIN:
                acc = min(acc, -STOP_BRAKING_FACTOR * required)
        acc = float(np.clip(acc, -self.ACC_MAX, self.ACC_MAX))
        return max(acc, -max(self.speed, 0.0) / STOP_HORIZON)  # brake to a stop, never reverse

    def act(self, action: dict | str | None = None) -> None:
        """Set the controls of a BV or the AV: lane keeping, lane changes (when enabled) and
        :meth:`longitudinal_acceleration`; a crashed vehicle brakes, and CBVs are driven from outside
        (``action`` is ignored)."""
        if self.role == "cbv":
            return  # driven from outside
        if self.crashed:
            Vehicle.act(self, {"steering": 0.0, "acceleration": -self.speed})
            return
        self.follow_road()
        if self.enable_lane_change:
            self.change_lane_policy()
        steering = float(np.clip(self.steering_control(self.target_lane_index),
                                 -self.MAX_STEERING_ANGLE, self.MAX_STEERING_ANGLE))
        Vehicle.act(self, {"steering": steering, "acceleration": self.longitudinal_acceleration()})

    def steering_control(self, target_lane_index: LaneIndex) -> float:
        """highway-env's lane-keeping controller, beyond a lane's end steering along its successor."""
        target = self._road_graph.lanes[target_lane_index]
        s, _ = target.local_coordinates(self.position)
        if s > target.length and len(self.route) > 1 and target_lane_index == self.route[0]:
            return super().steering_control(self.route[1])
        return super().steering_control(target_lane_index)
