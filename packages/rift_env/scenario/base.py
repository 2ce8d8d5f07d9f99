"""The scenario protocol: what the simulator needs to know about a road.

A scenario is a module holding a frozen config class (a subclass of :class:`ScenarioConfig`) and a
builder ``build(config) -> Scenario``. The built :class:`Scenario` carries the road network, its lane
graph, where traffic enters and leaves, the routes of background vehicles and of the AV, the nominal
speeds that derived settings (candidate lattice, teachers) read, the render bounds and the default
episode length. Everything scenario-dependent in the simulator is read from it.

Scenarios are registered by name in :data:`rift_env.scenario.SCENARIOS`
(:func:`rift_env.scenario.register`).
"""

from __future__ import annotations

import dataclasses
import numbers
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
from highway_env.road.road import LaneIndex, RoadNetwork

from rift_env.road.geometry import lane_positions
from rift_env.road.lane_graph import LaneGraph
from rift_env.validation import check_interval, check_range, store_field

BV_ROUTE_LENGTH = 400.0  # [m] routes that reach no exit (rings) are walked this far, then extended


@dataclass(frozen=True)
class ScenarioConfig:
    """Fields every scenario config has; each scenario subclasses it with its own geometry."""

    episode_duration_s: float = 40.0
    """A scenario ends after this much simulated time [s]."""
    av_spawn_range: tuple[float, float] = (20.0, 50.0)
    """Longitudinal position of the AV on its start lane at reset [m]."""

    def __post_init__(self) -> None:
        _store_plain_numbers(self)
        check_range("episode_duration_s", self.episode_duration_s, 1.0, 3600.0)
        check_interval("av_spawn_range", self.av_spawn_range, 0.0)


def _store_plain_numbers(config: ScenarioConfig) -> None:
    """Store numpy scalars (and lists of numbers) given to ``float``, ``int`` and ``tuple[float, ...]``
    fields as Python types, so that configs compare, hash and serialise alike; the checks then validate."""
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        kind = str(f.type)
        if kind == "float" and isinstance(value, numbers.Real) and not isinstance(value, bool):
            store_field(config, f.name, float(value))
        elif kind == "int" and isinstance(value, numbers.Integral) and not isinstance(value, bool):
            store_field(config, f.name, int(value))
        elif kind.startswith("tuple[float") and isinstance(value, (list, tuple)) and all(
                isinstance(x, numbers.Real) and not isinstance(x, bool) for x in value):
            store_field(config, f.name, tuple(float(x) for x in value))


@dataclass(frozen=True)
class AVRoute:
    """Where the AV starts and which lanes it drives.

    Attributes:
        lanes: the lane route, first = start lane, last = goal lane (the AV's goal is its end).
        s: longitudinal position on the start lane [m].
        speed: initial speed [m/s].
    """

    lanes: tuple[LaneIndex, ...]
    s: float
    speed: float


@dataclass(frozen=True)
class BVPlan:
    """A background vehicle's route and destination.

    Attributes:
        lanes: the lane route it starts on.
        goal: its exit lane, or None (it drives on along its route, extended at random).
    """

    lanes: list[LaneIndex]
    goal: LaneIndex | None


