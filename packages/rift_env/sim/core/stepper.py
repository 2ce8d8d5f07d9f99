"""The stepper: a scenario's closed-loop traffic on the array core.

:class:`TrafficCore` steps the traffic of a :class:`~rift_env.sim.world.World` (the AV driven by its
rule-based planner or from outside, the BVs by IDM/MOBIL on their routes, junction right of way, the
CBVs from the controls given each step) with one compiled :func:`rift_env.sim.core.kernels.step` per
``dt``, then does in Python what happens a few times per simulated second, exactly as
:meth:`World.advance` does and with the same random generator, in the same order:

1. the CBVs released last step as crashed leave the road (:meth:`TrafficCore.flush_removals`);
2. after the kernel step, a CBV whose route no longer ends on its goal road (it took another branch of
   a fork, changed onto a lane that does not reach it) gets a new route from its lane;
3. crashed BVs leave the road, crashed CBVs are released (``"collision"``) and kept until the next
   step so that their final state can be observed; a crashed AV ends the scenario (with
   ``config.episode.end_on_av_collision`` False its crash flag is cleared and it drives on);
4. CBVs at the end of their route are handed back to the rule-based driver (``"route_end"``); a CBV far
   off its lane stays a CBV (its off-road steps count);
5. BV routes running short are extended (seeded choice at forks), BVs at the end of the road leave;
   a new BV enters at a free entrance while fewer than ``num_vehicles`` are on the road;
6. the scenario ends at the time limit, when the AV reaches its goal or is blocked;
7. every ``cbv_selection_interval`` steps after the warm-up, new CBVs are selected with
   :func:`rift_env.cbv.selection.select_cbvs` (the world's candidates, read from the arrays).

Built with :meth:`TrafficCore.from_world` from a world just reset (or at any step, CBVs included), it
continues that world's episode: stepping both with the same controls gives the same traffic
(``tests/rift_env/test_traffic_core.py`` states the tolerances). A world with ``traffic_backend="compiled"``
steps its episode on a core and mirrors the arrays into its vehicle objects after every step.
"""

from __future__ import annotations

import copy
import weakref
from collections.abc import Mapping
from dataclasses import dataclass, field, replace

import numpy as np

from rift_env.cbv.selection import CBVCandidate, CBVSelection, interaction_point_arrays, select_cbvs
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
    ROLE_CBV,
    ROLES,
    TrafficState,
)
from rift_env.sim.junction import JunctionManager
from rift_env.sim.kinematics import MAX_SPEED, MIN_SPEED
from rift_env.sim.vehicles import LANE_CHANGE_TIMER_PHASE, DriverParams
from rift_env.sim.world import (
    AV_ID,
    CBV_ROUTE_END_TOLERANCE,
    ROUTE_EXTENSION,
    draw_driver_params,
    scenario_end,
)

ROUTE_CAPACITY = 64  # initial route capacity (lanes); grown when a route needs more
SPARE_CAPACITY = 8  # vehicle columns allocated beyond the road's vehicles; grown when more are needed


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


@dataclass(frozen=True)
class CBVRecord:
    """A CBV of the core: why and when it was selected, and the road where its route ends (None: where
    it ends at its next step), as :class:`rift_env.sim.world.CBVState` keeps them."""

    vehicle_id: int
    selection: CBVSelection
    selected_step: int
    goal_road: tuple[str, str] | None = None


@dataclass
class CoreEvents:
    """What happened in one :meth:`TrafficCore.advance` (vehicle ids).

    Attributes:
        collisions: id pairs whose boxes overlapped this step, in road order.
        entered: BVs that entered the road.
        left: vehicles taken off the road (crashed BVs, BVs at the end of the road, the CBVs released
            as crashed at the previous step), in the order they were taken off.
        new_cbvs: ids selected as CBVs this step.
        released: CBV id -> reason ("collision", "route_end").
        rerouted: CBVs that left their route and got a new one.
        scenario_over, end_reason: as :class:`rift_env.sim.world.StepEvents`.
    """

    collisions: list[tuple[int, int]] = field(default_factory=list)
    entered: list[int] = field(default_factory=list)
    left: list[int] = field(default_factory=list)
    new_cbvs: list[int] = field(default_factory=list)
    released: dict[int, str] = field(default_factory=dict)
    rerouted: list[int] = field(default_factory=list)
    scenario_over: bool = False
    end_reason: str | None = None


