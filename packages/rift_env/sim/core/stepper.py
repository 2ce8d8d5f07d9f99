"""The stepper: rule-based traffic of a scenario on the array core.

:class:`TrafficCore` steps the traffic of a :class:`~rift_env.sim.world.World` (the AV driven by its
rule-based planner, the BVs by IDM/MOBIL on their routes, junction right of way) with one compiled
:func:`rift_env.sim.core.kernels.step` per ``dt``, then does in Python what happens a few times per
simulated second, exactly as :meth:`World.advance` does and with the same random generator:

1. crashed vehicles leave the road (a crashed AV ends the scenario);
2. BV routes running short are extended (seeded choice at forks), BVs at the end of the road leave;
3. a new BV enters at a free entrance while fewer than ``num_vehicles`` are on the road;
4. the scenario ends at the time limit, when the AV reaches its goal or is blocked.

Built with :meth:`TrafficCore.from_world` from a world just reset (or at any step), it continues that
world's episode: stepping both gives the same traffic (``tests/rift_env/test_traffic_core.py`` states
the tolerances). CBV selection and externally driven vehicles are not part of this stepper yet (see
``docs/performance.md``).
"""

from __future__ import annotations

import copy
import weakref
from dataclasses import dataclass, field

import numpy as np

from rift_env.config import EnvConfig
from rift_env.scenario.base import Scenario
from rift_env.sim.core import kernels
from rift_env.sim.core.lanes import P_LENGTH, P_SPEED_LIMIT, CompiledLanes, compile_lanes
from rift_env.sim.core.rules import GoalTables, JunctionTables, compile_goals, compile_junctions
from rift_env.sim.core.state import (
    F_ACC,
    F_DELTA,
    F_HEADING,
    F_POLITENESS,
    F_R,
    F_S,
    F_SPEED,
    F_SPEED_FACTOR,
    F_STEER,
    F_STOP,
    F_TARGET_SPEED,
    F_TIME_HEADWAY,
    F_TIMER,
    F_X,
    F_Y,
    I_CRASHED,
    I_EXTERNAL,
    I_GOAL,
    I_HOLDER,
    I_ID,
    I_LANE,
    I_LANE_CHANGE,
    I_REQUEST,
    I_REQUEST_STEP,
    I_ROLE,
    I_ROUTE_LEN,
    I_TARGET,
    ROLE_AV,
    ROLE_BV,
    ROLES,
    TrafficState,
)
from rift_env.sim.junction import JunctionManager
from rift_env.sim.vehicles import DriverParams
from rift_env.sim.world import AV_GOAL_TOLERANCE, AV_ID, ROUTE_EXTENSION

ROUTE_CAPACITY = 64  # initial route capacity (lanes); grown when a route needs more


@dataclass(frozen=True)
class CompiledNetwork:
    """Everything the kernels read about a scenario's road, compiled once per lane graph."""

    lanes: CompiledLanes
    junctions: JunctionTables
    goals: GoalTables

    def kernel_args(self) -> tuple:
        """The arrays of :func:`rift_env.sim.core.kernels.step` after the state, in its order."""
        la, ju, go = self.lanes, self.junctions, self.goals
        return (la.params, la.poses, la.widths, la.road, la.road_first, la.road_index, la.road_count,
                la.succ_ptr, la.succ, la.pred_ptr, la.pred, ju.reserved, ju.mutual_ptr, ju.mutual, ju.minors_ptr,
                ju.minors, ju.yields_ptr, ju.yields, ju.zones, go.reach, go.route_ptr, go.route_len, go.routes)


_NETWORKS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def compile_network(scenario: Scenario) -> CompiledNetwork:
    """The compiled road of a scenario (cached per lane graph)."""
    cached = _NETWORKS.get(scenario.graph)
    if cached is None:
        lanes = compile_lanes(scenario.graph)
        cached = CompiledNetwork(lanes, compile_junctions(JunctionManager(scenario.graph), lanes),
                                 compile_goals(scenario, lanes))
        _NETWORKS[scenario.graph] = cached
    return cached


