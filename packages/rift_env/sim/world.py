"""The closed-loop world: one AV, rule-based BVs and externally driven CBVs on a scenario's road.

:class:`World` owns the highway-env road and the episode's bookkeeping (time, vehicle ids, history,
CBVs and their selection data, episode end). One :meth:`World.advance` is one ``dt`` step:

1. junction reservations are updated and the rule-based vehicles decide (IDM/MOBIL, yielding);
2. the AV and BVs integrate highway-env's ``Vehicle.step``; the CBVs integrate the same bicycle model,
   vectorised, from the controls given by the caller;
3. collisions are detected; crashed BVs are removed, crashed CBVs terminated (and removed at the
   next step or :meth:`World.flush_removals`, so that their final state can still be observed);
4. CBVs at the end of their route are handed back to the rule-based driver (a CBV far off its lane is
   not released: it stays with its agent, and its off-road steps count in ORR and in its reward); BVs
   at the end of the road leave it and new BVs enter at the entrances while fewer than
   ``num_vehicles`` are on the road;
5. every ``cbv_selection_interval`` steps after the warm-up, new CBVs are selected (SPEC section 4);
6. the scenario ends at the time limit, when the AV reaches its goal, collides (unless
   ``config.episode.end_on_av_collision`` is False: it then drives on) or is blocked.

With ``config.traffic.traffic_backend == "compiled"`` the same step runs on the array core
(:class:`rift_env.sim.core.stepper.TrafficCore`, built from the world at its first step after a reset
or a hand-built change) and the world mirrors the arrays into its read API after every step: the
vehicle objects (position, heading, speed, action, lane, route, role, ...), ``history``, ``cbvs``,
the junction's holders and requests and the counters. The objects are then a read-only view: a vehicle
edited by hand between steps is seen by the traffic only after :meth:`World.invalidate_core`.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from highway_env.road.road import LaneIndex

from rift_env.cbv.selection import CBVCandidate, CBVSelection, interaction_point_arrays, select_cbvs
from rift_env.config import EnvConfig, TrafficConfig
from rift_env.scenario.base import Scenario
from rift_env.sim.junction import JunctionManager
from rift_env.sim.kinematics import bicycle_step
from rift_env.sim.tracking import TrackingState
from rift_env.sim.traffic import TrafficRoad
from rift_env.sim.vehicles import ROLE_COLORS, DriverParams, RouteVehicle

if TYPE_CHECKING:
    from rift_env.sim.core.stepper import TrafficCore

AV_ID = 0
AV_GOAL_TOLERANCE = 3.0  # [m] the AV is at its goal this close to its route's end
CBV_ROUTE_END_TOLERANCE = 2.0  # [m] a CBV this close to its route's end is released
ROUTE_EXTENSION = 60.0  # [m] BV routes are extended when they have less than this left
TRAIL_LENGTH = 30  # executed positions kept per CBV, for rendering
MIN_SPAWN_RANGE = 0.5  # [m] initial BVs are drawn at least this far along their lane (see
# TrafficConfig.initial_spawn_end_margin)


def draw_driver_params(rng: np.random.Generator, traffic: TrafficConfig) -> DriverParams:
    """A new BV's driver: each parameter drawn uniformly from its range of ``traffic``, in this order."""
    return DriverParams(speed_factor=float(rng.uniform(*traffic.bv_speed_factor)),
                        time_headway=float(rng.uniform(*traffic.bv_time_headway)),
                        politeness=float(rng.uniform(*traffic.bv_politeness)),
                        delta=float(rng.uniform(*traffic.bv_acceleration_exponent)))


def scenario_end(cfg: EnvConfig, blocked_s: float, av_speed: float, av_remaining: float,
                 step_count: int) -> tuple[float, str | None]:
    """The end rule after a step (no collision): the AV's updated blocked time [s] and the end reason
    ("av_goal", "av_blocked", "time_limit"), or None while the scenario goes on."""
    episode = cfg.episode
    blocked_s = blocked_s + episode.dt if abs(av_speed) < episode.blocked_speed else 0.0
    if av_remaining < AV_GOAL_TOLERANCE:
        return blocked_s, "av_goal"
    if blocked_s > episode.blocked_duration_s + 1e-9:
        return blocked_s, "av_blocked"
    if step_count >= cfg.episode_steps:
        return blocked_s, "time_limit"
    return blocked_s, None