def _check_control(what: str, control) -> tuple[float, float]:
    try:
        acc, steer = control
        return float(acc), float(steer)
    except (TypeError, ValueError):
        raise ValueError(f"the control of {what} must be a pair (acceleration [m/s2], steering [rad]), "
                         f"got {control!r}") from None


class TrafficCore:
    """The closed-loop traffic of one scenario on arrays (see the module docstring)."""

    def __init__(self, config: EnvConfig, scenario: Scenario, capacity: int | None = None) -> None:
        self.config = config
        self.scenario = scenario
        self.graph = scenario.graph
        self.net = compile_network(scenario)
        self._args = self.net.kernel_args()
        capacity = capacity or config.traffic.num_vehicles + SPARE_CAPACITY
        self.state = TrafficState.empty(capacity, ROUTE_CAPACITY)
        self.n = 0
        self.rng = np.random.default_rng(0)
        self.step_count = 0
        self.next_id = 0
        self.av_blocked_s = 0.0
        self.scenario_over = False
        self.end_reason: str | None = None
        self.cbvs: dict[int, CBVRecord] = {}
        """The current CBVs, in the order they were selected."""
        self.ever_cbv: set[int] = set()
        self.leaving: list[int] = []
        """CBVs released this step as crashed: still on the road (observable), no longer part of
        the traffic; they leave at the start of the next step."""
        self.av_external = False
        """Whether the AV was driven from outside at the last step."""
        la = self.net.lanes
        self._succ_count = np.diff(la.succ_ptr)
        self._lengths = la.params[:, P_LENGTH].copy()
        self._entrances = [la.ids[idx] for idx in scenario.entrance_lanes]

    # --- building -------------------------------------------------------------------------------------
    @classmethod
    def from_world(cls, world, copy_rng: bool = True) -> TrafficCore:
        """The traffic of ``world`` (a :class:`~rift_env.sim.world.World`) as it is now, CBVs included, with
        its random generator (a copy, or the world's own object with ``copy_rng=False``), junction
        reservations and counters; the world is not changed."""
        core = cls(world.config, world.scenario,
                   capacity=max(len(world.road.vehicles), world.config.traffic.num_vehicles) + SPARE_CAPACITY)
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
            core.state.route[k, :] = -1
            core.state.route[k, :len(route)] = route
            i[I_GOAL, k] = ids[v.goal] if v.goal is not None else -1
            i[I_CRASHED, k], i[I_LANE_CHANGE, k] = int(v.crashed), int(v.enable_lane_change)
            i[I_HOLDER, k] = ids[world.junction.holders[v.vehicle_id]] if v.vehicle_id in world.junction.holders else -1
            request = world.junction.requests.get(v.vehicle_id)
            i[I_REQUEST, k] = ids[request.lane] if request is not None else -1
            i[I_REQUEST_STEP, k] = request.since_step if request is not None else -1
            i[I_EXTERNAL, k] = 0
            core.n += 1
        core.rng = copy.deepcopy(world.rng) if copy_rng else world.rng
        core.step_count, core.next_id = world.step_count, world._next_id
        core.av_blocked_s, core.scenario_over, core.end_reason = world.av_blocked_s, world.scenario_over, world.end_reason
        core.cbvs = {vid: CBVRecord(vid, s.selection, s.selected_step, s.goal_road) for vid, s in world.cbvs.items()}
        core.ever_cbv = set(world.ever_cbv)
        core.leaving = [vid for vid in world._to_remove if vid in world.vehicles]
        core.av_external = world.av_external
        return core

    def _ensure(self, capacity: int, route_capacity: int) -> None:
        if capacity > self.state.capacity or route_capacity > self.state.route_capacity:
            self.state = self.state.grown(max(capacity, 2 * self.state.capacity),
                                          max(route_capacity, self.state.route_capacity))

    # --- queries --------------------------------------------------------------------------------------
    @property
    def time_s(self) -> float:
        """Simulated time [s]."""
        return self.step_count * self.config.episode.dt

    @property
    def ids(self) -> np.ndarray:
        """``(n,)`` vehicle ids of the occupied columns."""
        return self.state.i[I_ID, :self.n]

    def column(self, vehicle_id: int) -> int:
        """The column of a vehicle.

        Raises:
            KeyError: the vehicle is not on the road.
        """
        hits = np.flatnonzero(self.ids == vehicle_id)
        if not hits.size:
            raise KeyError(vehicle_id)
        return int(hits[0])

    def columns(self) -> dict[int, int]:
        """Vehicle id -> column of every vehicle on the road."""
        return {vid: k for k, vid in enumerate(self.ids.tolist())}

    def snapshot(self) -> dict[int, tuple]:
        """Vehicle id -> ``(x, y, heading, speed, lane index)`` of every vehicle on the road."""
        f, i, lanes = self.state.f, self.state.i, self.net.lanes.indices
        return {int(i[I_ID, k]): (f[F_X, k], f[F_Y, k], f[F_HEADING, k], f[F_SPEED, k], lanes[i[I_LANE, k]])
                for k in range(self.n)}

    def route_lanes(self, vehicle_id: int) -> list:
        """The lane indices of a vehicle's remaining route, from its current lane on."""
        k = self.column(vehicle_id)
        return [self.net.lanes.indices[j] for j in self.state.lane_route(k)]

    def route_remaining(self, k: int) -> float:
        """Distance from vehicle column ``k`` to the end of its route [m], summed as
        :meth:`rift_env.sim.vehicles.RouteVehicle.route_remaining` sums it."""
        route = self.state.lane_route(k)
        return float(self._lengths[route[0]] - self.state.f[F_S, k] + sum(float(self._lengths[j]) for j in route[1:]))

    # --- stepping -------------------------------------------------------------------------------------
    def flush_removals(self, events: CoreEvents | None = None) -> list[int]:
        """Take the CBVs released as crashed off the road (:attr:`leaving`); returns their ids."""
        gone = self.leaving
        self.leaving = []
        if gone:
            keep = ~np.isin(self.ids, np.array(gone, dtype=np.int64))
            self.n = self.state.compact(self.n, keep)
            if events is not None:
                events.left.extend(gone)
        return gone

    def advance(self, cbv_controls: Mapping[int, tuple[float, float]] | None = None,
                av_control: tuple[float, float] | None = None) -> CoreEvents:
        """One simulation step of ``config.episode.dt`` (see the module docstring).

        Args:
            cbv_controls: acceleration [m/s2] and steering [rad] of every current CBV (other ids are
                ignored, as by :meth:`rift_env.sim.world.World.advance`).
            av_control: acceleration and steering of the AV, or None for its rule-based planner.

        Raises:
            RuntimeError: after the end of the scenario.
            ValueError: for a CBV without a control or a control that is not a pair of numbers.
        """
        if self.scenario_over:
            raise RuntimeError("the scenario is over; build a new core")
        cbv_controls = cbv_controls or {}
        missing = sorted(set(self.cbvs) - set(cbv_controls))
        if missing:
            raise ValueError(f"no control given for CBV(s) {missing}")
        controls = {vid: _check_control(f"CBV {vid}", cbv_controls[vid]) for vid in self.cbvs}
        av = _check_control("the AV", av_control) if av_control is not None else None
        events = CoreEvents()
        self.flush_removals(events)
        st = self.state
        f, i, n = st.f, st.i, self.n
        i[I_EXTERNAL, :n] = 0
        columns = self.columns() if self.cbvs or av is not None else {}
        for vid, record in self.cbvs.items():
            k = columns[vid]
            f[F_ACC, k], f[F_STEER, k] = controls[vid]
            i[I_EXTERNAL, k] = 1
            if record.goal_road is None:  # the road where its route ends now, before the step
                self.cbvs[vid] = replace(record, goal_road=self.net.lanes.indices[st.route[k, i[I_ROUTE_LEN, k] - 1]][:2])
        self.av_external = av is not None
        if av is not None:
            k = columns[AV_ID]
            f[F_ACC, k], f[F_STEER, k] = av
            i[I_EXTERNAL, k] = 1
        speed = f[F_SPEED, :n].copy()
        pairs, remaining = kernels.step(n, self.step_count, self.config.episode.dt, st.f, st.i, st.route, *self._args)
        self._limit_recorded_acceleration(speed)
        self.step_count += 1
        if self.cbvs:
            self._reroute_cbvs(columns, events)
        if pairs.shape[0]:
            remaining = self._handle_collisions(pairs, remaining, events)
        if self.cbvs:
            self._release_cbvs(events)
        self._maintain_traffic(remaining, events)
        self._check_end(events)
        cbv = self.config.cbv
        if (self.step_count % cbv.cbv_selection_interval == 0 and self.time_s >= cbv.cbv_warmup_s - 1e-9
                and len(self.cbvs) < cbv.max_cbvs and not self.scenario_over):
            events.new_cbvs = self.select_new_cbvs()
        events.scenario_over, events.end_reason = self.scenario_over, self.end_reason
        return events

    def _limit_recorded_acceleration(self, speed: np.ndarray) -> None:
        """The acceleration of the vehicles that highway-env steps, as its ``clip_actions`` leaves it (the
        kernel limits it inside the bicycle model only; a CBV keeps its given control, as in the world).

        Args:
            speed: ``(n,)`` speeds before the step [m/s].
        """
        fast = np.flatnonzero(((speed > MAX_SPEED) | (speed < MIN_SPEED)) & (self.state.i[I_ROLE, :self.n] != ROLE_CBV))
        f = self.state.f
        for k in fast:
            if speed[k] > MAX_SPEED:
                f[F_ACC, k] = min(f[F_ACC, k], MAX_SPEED - speed[k])
            else:
                f[F_ACC, k] = max(f[F_ACC, k], MIN_SPEED - speed[k])

    def _reroute_cbvs(self, columns: dict[int, int], events: CoreEvents) -> None:
        """``World._step_cbvs``: a CBV whose route stopped ending on its goal road gets a new route."""
        st, lanes = self.state, self.net.lanes
        for vid, record in list(self.cbvs.items()):
            k = columns[vid]
            last = lanes.indices[st.route[k, st.i[I_ROUTE_LEN, k] - 1]]
            if last[:2] == record.goal_road:
                continue
            route = [lanes.indices[j] for j in st.lane_route(k)]
            route = self.graph.extend_route(route, float(st.f[F_S, k]), self.config.cbv.cbv_route_length, self.rng)
            self._set_route(k, route)
            self.cbvs[vid] = replace(record, goal_road=route[-1][:2])
            events.rerouted.append(vid)

    def _set_route(self, k: int | np.integer, route: list) -> None:
        ids = self.net.lanes.ids
        self._ensure(self.state.capacity, len(route))
        st = self.state
        st.route[k, :] = -1
        st.route[k, :len(route)] = [ids[idx] for idx in route]
        st.i[I_ROUTE_LEN, k] = len(route)

    def _handle_collisions(self, pairs: np.ndarray, remaining: np.ndarray, events: CoreEvents) -> np.ndarray:
        ids = self.ids
        crashed = set()
        for a, b in pairs:
            events.collisions.append((int(ids[a]), int(ids[b])))
            crashed |= {int(ids[a]), int(ids[b])}
        if AV_ID in crashed:
            if self.config.episode.end_on_av_collision:
                self.scenario_over, self.end_reason = True, "av_collision"
            else:  # World._handle_collisions: the AV drives on; the other vehicle leaves the road below
                self.state.i[I_CRASHED, self.column(AV_ID)] = 0
        removed = []
        for vid in sorted(crashed - {AV_ID}):
            if vid in self.cbvs:  # kept until the next step so that its agent reads its final state
                events.released[vid] = "collision"
                del self.cbvs[vid]
                self.leaving.append(vid)
            else:
                removed.append(vid)
        if not removed:
            return remaining
        keep = ~np.isin(ids, np.array(removed, dtype=np.int64))
        events.left.extend(removed)
        self.n = self.state.compact(self.n, keep)
        return remaining[keep]

    def _release_cbvs(self, events: CoreEvents) -> None:
        """``World._release_cbvs``: CBVs at their route's end go back to the rule-based driver (one far off
        its lane is not released)."""
        columns = self.columns()
        st = self.state
        for vid in list(self.cbvs):
            k = columns[vid]
            if self.route_remaining(k) < CBV_ROUTE_END_TOLERANCE:
                events.released[vid] = "route_end"
                del self.cbvs[vid]
                i = st.i
                i[I_ROLE, k], i[I_LANE_CHANGE, k], i[I_TARGET, k] = ROLE_BV, 1, i[I_LANE, k]
                lane = self.net.lanes.indices[i[I_LANE, k]]
                self._set_route(k, self.graph.extend_route([lane], float(st.f[F_S, k]), ROUTE_EXTENSION, self.rng))
                st = self.state

    def _maintain_traffic(self, remaining: np.ndarray, events: CoreEvents) -> None:
        st, n = self.state, self.n
        f, i = st.f, st.i
        bv = i[I_ROLE, :n] == ROLE_BV
        skip = self.leaving + list(events.released)
        if skip:
            bv &= ~np.isin(i[I_ID, :n], np.array(skip, dtype=np.int64))
        last = st.route[np.arange(n), i[I_ROUTE_LEN, :n] - 1]
        extend = np.flatnonzero(bv & (remaining < ROUTE_EXTENSION) & (self._succ_count[last] > 0))
        if extend.size:
            lanes = self.net.lanes
            for k in extend:  # in road order: the seeded choices at forks come in the world's order
                route = [lanes.indices[j] for j in st.lane_route(k)]
                self._set_route(k, self.graph.extend_route(route, float(f[F_S, k]), ROUTE_EXTENSION * 2, self.rng))
                st = self.state
            f, i = st.f, st.i
        lane = i[I_LANE, :n]
        leave = bv & (self._succ_count[lane] == 0) & (f[F_S, :n] > self._lengths[lane] - 1.0)
        if leave.any():
            events.left.extend(int(x) for x in i[I_ID, :n][leave])
            self.n = st.compact(n, ~leave)
        self._spawn_at_entrance(events)

    def _spawn_at_entrance(self, events: CoreEvents) -> None:
        traffic, n, st = self.config.traffic, self.n, self.state
        background = n - int(np.count_nonzero(st.i[I_ROLE, :n] == ROLE_AV))
        if background >= traffic.num_vehicles:
            return
        near = st.f[F_S, :n] < traffic.spawn_min_gap
        taken = set(st.i[I_LANE, :n][near].tolist())
        free = [lane for lane in self._entrances if lane not in taken]
        if not free:
            return
        rng = self.rng
        lane = free[int(rng.integers(len(free)))]
        params = draw_driver_params(rng, traffic)
        limit = float(self.net.lanes.params[lane, P_SPEED_LIMIT])
        speed = traffic.entrance_speed_factor * params.speed_factor * limit
        index = self.net.lanes.indices[lane]
        plan = self.scenario.bv_plan(index, rng)
        if self.next_id >= traffic.max_vehicle_ids:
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
        f[F_TIMER, k] = (vid * LANE_CHANGE_TIMER_PHASE) % kernels.LANE_CHANGE_DELAY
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
        k = 0 if self.n and self.state.i[I_ID, 0] == AV_ID else self.column(AV_ID)  # the AV entered first
        self.av_blocked_s, reason = scenario_end(self.config, self.av_blocked_s, self.state.f[F_SPEED, k],
                                                 self.route_remaining(k), self.step_count)
        if reason is not None:
            self.scenario_over, self.end_reason = True, reason

    # --- CBV selection ----------------------------------------------------------------------------------
    def cbv_candidates(self) -> list[CBVCandidate]:
        """``World.cbv_candidates``: BVs at ``cbv_distance_range`` from the AV that are not and never were
        CBVs (nor crashed or leaving), in road order."""
        low, high = self.config.cbv.cbv_distance_range
        st, n, lanes = self.state, self.n, self.net.lanes
        f, i = st.f, st.i
        k_av = self.column(AV_ID)
        pos = np.stack([f[F_X, :n], f[F_Y, :n]], axis=1)
        dist = np.linalg.norm(pos - pos[k_av], axis=1)
        ok = (i[I_ROLE, :n] == ROLE_BV) & (i[I_CRASHED, :n] == 0) & (dist >= low) & (dist <= high)
        out = []
        for k in np.flatnonzero(ok):
            vid = int(i[I_ID, k])
            if vid in self.ever_cbv or vid in self.leaving:
                continue
            lane = int(i[I_LANE, k])
            s = min(max(float(f[F_S, k]), 0.0), float(self._lengths[lane]))
            out.append(CBVCandidate(vid, lanes.indices[lane], s,
                                    pos[k].copy(), float(f[F_HEADING, k])))
        return out

    def select_new_cbvs(self) -> list[int]:
        """``World.select_new_cbvs``: run the selection and turn the best candidates into CBVs, up to
        ``max_cbvs``; returns their ids."""
        cbv = self.config.cbv
        room = cbv.max_cbvs - len(self.cbvs)
        candidates = self.cbv_candidates()
        if room <= 0 or not candidates:
            return []
        st, lanes = self.state, self.net.lanes
        k_av = self.column(AV_ID)
        av_lane = int(st.i[I_LANE, k_av])
        av_position = np.array([st.f[F_X, k_av], st.f[F_Y, k_av]])
        points = interaction_point_arrays(self.graph, self.route_lanes(AV_ID),
                                          float(np.clip(st.f[F_S, k_av], 0.0, self._lengths[av_lane])),
                                          cbv.interaction_horizon, cbv.interaction_spacing)
        selections = select_cbvs(self.graph, av_position, points, candidates, delta=cbv.delta,
                                 max_distance=cbv.interaction_max_distance, cone_deg=cbv.interaction_cone_deg,
                                 route_length=cbv.cbv_route_length, rng=self.rng, limit=room)
        new = []
        columns = self.columns()
        for sel in selections:
            k = columns[sel.vehicle_id]
            i = self.state.i
            lane = lanes.indices[i[I_LANE, k]]
            route = list(sel.route) if sel.route[0] == lane else [lane] + list(sel.route)
            if sel.route[0] != lane and sel.route[0][:2] == lane[:2]:
                route = list(sel.route)  # starts on the side lane the A* path chose
            i[I_ROLE, k], i[I_GOAL, k], i[I_LANE_CHANGE, k] = ROLE_CBV, -1, 0
            self._set_route(k, route)
            self.state.f[F_STOP, k] = np.nan
            self.cbvs[sel.vehicle_id] = CBVRecord(sel.vehicle_id, sel, self.step_count, goal_road=route[-1][:2])
            self.ever_cbv.add(sel.vehicle_id)
            new.append(sel.vehicle_id)
        return new


def _route_remaining(core: TrafficCore) -> np.ndarray:
    """Distance from each vehicle to the end of its route [m] ``(n,)``."""
    return np.array([core.route_remaining(k) for k in range(core.n)])