@dataclass
class CoreEvents:
    """What happened in one :meth:`TrafficCore.advance` (vehicle ids)."""

    collisions: list[tuple[int, int]] = field(default_factory=list)
    entered: list[int] = field(default_factory=list)
    left: list[int] = field(default_factory=list)
    scenario_over: bool = False
    end_reason: str | None = None


class TrafficCore:
    """Rule-based traffic of one scenario on arrays (see the module docstring)."""

    def __init__(self, config: EnvConfig, scenario: Scenario, capacity: int | None = None) -> None:
        self.config = config
        self.scenario = scenario
        self.graph = scenario.graph
        self.net = compile_network(scenario)
        self._args = self.net.kernel_args()
        capacity = capacity or config.num_vehicles + 8
        self.state = TrafficState.empty(capacity, ROUTE_CAPACITY)
        self.n = 0
        self.rng = np.random.default_rng(0)
        self.step_count = 0
        self.next_id = 0
        self.av_blocked_s = 0.0
        self.scenario_over = False
        self.end_reason: str | None = None
        la = self.net.lanes
        self._succ_count = np.diff(la.succ_ptr)
        self._lengths = la.params[:, P_LENGTH].copy()
        self._entrances = [la.ids[idx] for idx in scenario.entrance_lanes]

    # --- building -------------------------------------------------------------------------------------
    @classmethod
    def from_world(cls, world) -> TrafficCore:
        """The traffic of ``world`` (a :class:`~rift_env.sim.world.World`) as it is now, with a copy of
        its random generator, junction reservations and counters; the world is not changed."""
        if world.cbvs or world.av_external:
            raise ValueError("the traffic core steps rule-based traffic only (no CBVs, no external AV) so far")
        core = cls(world.config, world.scenario, capacity=max(len(world.road.vehicles), world.config.num_vehicles) + 8)
        ids = core.net.lanes.ids
        for v in world.road.vehicles:
            route = [ids[idx] for idx in v.route]
            core._ensure(core.n + 1, len(route))
            k = core.n
            f, i = core.state.f, core.state.i
            f[F_X, k], f[F_Y, k] = v.position
            f[F_HEADING, k], f[F_SPEED, k] = v.heading, v.speed
            f[F_S, k], f[F_R, k] = v.s, v.lateral
            f[F_TARGET_SPEED, k], f[F_TIMER, k] = v.target_speed, v.timer
            f[F_STOP, k] = np.nan if v.stop_distance is None else v.stop_distance
            f[F_ACC, k], f[F_STEER, k] = float(v.action["acceleration"]), float(v.action["steering"])
            f[F_SPEED_FACTOR, k], f[F_TIME_HEADWAY, k] = v.params.speed_factor, v.TIME_WANTED
            f[F_POLITENESS, k], f[F_DELTA, k] = v.POLITENESS, v.DELTA
            i[I_ID, k], i[I_ROLE, k] = v.vehicle_id, ROLES[v.role]
            i[I_LANE, k], i[I_TARGET, k] = ids[v.lane_index], ids[v.target_lane_index]
            i[I_ROUTE_LEN, k] = len(route)
            core.state.route[k, :len(route)] = route
            i[I_GOAL, k] = ids[v.goal] if v.goal is not None else -1
            i[I_CRASHED, k], i[I_LANE_CHANGE, k] = int(v.crashed), int(v.enable_lane_change)
            i[I_HOLDER, k] = ids[world.junction.holders[v.vehicle_id]] if v.vehicle_id in world.junction.holders else -1
            request = world.junction.requests.get(v.vehicle_id)
            i[I_REQUEST, k] = ids[request.lane] if request is not None else -1
            i[I_REQUEST_STEP, k] = request.since_step if request is not None else -1
            i[I_EXTERNAL, k] = 0
            core.n += 1
        core.rng = copy.deepcopy(world.rng)
        core.step_count, core.next_id = world.step_count, world._next_id
        core.av_blocked_s, core.scenario_over, core.end_reason = world.av_blocked_s, world.scenario_over, world.end_reason
        return core

    def _ensure(self, capacity: int, route_capacity: int) -> None:
        if capacity > self.state.capacity or route_capacity > self.state.route_capacity:
            self.state = self.state.grown(max(capacity, 2 * self.state.capacity),
                                          max(route_capacity, self.state.route_capacity))

    # --- queries --------------------------------------------------------------------------------------
    @property
    def time_s(self) -> float:
        return self.step_count * self.config.dt

    @property
    def ids(self) -> np.ndarray:
        return self.state.i[I_ID, :self.n]

    def column(self, vehicle_id: int) -> int:
        hits = np.flatnonzero(self.ids == vehicle_id)
        if not hits.size:
            raise KeyError(vehicle_id)
        return int(hits[0])

    def snapshot(self) -> dict[int, tuple]:
        """Vehicle id -> ``(x, y, heading, speed, lane index)`` of every vehicle on the road."""
        f, i, lanes = self.state.f, self.state.i, self.net.lanes.indices
        return {int(i[I_ID, k]): (f[F_X, k], f[F_Y, k], f[F_HEADING, k], f[F_SPEED, k], lanes[i[I_LANE, k]])
                for k in range(self.n)}

    def route_lanes(self, vehicle_id: int) -> list:
        k = self.column(vehicle_id)
        return [self.net.lanes.indices[j] for j in self.state.lane_route(k)]

    # --- stepping -------------------------------------------------------------------------------------
    def advance(self) -> CoreEvents:
        """One simulation step of ``config.dt`` (see the module docstring)."""
        if self.scenario_over:
            raise RuntimeError("the scenario is over; build a new core")
        st = self.state
        pairs, remaining = kernels.step(self.n, self.step_count, self.config.dt, st.f, st.i, st.route, *self._args)
        events = CoreEvents()
        self.step_count += 1
        if pairs.shape[0]:
            self._handle_collisions(pairs, events)
            remaining = _route_remaining(self)
        self._maintain_traffic(remaining, events)
        self._check_end(events)
        events.scenario_over, events.end_reason = self.scenario_over, self.end_reason
        return events

    def _handle_collisions(self, pairs: np.ndarray, events: CoreEvents) -> None:
        ids = self.ids
        crashed = set()
        for a, b in pairs:
            events.collisions.append((int(ids[a]), int(ids[b])))
            crashed |= {int(ids[a]), int(ids[b])}
        if AV_ID in crashed:
            self.scenario_over, self.end_reason = True, "av_collision"
        keep = ~np.isin(ids, np.array(sorted(crashed - {AV_ID}), dtype=np.int64))
        events.left.extend(sorted(crashed - {AV_ID}))
        self.n = self.state.compact(self.n, keep)

    def _maintain_traffic(self, remaining: np.ndarray, events: CoreEvents) -> None:
        st, n = self.state, self.n
        f, i = st.f, st.i
        bv = i[I_ROLE, :n] == ROLE_BV
        last = st.route[np.arange(n), i[I_ROUTE_LEN, :n] - 1]
        extend = np.flatnonzero(bv & (remaining < ROUTE_EXTENSION) & (self._succ_count[last] > 0))
        if extend.size:
            lanes = self.net.lanes
            for k in extend:  # in road order: the seeded choices at forks come in the world's order
                route = [lanes.indices[j] for j in st.lane_route(k)]
                route = self.graph.extend_route(route, float(f[F_S, k]), ROUTE_EXTENSION * 2, self.rng)
                self._ensure(self.state.capacity, len(route))
                st = self.state
                st.route[k, :len(route)] = [lanes.ids[idx] for idx in route]
                i = st.i
                i[I_ROUTE_LEN, k] = len(route)
            f = st.f
        lane = i[I_LANE, :n]
        leave = bv & (self._succ_count[lane] == 0) & (f[F_S, :n] > self._lengths[lane] - 1.0)
        if leave.any():
            events.left.extend(int(x) for x in i[I_ID, :n][leave])
            self.n = st.compact(n, ~leave)
        self._spawn_at_entrance(events)

    def _spawn_at_entrance(self, events: CoreEvents) -> None:
        cfg, n, st = self.config, self.n, self.state
        background = n - int(np.count_nonzero(st.i[I_ROLE, :n] == ROLE_AV))
        if background >= cfg.num_vehicles:
            return
        near = st.f[F_S, :n] < cfg.spawn_min_gap
        taken = set(st.i[I_LANE, :n][near].tolist())
        free = [lane for lane in self._entrances if lane not in taken]
        if not free:
            return
        rng = self.rng
        lane = free[int(rng.integers(len(free)))]
        params = DriverParams(speed_factor=float(rng.uniform(*cfg.bv_speed_factor)),
                              time_headway=float(rng.uniform(*cfg.bv_time_headway)),
                              politeness=float(rng.uniform(*cfg.bv_politeness)),
                              delta=float(rng.uniform(3.5, 4.5)))
        limit = float(self.net.lanes.params[lane, P_SPEED_LIMIT])
        speed = 0.8 * params.speed_factor * limit
        index = self.net.lanes.indices[lane]
        plan = self.scenario.bv_plan(index, rng)
        if self.next_id >= cfg.max_vehicle_ids:
            return
        self.add_vehicle(plan.lanes, 0.0, speed, "bv", params, goal=plan.goal)
        events.entered.append(self.next_id - 1)

    def add_vehicle(self, route: list, s: float, speed: float, role: str, params: DriverParams,
                    goal=None) -> int:
        """Put a vehicle on ``route[0]`` at ``s`` as :class:`~rift_env.sim.vehicles.RouteVehicle` does;
        returns its id."""
        ids = self.net.lanes.ids
        lane_ids = [ids[idx] for idx in route]
        self._ensure(self.n + 1, len(lane_ids))
        lane = self.graph.lanes[route[0]]
        f, i, k = self.state.f, self.state.i, self.n
        vid = self.next_id
        f[:, k] = 0.0
        f[F_X, k], f[F_Y, k] = lane.position(s, 0.0)
        f[F_HEADING, k], f[F_SPEED, k] = lane.heading_at(s), speed
        f[F_S, k], f[F_R, k] = float(s), 0.0
        f[F_TARGET_SPEED, k] = params.speed_factor * lane.speed_limit
        f[F_TIMER, k] = (vid * 0.37) % kernels.LANE_CHANGE_DELAY
        f[F_STOP, k] = np.nan
        f[F_SPEED_FACTOR, k], f[F_TIME_HEADWAY, k] = params.speed_factor, params.time_headway
        f[F_POLITENESS, k], f[F_DELTA, k] = params.politeness, params.delta
        i[:, k] = -1
        i[I_ID, k], i[I_ROLE, k] = vid, ROLES[role]
        i[I_LANE, k] = i[I_TARGET, k] = lane_ids[0]
        i[I_ROUTE_LEN, k] = len(lane_ids)
        self.state.route[k, :] = -1
        self.state.route[k, :len(lane_ids)] = lane_ids
        i[I_GOAL, k] = ids[goal] if goal is not None else -1
        i[I_CRASHED, k], i[I_LANE_CHANGE, k], i[I_EXTERNAL, k] = 0, int(role == "bv"), 0
        self.n += 1
        self.next_id += 1
        return vid

    def _check_end(self, events: CoreEvents) -> None:
        if self.scenario_over:
            return
        cfg = self.config
        k = 0 if self.n and self.state.i[I_ID, 0] == AV_ID else self.column(AV_ID)  # the AV entered first
        speed = self.state.f[F_SPEED, k]
        self.av_blocked_s = self.av_blocked_s + cfg.dt if abs(speed) < cfg.blocked_speed else 0.0
        route = self.state.lane_route(k)
        remaining = self._lengths[route[0]] - self.state.f[F_S, k] + sum(float(self._lengths[j]) for j in route[1:])
        if remaining < AV_GOAL_TOLERANCE:
            self.scenario_over, self.end_reason = True, "av_goal"
        elif self.av_blocked_s > cfg.blocked_duration_s + 1e-9:
            self.scenario_over, self.end_reason = True, "av_blocked"
        elif self.step_count >= cfg.episode_steps:
            self.scenario_over, self.end_reason = True, "time_limit"


def _route_remaining(core: TrafficCore) -> np.ndarray:
    """Distance from each vehicle to the end of its route [m] ``(n,)``."""
    st, n = core.state, core.n
    out = np.empty(n)
    for k in range(n):
        route = st.lane_route(k)
        out[k] = core._lengths[route[0]] - st.f[F_S, k] + sum(float(core._lengths[j]) for j in route[1:])
    return out