@dataclass
class CBVState:
    """A CBV's controller memory, selection data and recent motion."""

    vehicle_id: int
    selection: CBVSelection
    selected_step: int
    goal_road: tuple[str, str] | None = None
    """The road where the CBV's route ends (None: where it ends at the next step); a CBV whose route stops ending there has left it (a branch
    of a fork, a lane change onto a lane that does not reach it) and gets a new route from its lane."""
    tracking: TrackingState = field(default_factory=lambda: TrackingState.zeros(1))
    trajectory: np.ndarray | None = None
    """Last planned trajectory in the world frame ``(T, C)``, if the action was a trajectory."""
    trail: deque = field(default_factory=lambda: deque(maxlen=TRAIL_LENGTH))
    """Executed positions, newest last."""


@dataclass
class StepEvents:
    """What happened in one :meth:`World.advance`.

    Attributes:
        collisions: vehicle-id pairs whose boxes overlapped this step.
        new_cbvs: ids selected as CBVs this step.
        released: CBV id -> reason ("collision", "route_end").
        scenario_over: whether the scenario has ended.
        end_reason: "time_limit", "av_goal", "av_collision", "av_blocked" or None.
    """

    collisions: list[tuple[int, int]] = field(default_factory=list)
    new_cbvs: list[int] = field(default_factory=list)
    released: dict[int, str] = field(default_factory=dict)
    scenario_over: bool = False
    end_reason: str | None = None