@dataclass(frozen=True)
class Scenario:
    """A built scenario: the road and where and how its traffic drives.

    Attributes:
        name: the registered name.
        config: the scenario config it was built from.
        network: the highway-env road network.
        graph: its lane graph.
        entrance_lanes: lanes where new background vehicles enter (at ``s = 0``) during an episode.
        exit_lanes: lanes where traffic leaves the map (their end is the end of the road).
        spawn_lanes: lanes over which background vehicles are spread at reset (weighted by length).
        speed_limit: nominal speed limit [m/s] (the candidate lattice's top speed is derived from it).
        cruise_speed: nominal cruising speed of a rule-following CBV [m/s] (teachers of the
            fine-tuning baselines drive at it).
        render_bounds: ``(x_min, y_min, x_max, y_max)`` of the rendered view [m] (e.g. the whole
            road, :func:`network_bounds`).
        follow_av: render a window of ``render_bounds``' size centred on the AV instead (large maps).
        spawn_radius: background vehicles start within this distance of the AV [m] (None: anywhere on
            :meth:`initial_bv_lanes`), to keep traffic around the AV on long roads.
        lane_change_goals: background vehicles may pick destinations that need lane changes
            (:meth:`bv_plan`; e.g. an off-ramp from the motorway's far lane); otherwise only those their
            lane reaches along successors.
    """

    name: str
    config: ScenarioConfig
    network: RoadNetwork = field(repr=False)
    graph: LaneGraph = field(repr=False)
    entrance_lanes: tuple[LaneIndex, ...]
    exit_lanes: tuple[LaneIndex, ...]
    spawn_lanes: tuple[LaneIndex, ...]
    speed_limit: float
    cruise_speed: float
    render_bounds: tuple[float, float, float, float]
    follow_av: bool = False
    spawn_radius: float | None = None
    lane_change_goals: bool = False

    def __post_init__(self) -> None:
        for name in ("entrance_lanes", "exit_lanes", "spawn_lanes"):
            lanes = getattr(self, name)
            if not lanes:
                raise ValueError(f"scenario {self.name!r}: {name} is empty")
            unknown = [lane for lane in lanes if lane not in self.graph.lanes]
            if unknown:
                raise ValueError(f"scenario {self.name!r}: {name} holds unknown lanes {unknown}")
        check_range("speed_limit", self.speed_limit, 1.0, 60.0)
        check_range("cruise_speed", self.cruise_speed, 0.5, self.speed_limit)
        x0, y0, x1, y1 = self.render_bounds
        if not (x1 > x0 and y1 > y0):
            raise ValueError(f"scenario {self.name!r}: render_bounds must satisfy x_min < x_max and y_min < y_max, "
                             f"got {self.render_bounds}")

    @property
    def episode_duration_s(self) -> float:
        """Episode length [s] (the config's)."""
        return self.config.episode_duration_s

    # --- routes ----------------------------------------------------------------------------------
    @cached_property
    def _reachable_exits(self) -> dict[tuple[LaneIndex, bool], tuple[LaneIndex, ...]]:
        out: dict[tuple[LaneIndex, bool], tuple[LaneIndex, ...]] = {}
        exits = set(self.exit_lanes)
        for lane_changes in (False, True):
            for lane in self.graph.lane_indices:
                seen, stack = {lane}, [lane]
                while stack:
                    current = stack.pop()
                    moves = self.graph.successors(current) + (self.graph.side_lanes(current) if lane_changes else [])
                    for nxt in moves:
                        if nxt not in seen:
                            seen.add(nxt)
                            stack.append(nxt)
                out[lane, lane_changes] = tuple(sorted(seen & exits))
        return out

    def reachable_exits(self, lane: LaneIndex, lane_changes: bool = True) -> tuple[LaneIndex, ...]:
        """Exit lanes reachable from ``lane`` along successors and, with ``lane_changes``, lane changes
        to side lanes (sorted)."""
        return self._reachable_exits[lane, lane_changes]

    @cached_property
    def _goal_lanes(self) -> dict[LaneIndex, frozenset[LaneIndex]]:
        out = {}
        for goal in self.exit_lanes:
            seen, stack = {goal}, [goal]
            while stack:
                for prev in self.graph.predecessors(stack.pop()):
                    if prev not in seen:
                        seen.add(prev)
                        stack.append(prev)
            out[goal] = frozenset(seen)
        return out

    def goal_lanes(self, goal: LaneIndex) -> frozenset[LaneIndex]:
        """The lanes from which the exit lane ``goal`` is reachable along successors (``goal`` included)."""
        return self._goal_lanes[goal]

    def bv_plan(self, lane: LaneIndex, rng: np.random.Generator) -> BVPlan:
        """Where a background vehicle that starts on ``lane`` drives: without ``lane_change_goals``,
        :meth:`bv_route` and no goal; with them, an exit road chosen uniformly among those reachable with
        lane changes; a lane of it reachable along successors when there is one (the
        route is then :meth:`bv_route`'s to it), otherwise one reached by changing lanes on the way (the
        vehicle changes lanes towards it, :mod:`rift_env.sim.vehicles`)."""
        exits = self.reachable_exits(lane, lane_changes=True)
        if not self.lane_change_goals or not exits:
            return BVPlan(self.bv_route(lane, rng), None)
        roads = sorted({goal[:2] for goal in exits})
        road = roads[int(rng.integers(len(roads)))]
        direct = [goal for goal in self.reachable_exits(lane, lane_changes=False) if goal[:2] == road]
        if direct:
            goal = direct[int(rng.integers(len(direct)))]
            route = self.graph.shortest_route(lane, goal)
            assert route is not None  # a direct goal is reachable along successors
            return BVPlan(list(route.lanes), goal)
        options = [goal for goal in exits if goal[:2] == road]
        goal = options[int(rng.integers(len(options)))]
        return BVPlan(self.graph.extend_route([lane], 0.0, 0.0, rng), goal)

    def bv_route(self, lane: LaneIndex, rng: np.random.Generator) -> list[LaneIndex]:
        """The route of a background vehicle that starts on ``lane``: the shortest route to a uniformly
        chosen exit reachable along successors, or else a random walk of :data:`BV_ROUTE_LENGTH` (a ring,
        or an ending lane, which the vehicle leaves by a mandatory lane change; its route is then
        extended from the new lane)."""
        exits = self.reachable_exits(lane, lane_changes=False)
        if exits:
            goal = exits[int(rng.integers(len(exits)))]
            route = self.graph.shortest_route(lane, goal)
            if route is not None:
                return list(route.lanes)
        return self.graph.extend_route([lane], 0.0, BV_ROUTE_LENGTH, rng)

    def av_route(self, rng: np.random.Generator) -> AVRoute:
        """The AV's route at reset: a uniformly chosen entrance, a route from it (:meth:`bv_route`), a
        start position drawn from ``config.av_spawn_range`` and 80 % of the lane's speed limit."""
        start = self.entrance_lanes[int(rng.integers(len(self.entrance_lanes)))]
        lanes = self.bv_route(start, rng)
        low, high = self.config.av_spawn_range
        length = self.graph.lengths[start]
        s = float(rng.uniform(min(low, length - 10.0), min(high, length - 10.0)))
        return AVRoute(tuple(lanes), max(s, 0.0), 0.8 * float(self.graph.lanes[start].speed_limit))

    def initial_bv_lanes(self, av: AVRoute) -> tuple[LaneIndex, ...]:
        """Lanes background vehicles are spread over at reset (default :attr:`spawn_lanes`)."""
        return self.spawn_lanes


def network_bounds(graph: LaneGraph, margin: float = 10.0) -> tuple[float, float, float, float]:
    """``(x_min, y_min, x_max, y_max)`` of every lane's centre line, widened by ``margin`` [m]."""
    pts = np.concatenate([lane_positions(graph.lanes[idx], np.linspace(0.0, graph.lengths[idx], 9))
                          for idx in graph.lane_indices])
    lo, hi = pts.min(axis=0) - margin, pts.max(axis=0) + margin
    return float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])