class World:
    """One scenario's closed-loop traffic."""

    def __init__(self, config: EnvConfig, scenario: Scenario) -> None:
        self.config = config
        self.scenario = scenario
        self.graph = scenario.graph
        self.rng = np.random.default_rng(0)
        self.road = TrafficRoad(scenario.network, self.graph)
        self.junction = JunctionManager(self.graph)
        self.av_external = False
        """Whether the AV is driven from outside (``av_control`` given) rather than by its planner."""
        self.vehicles: dict[int, RouteVehicle] = {}
        self.history: dict[int, deque] = {}
        self._history_arrays: dict[int, tuple[deque, int, object, np.ndarray]] = {}
        self.cbvs: dict[int, CBVState] = {}
        self.ever_cbv: set[int] = set()
        self.step_count = 0
        self.av_blocked_s = 0.0
        self.scenario_over = False
        self.end_reason: str | None = None
        self._next_id = 0
        self._to_remove: list[int] = []
        self._core: TrafficCore | None = None
        """The compiled traffic (``traffic_backend="compiled"``), None until the next step builds it."""
        self._route_keys: dict[int, bytes] = {}
        self._deferred: _DeferredMirror | None = None
        """While :meth:`deferred_mirroring` is active: what the compiled steps left to mirror."""

    # --- properties ------------------------------------------------------------------------------
    @property
    def time_s(self) -> float:
        """Simulated time [s]."""
        return self.step_count * self.config.episode.dt

    @property
    def av(self) -> RouteVehicle:
        """The AV (vehicle :data:`AV_ID`)."""
        return self.vehicles[AV_ID]

    def history_array(self, vehicle_id: int) -> np.ndarray:
        """``history[vehicle_id]`` as a ``(F, 7)`` float64 array, oldest frame first (step, x, y, heading,
        speed, acceleration, steering); built once per change of the track (a track changes only by
        appending frames, which changes its length or its last frame's step)."""
        track = self.history[vehicle_id]
        last = track[-1][0] if track else None
        cached = self._history_arrays.get(vehicle_id)
        if cached is not None and cached[0] is track and cached[1] == len(track) and cached[2] == last:
            return cached[3]
        frames = np.array(track, dtype=np.float64).reshape(-1, 7)
        self._history_arrays[vehicle_id] = (track, len(track), last, frames)
        return frames

    def vehicle(self, vehicle_id: int) -> RouteVehicle:
        """The vehicle with id ``vehicle_id``.

        Raises:
            KeyError: no vehicle of the world has that id.
        """
        return self.vehicles[vehicle_id]

    def is_leaving(self, vehicle_id: int) -> bool:
        """Whether a vehicle was released this step as crashed: still observable (its agent reads
        its final state) but no longer part of the traffic; it is removed at the next step."""
        return vehicle_id in self._to_remove

    @property
    def compiled(self) -> bool:
        """Whether the traffic steps on the array core (``config.traffic.traffic_backend == "compiled"``)."""
        return self.config.traffic.traffic_backend == "compiled"

    def invalidate_core(self) -> None:
        """Rebuild the compiled traffic from the vehicle objects at the next step (after a change made by
        hand; :meth:`reset`, :meth:`place` and :meth:`select_new_cbvs` do it themselves)."""
        self._flush_deferred()
        self._core = None

    def traffic(self) -> list[RouteVehicle]:
        """The vehicles on the road that take part in the traffic (without those :meth:`is_leaving`)."""
        return [v for v in self.road.vehicles if v.vehicle_id not in self._to_remove]

    # --- reset -----------------------------------------------------------------------------------
    def reset(self, seed: int, populate: bool = True) -> None:
        """Build a new scenario: the AV on the scenario's route for this seed, BVs spread over the road.

        With ``populate=False`` the road is left empty for a hand-built scene (:meth:`place`; the
        first vehicle placed is the AV).
        """
        self.rng = np.random.default_rng(seed)
        self.road = TrafficRoad(self.scenario.network, self.graph, np_random=np.random.RandomState(seed % 2**32))
        self.junction.reset()
        self.vehicles, self.history, self.cbvs, self.ever_cbv = {}, {}, {}, set()
        self._history_arrays = {}
        self.step_count, self.av_blocked_s, self.scenario_over, self.end_reason = 0, 0.0, False, None
        self._next_id = 0
        self._to_remove = []
        self._core, self._route_keys = None, {}
        if self._deferred is not None:  # frames of the former scenario are not this one's
            self._deferred.clear()
        if not populate:
            return
        av_route = self.scenario.av_route(self.rng)
        self._add_vehicle(list(av_route.lanes), av_route.s, av_route.speed, role="av", params=DriverParams())
        self._spawn_initial_bvs(self.scenario.initial_bv_lanes(av_route))
        self.road.refresh_index()

    def place(self, route: list[LaneIndex], s: float, speed: float, role: str = "bv",
              params: DriverParams | None = None) -> RouteVehicle:
        """Put a vehicle on ``route[0]`` at longitudinal position ``s`` (for hand-built scenes).

        The first vehicle placed after ``reset(populate=False)`` must be the AV (``role="av"``).
        """
        if role not in ("av", "bv"):
            raise ValueError(f"role must be 'av' or 'bv' (CBVs are selected, not placed), got {role!r}")
        if (role == "av") != (self._next_id == AV_ID):
            raise ValueError("place the AV first, and only once")
        for lane in route:
            if lane not in self.graph.lanes:
                raise ValueError(f"unknown lane {lane!r} in route")
        vehicle = self._add_vehicle(list(route), float(s), float(speed), role=role, params=params or DriverParams())
        assert vehicle is not None
        self.road.refresh_index()
        self._core = None
        return vehicle

    def _add_vehicle(self, route: list[LaneIndex], s: float, speed: float, role: str,
                     params: DriverParams) -> RouteVehicle | None:
        if self._next_id >= self.config.traffic.max_vehicle_ids:
            return None
        vehicle = RouteVehicle(self.road, route, s, speed, vehicle_id=self._next_id, role=role, params=params)
        self._next_id += 1
        self.road.vehicles.append(vehicle)
        self.vehicles[vehicle.vehicle_id] = vehicle
        self.history[vehicle.vehicle_id] = deque(maxlen=self.config.observation.history_frames)
        self._record(vehicle)
        return vehicle

    def _add_bv(self, lane: LaneIndex, s: float, speed: float, params: DriverParams) -> None:
        plan = self.scenario.bv_plan(lane, self.rng)
        vehicle = self._add_vehicle(plan.lanes, s, speed, role="bv", params=params)
        if vehicle is not None and plan.goal is not None:
            vehicle.set_goal(plan.goal, self.scenario.goal_lanes(plan.goal))

    def _spawn_initial_bvs(self, lanes: tuple[LaneIndex, ...]) -> None:
        """Spread ``num_vehicles`` BVs over ``lanes``, proportionally to lane length, by rejection sampling
        (the ``initial_*`` fields of :class:`~rift_env.config.TrafficConfig`)."""
        traffic = self.config.traffic
        weights = np.array([self.graph.lengths[idx] for idx in lanes])
        weights /= weights.sum()
        min_gap = traffic.initial_spawn_gap_factor * traffic.spawn_min_gap
        radius = self.scenario.spawn_radius
        for _ in range(traffic.num_vehicles):
            for _attempt in range(traffic.initial_spawn_attempts):
                lane = lanes[int(self.rng.choice(len(lanes), p=weights))]
                s = float(self.rng.uniform(0.0, max(self.graph.lengths[lane] - traffic.initial_spawn_end_margin,
                                                    MIN_SPAWN_RANGE)))
                position = self.graph.lanes[lane].position(s, 0.0)
                gaps = [np.linalg.norm(v.position - position) for v in self.vehicles.values()]
                av_gap = np.linalg.norm(self.av.position - position)
                near_av = radius is None or av_gap <= radius
                if (not gaps or min(gaps) >= min_gap) and av_gap >= traffic.initial_spawn_av_clearance and near_av:
                    params = draw_driver_params(self.rng, traffic)
                    speed = params.speed_factor * self.graph.lanes[lane].speed_limit * float(
                        self.rng.uniform(*traffic.initial_speed_factor))
                    self._add_bv(lane, s, speed, params)
                    break

    def _spawn_at_entrance(self) -> None:
        """One new BV at a free entrance (seeded choice), if the road holds fewer than ``num_vehicles``."""
        traffic = self.config.traffic
        background = sum(1 for v in self.vehicles.values() if v.role != "av")
        if background >= traffic.num_vehicles:
            return
        entrances = self.scenario.entrance_lanes
        taken = {v.lane_index for v in self.road.vehicles if v.s < traffic.spawn_min_gap}
        free = [lane for lane in entrances if lane not in taken]
        if not free:
            return
        lane = free[int(self.rng.integers(len(free)))]
        params = draw_driver_params(self.rng, traffic)
        speed = traffic.entrance_speed_factor * params.speed_factor * self.graph.lanes[lane].speed_limit
        self._add_bv(lane, 0.0, speed, params)

    # --- stepping --------------------------------------------------------------------------------
    def _record(self, v: RouteVehicle) -> None:
        self.history[v.vehicle_id].append((self.step_count, v.position[0], v.position[1], v.heading, v.speed,
                                           float(v.action["acceleration"]), float(v.action["steering"])))

    def advance(self, cbv_controls: dict[int, tuple[float, float]] | None = None,
                av_control: tuple[float, float] | None = None) -> StepEvents:
        """One simulation step.

        Args:
            cbv_controls: acceleration [m/s2] and steering [rad] for every current CBV.
            av_control: acceleration and steering of the AV, or None for its rule-based planner.

        Returns:
            The step's :class:`StepEvents`.
        """
        if self.scenario_over:
            raise RuntimeError("the scenario is over; call reset()")
        self.flush_removals()
        cbv_controls = cbv_controls or {}
        missing = sorted(set(self.cbvs) - set(cbv_controls))
        if missing:
            raise ValueError(f"no control given for CBV(s) {missing}")
        if self.compiled:
            return self._advance_compiled(cbv_controls, av_control)
        cfg, dt = self.config, self.config.episode.dt
        road = self.road
        road.refresh_index()
        self.av_external = av_control is not None
        external = set(self.cbvs) | ({AV_ID} if self.av_external else set())
        self.junction.update(road.vehicles, self.step_count, external)
        for v in road.vehicles:
            if v.role == "cbv":
                continue
            if v.role == "av" and av_control is not None:
                v.action = {"acceleration": float(av_control[0]), "steering": float(av_control[1])}
                continue
            v.act()
        for v in road.vehicles:
            if v.role != "cbv":
                v.step(dt)
        if self.cbvs:
            self._step_cbvs(cbv_controls, dt)
        events = StepEvents()
        for a, b in road.detect_collisions():
            events.collisions.append((a.vehicle_id, b.vehicle_id))
        self.step_count += 1
        for v in road.vehicles:
            self._record(v)
        self._handle_collisions(events)
        self._release_cbvs(events)
        self._maintain_traffic(events)
        road.refresh_index()
        self._check_end(events)
        if (self.step_count % cfg.cbv.cbv_selection_interval == 0 and self.time_s >= cfg.cbv.cbv_warmup_s - 1e-9
                and len(self.cbvs) < cfg.cbv.max_cbvs and not self.scenario_over):
            events.new_cbvs = self.select_new_cbvs()
        events.scenario_over, events.end_reason = self.scenario_over, self.end_reason
        return events

    def _step_cbvs(self, controls: dict[int, tuple[float, float]], dt: float) -> None:
        ids = list(self.cbvs)
        vs = [self.vehicles[i] for i in ids]
        acc = np.array([controls[i][0] for i in ids], dtype=np.float64)
        steer = np.array([controls[i][1] for i in ids], dtype=np.float64)
        x, y, h, s = (np.array([v.position[0] for v in vs]), np.array([v.position[1] for v in vs]),
                      np.array([v.heading for v in vs]), np.array([v.speed for v in vs]))
        x, y, h, s = bicycle_step(x, y, h, s, acc, steer, dt)
        for k, v in enumerate(vs):
            state = self.cbvs[v.vehicle_id]
            if state.goal_road is None:
                state.goal_road = v.route[-1][:2]
            v.action = {"acceleration": float(acc[k]), "steering": float(steer[k])}
            v.position = np.array([x[k], y[k]])
            v.heading, v.speed = float(h[k]), float(s[k])
            v.on_state_update()
            if v.route[-1][:2] != state.goal_road:
                v.route = self.graph.extend_route(v.route, v.s, self.config.cbv.cbv_route_length, self.rng)
                state.goal_road = v.route[-1][:2]
            state.trail.append(v.position.copy())

    def _remove(self, vehicle_id: int, deferred: bool = False) -> None:
        if deferred:  # keep it observable until the caller has read its final state
            self._to_remove.append(vehicle_id)
            return
        v = self.vehicles.pop(vehicle_id)
        self.road.vehicles.remove(v)
        self.history.pop(vehicle_id, None)
        self._history_arrays.pop(vehicle_id, None)
        self._route_keys.pop(vehicle_id, None)

    def flush_removals(self) -> None:
        """Remove the CBVs released this step as crashed (kept until now for a last look)."""
        for vid in self._to_remove:
            if vid in self.vehicles:
                self._remove(vid)
        self._to_remove = []
        if self._core is not None:
            self._core.flush_removals()

    # --- the compiled backend -------------------------------------------------------------------
    def _advance_compiled(self, cbv_controls: dict[int, tuple[float, float]],
                          av_control: tuple[float, float] | None) -> StepEvents:
        """:meth:`advance` on the array core, then the read API refreshed from the arrays."""
        from rift_env.sim.core.stepper import TrafficCore

        if self._core is None:
            self._core = TrafficCore.from_world(self, copy_rng=False)
        stepped = list(self.cbvs)
        self.av_external = av_control is not None
        core_events = self._core.advance(cbv_controls, av_control)
        if self._deferred is not None and not stepped:
            self._defer(core_events)
        else:
            self._flush_deferred()
            self._sync_from_core(core_events, stepped)
        return StepEvents(collisions=core_events.collisions, new_cbvs=core_events.new_cbvs,
                          released=core_events.released, scenario_over=core_events.scenario_over,
                          end_reason=core_events.end_reason)

    # --- deferred mirroring (the reset's fast-forward) --------------------------------------------
    def deferred_mirroring(self, enabled: bool = True) -> _Deferral:
        """A context in which compiled steps without CBVs leave the vehicle objects as they were and keep
        only what the mirroring needs (the last ``history_frames`` frames, the vehicles that entered and
        left); the objects, histories and junction are mirrored once, when a CBV is selected, a step
        with CBVs runs, or the context ends. :attr:`cbvs`, :attr:`step_count`, :attr:`scenario_over`
        and the counters stay current. Only for callers that read nothing else between the steps (the
        reset's advance to the first CBV); a no-op on the Python backend or when not ``enabled``."""
        return _Deferral(self, enabled and self.compiled)

    def _defer(self, events) -> None:
        """Keep one deferred step's frames and events; update the cheap read API."""
        from rift_env.sim.core import state as cs

        core, pending = self._core, self._deferred
        assert core is not None and pending is not None  # a step on the core was deferred
        st, n = core.state, core.n
        pending.frames.append((core.step_count, st.i[cs.I_ID, :n].tolist(),
                               st.f[[cs.F_X, cs.F_Y, cs.F_HEADING, cs.F_SPEED, cs.F_ACC, cs.F_STEER], :n].T.tolist()))
        pending.left.extend(events.left)
        pending.entered.extend(events.entered)
        self.step_count = core.step_count
        self._mirror_cbvs_and_counters(events, [])
        if events.new_cbvs:  # their agents read the objects from now on
            self._flush_deferred()

    def _flush_deferred(self) -> None:
        """Mirror what the deferred steps left (see :meth:`deferred_mirroring`)."""
        pending = self._deferred
        if pending is None or not pending.frames:
            return
        assert self._core is not None  # deferred frames come from the core
        present = set(self._core.columns())
        events = _MirrorEvents(left=pending.left, entered=[v for v in pending.entered if v in present])
        frames = list(pending.frames)
        pending.clear()
        self._sync_from_core(events, [], frames=frames)

    def _sync_from_core(self, events, stepped: list[int], frames: list | None = None) -> None:
        """Mirror the core's arrays into the vehicle objects, histories, CBV states, junction and counters
        (everything :meth:`TrafficCore.from_world` reads, so that a core rebuilt from the world continues
        the same episode). ``frames``: the history frames of deferred steps, ``(step, ids, rows)`` each,
        appended instead of the current step's."""
        from rift_env.sim.core import state as cs
        from rift_env.sim.junction import Request

        core = self._core
        assert core is not None  # called after a step on the core
        st, n = core.state, core.n
        indices, lanes = core.net.lanes.indices, self.graph.lanes
        for vid in events.left:
            if vid in self.vehicles:
                self._remove(vid)
            self._route_keys.pop(vid, None)
        fr, ir = st.f[:, :n].T.tolist(), st.i[:, :n].T.tolist()
        for vid in events.entered:
            k = core.column(vid)
            a = fr[k]
            params = DriverParams(speed_factor=a[cs.F_SPEED_FACTOR], time_headway=a[cs.F_TIME_HEADWAY],
                                  politeness=a[cs.F_POLITENESS], delta=a[cs.F_DELTA])
            route = [indices[j] for j in st.lane_route(k).tolist()]
            vehicle = RouteVehicle(self.road, route, a[cs.F_S], a[cs.F_SPEED], vehicle_id=vid, role="bv", params=params)
            goal = ir[k][cs.I_GOAL]
            if goal >= 0:
                vehicle.set_goal(indices[goal], self.scenario.goal_lanes(indices[goal]))
            self.vehicles[vid] = vehicle
            self.history[vid] = deque(maxlen=self.config.observation.history_frames)
        self.step_count = step = core.step_count
        vehicles, history, route_keys = self.vehicles, self.history, self._route_keys
        road_vehicles = []
        holders, requests = {}, {}
        names = ("av", "bv", "cbv")
        for k in range(n):
            a, b = fr[k], ir[k]
            vid = b[cs.I_ID]
            v = vehicles[vid]
            road_vehicles.append(v)
            position = v.position
            position[0], position[1] = a[cs.F_X], a[cs.F_Y]
            v.heading, v.speed, v.s, v.lateral = a[cs.F_HEADING], a[cs.F_SPEED], a[cs.F_S], a[cs.F_R]
            v.target_speed, v.timer = a[cs.F_TARGET_SPEED], a[cs.F_TIMER]
            stop = a[cs.F_STOP]
            v.stop_distance = None if stop != stop else stop
            action = v.action
            action["acceleration"], action["steering"] = a[cs.F_ACC], a[cs.F_STEER]
            lane = indices[b[cs.I_LANE]]
            if lane != v.lane_index:
                v.lane_index, v.lane = lane, lanes[lane]
            v.target_lane_index = indices[b[cs.I_TARGET]]
            key = st.route[k, :b[cs.I_ROUTE_LEN]].tobytes()
            if route_keys.get(vid) != key:
                route_keys[vid] = key
                v.route = [indices[j] for j in st.route[k, :b[cs.I_ROUTE_LEN]].tolist()]
            role = names[b[cs.I_ROLE]]
            if role != v.role:
                v.role, v.color = role, ROLE_COLORS[role]
            v.enable_lane_change = bool(b[cs.I_LANE_CHANGE])
            v.crashed = bool(b[cs.I_CRASHED])
            if b[cs.I_GOAL] < 0 and v.goal is not None:
                v.set_goal(None, None)
            if b[cs.I_HOLDER] >= 0:
                holders[vid] = indices[b[cs.I_HOLDER]]
            if b[cs.I_REQUEST] >= 0:
                requests[vid] = Request(vid, indices[b[cs.I_REQUEST]], b[cs.I_REQUEST_STEP])
            if frames is None:
                history[vid].append((step, a[cs.F_X], a[cs.F_Y], a[cs.F_HEADING], a[cs.F_SPEED], a[cs.F_ACC],
                                     a[cs.F_STEER]))
        if frames is not None:
            for frame_step, ids, rows in frames:
                for vid, row in zip(ids, rows, strict=True):
                    track = history.get(vid)
                    if track is not None:
                        track.append((frame_step, *row))
        self.road.vehicles[:] = road_vehicles
        self.junction.holders, self.junction.requests = holders, requests
        self._mirror_cbvs_and_counters(events, stepped)

    def _mirror_cbvs_and_counters(self, events, stepped: list[int]) -> None:
        """The CBV states (released, trails of the CBVs ``stepped``, new ones), the removals to come and the
        counters from the core after a step."""
        core = self._core
        assert core is not None  # called after a step on the core
        for vid in events.released:
            self.cbvs.pop(vid, None)
        for vid in stepped:
            state = self.cbvs.get(vid)
            if state is not None:
                state.trail.append(self.vehicles[vid].position.copy())
                state.goal_road = core.cbvs[vid].goal_road
        for vid in events.new_cbvs:
            record = core.cbvs[vid]
            self.cbvs[vid] = CBVState(vid, record.selection, record.selected_step, goal_road=record.goal_road)
        self.ever_cbv.update(events.new_cbvs)
        self._to_remove = list(core.leaving)
        self._next_id, self.av_blocked_s = core.next_id, core.av_blocked_s
        self.scenario_over, self.end_reason = core.scenario_over, core.end_reason

    def _handle_collisions(self, events: StepEvents) -> None:
        crashed = {i for pair in events.collisions for i in pair}
        if AV_ID in crashed:
            if self.config.episode.end_on_av_collision:
                self.scenario_over, self.end_reason = True, "av_collision"
            else:  # the AV drives on; the other vehicle leaves the road below
                self.av.crashed = False
        for vid in sorted(crashed - {AV_ID}):
            if vid in self.cbvs:
                events.released[vid] = "collision"
                del self.cbvs[vid]
                self._remove(vid, deferred=True)
            else:
                self._remove(vid)

    def _release_cbvs(self, events: StepEvents) -> None:
        for vid in list(self.cbvs):
            v = self.vehicles[vid]
            if v.route_remaining() < CBV_ROUTE_END_TOLERANCE:
                events.released[vid] = "route_end"
                del self.cbvs[vid]
                v.role, v.color = "bv", ROLE_COLORS["bv"]
                v.enable_lane_change = True
                v.target_lane_index = v.lane_index
                v.route = self.graph.extend_route([v.lane_index], v.s, ROUTE_EXTENSION, self.rng)

    def _maintain_traffic(self, events: StepEvents) -> None:
        for v in list(self.road.vehicles):
            if v.role != "bv" or v.vehicle_id in self._to_remove:
                continue
            if v.vehicle_id in events.released:  # released this step: its agent still reads it
                continue
            if v.route_remaining() < ROUTE_EXTENSION and self.graph.successors(v.route[-1]):
                v.route = self.graph.extend_route(v.route, v.s, ROUTE_EXTENSION * 2, self.rng)
            if not self.graph.successors(v.lane_index) and v.s > self.graph.lengths[v.lane_index] - 1.0:
                self._remove(v.vehicle_id)
        self._spawn_at_entrance()

    def _check_end(self, events: StepEvents) -> None:
        if self.scenario_over:
            return
        av = self.av
        self.av_blocked_s, reason = scenario_end(self.config, self.av_blocked_s, av.speed, av.route_remaining(),
                                                 self.step_count)
        if reason is not None:
            self.scenario_over, self.end_reason = True, reason

    # --- CBV selection ---------------------------------------------------------------------------
    def cbv_candidates(self) -> list[CBVCandidate]:
        """BVs at ``cbv_distance_range`` from the AV that are not and never were CBVs."""
        low, high = self.config.cbv.cbv_distance_range
        av = self.av
        out = []
        for v in self.road.vehicles:
            if v.role != "bv" or v.vehicle_id in self.ever_cbv or v.crashed or v.vehicle_id in self._to_remove:
                continue
            d = float(np.linalg.norm(v.position - av.position))
            if low <= d <= high:
                out.append(CBVCandidate(v.vehicle_id, v.lane_index, float(np.clip(v.s, 0.0, v.lane.length)),
                                        v.position.copy(), float(v.heading)))
        return out

    def select_new_cbvs(self) -> list[int]:
        """Run the selection and turn the best candidates into CBVs, up to ``max_cbvs``."""
        self._flush_deferred()
        self._core = None  # the objects change: a compiled traffic is rebuilt from them
        cbv, av = self.config.cbv, self.av
        room = cbv.max_cbvs - len(self.cbvs)
        candidates = self.cbv_candidates()
        if room <= 0 or not candidates:
            return []
        points = interaction_point_arrays(self.graph, av.route, float(np.clip(av.s, 0.0, av.lane.length)),
                                          cbv.interaction_horizon, cbv.interaction_spacing)
        selections = select_cbvs(self.graph, av.position, points, candidates, delta=cbv.delta,
                                 max_distance=cbv.interaction_max_distance, cone_deg=cbv.interaction_cone_deg,
                                 route_length=cbv.cbv_route_length, rng=self.rng, limit=room)
        new = []
        for sel in selections:
            v = self.vehicles[sel.vehicle_id]
            v.role, v.color = "cbv", ROLE_COLORS["cbv"]
            v.set_goal(None, None)
            v.enable_lane_change = False
            v.route = list(sel.route) if sel.route[0] == v.lane_index else [v.lane_index] + list(sel.route)
            if sel.route[0] != v.lane_index and sel.route[0][:2] == v.lane_index[:2]:
                v.route = list(sel.route)  # starts on the side lane the A* path chose
            v.stop_distance = None
            self.cbvs[v.vehicle_id] = CBVState(v.vehicle_id, sel, self.step_count, goal_road=v.route[-1][:2])
            self.ever_cbv.add(v.vehicle_id)
            new.append(v.vehicle_id)
        return new


@dataclass
class _MirrorEvents:
    """The vehicles that left and entered over deferred steps (the part of the core's events the
    mirroring reads)."""

    left: list[int]
    entered: list[int]
    released: tuple[int, ...] = ()
    new_cbvs: tuple[int, ...] = ()
    """(applied as they happened, by :meth:`World._defer`)"""


class _DeferredMirror:
    """What deferred compiled steps left to mirror: the last frames and the vehicles that left and entered."""

    def __init__(self, frames: int) -> None:
        self.frames: deque = deque(maxlen=frames)
        self.left: list[int] = []
        self.entered: list[int] = []

    def clear(self) -> None:
        self.frames.clear()
        self.left, self.entered = [], []


class _Deferral:
    """The context of :meth:`World.deferred_mirroring`."""

    def __init__(self, world: World, enabled: bool) -> None:
        self.world, self.enabled = world, enabled

    def __enter__(self) -> World:
        if self.enabled:
            self.world._deferred = _DeferredMirror(self.world.config.observation.history_frames)
        return self.world

    def __exit__(self, *exc) -> None:
        if self.enabled:
            try:
                if exc[0] is None:
                    self.world._flush_deferred()
            finally:
                self.world._deferred = None
