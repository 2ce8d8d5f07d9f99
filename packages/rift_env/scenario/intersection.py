"""The Intersection scenario: a 4-way junction with two lanes per direction on every arm.

Node names follow highway-env's intersection (``o``: outer end of an arm, ``ir``/``il``: the junction's
entry/exit node of an arm, arms 0..3 counter-clockwise, 0 = south). On every arm:

* approach ``(o{k}, ir{k}, 0|1)``: lane 0 is the inner lane (left turns and straight), lane 1 the
  outer lane (right turns and straight);
* exit ``(il{k}, o{k}, 0|1)``, lane 0 inner, lane 1 outer;
* junction movements: straight ``(ir{k}, il{k+2}, 0|1)`` lane to lane, left ``(ir{k}, il{k+1}, 0)``
  from the inner lane to the inner exit lane, right ``(ir{k}, il{k-1}, 0)`` from the outer lane to
  the outer exit lane.

The horizontal arms (1, 3) have priority 3, the vertical ones priority 1, left turns one less, as in
highway-env. Traffic enters at the outer end of every approach and takes one of its lane's movements
uniformly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from highway_env.road.lane import LineType, StraightLane
from highway_env.road.road import LaneIndex, RoadNetwork

from rift_env.road.lane_graph import LaneGraph
from rift_env.scenario.base import BVPlan, Scenario, ScenarioConfig
from rift_env.scenario.junctions import JunctionGeometry, add_junction, rotation
from rift_env.validation import check_range

N_ARMS = 4
RENDER_BOUNDS = (-90.0, -90.0, 90.0, 90.0)  # [m] the junction and the last 70 m of every arm


@dataclass(frozen=True)
class IntersectionConfig(ScenarioConfig):
    """Geometry of the 4-way, two-lanes-per-direction Intersection scenario."""

    lane_width: float = 4.0
    """Width of every lane [m]."""
    approach_length: float = 150.0
    """Length of each approach and exit road [m] (>= 10 s of driving at ``speed_limit``)."""
    right_turn_radius: float = 10.0
    """Radius of the right-turn arcs, from the outer lane [m]."""
    speed_limit: float = 13.9
    """Speed limit on approaches, exits and straight movements [m/s] (50 km/h)."""
    left_turn_speed_limit: float = 9.0
    """Speed limit on the left-turn arcs [m/s]."""
    right_turn_speed_limit: float = 7.0
    """Speed limit on the right-turn arcs [m/s]."""
    cruise_speed: float = 10.0
    """Nominal cruising speed of a rule-following CBV [m/s] (see :attr:`Scenario.cruise_speed`)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        check_range("lane_width", self.lane_width, 2.0, 6.0)
        check_range("right_turn_radius", self.right_turn_radius, 4.0, 50.0)
        check_range("speed_limit", self.speed_limit, 1.0, 40.0)
        check_range("left_turn_speed_limit", self.left_turn_speed_limit, 1.0, 40.0)
        check_range("right_turn_speed_limit", self.right_turn_speed_limit, 1.0, 40.0)
        check_range("approach_length", self.approach_length, 10.0 * self.speed_limit, 2000.0)
        check_range("cruise_speed", self.cruise_speed, 0.5, self.speed_limit)
        check_range("av_spawn_range[1]", self.av_spawn_range[1], 0.0, self.approach_length - 10.0)


def build_intersection_network(cfg: IntersectionConfig) -> RoadNetwork:
    """Build the highway-env :class:`RoadNetwork` of the Intersection scenario.

    Args:
        cfg: geometry (lane width, approach length, turn radius, speed limits).

    Returns:
        The road network; lanes are highway-env ``StraightLane`` and ``CircularLane`` objects.
    """
    w = cfg.lane_width
    geometry = JunctionGeometry(lane_width=w, right_turn_radius=cfg.right_turn_radius,
                                left_turn_speed_limit=cfg.left_turn_speed_limit,
                                right_turn_speed_limit=cfg.right_turn_speed_limit)
    half = geometry.half  # distance from the centre to the junction's edge [m]
    far = half + cfg.approach_length
    n, c, s = LineType.NONE, LineType.CONTINUOUS, LineType.STRIPED
    priorities = {k: 3 if k % 2 else 1 for k in range(N_ARMS)}
    net = RoadNetwork()
    for k in range(N_ARMS):
        rot = rotation(np.radians(90 * k))
        prv = (k - 1) % N_ARMS
        for offset, lines in ((0.5 * w, [c, s]), (1.5 * w, [n, c])):  # lane 0 inner, 1 outer
            net.add_lane(f"o{k}", f"ir{k}", StraightLane(
                rot @ np.array([offset, far]), rot @ np.array([offset, half]), width=w,
                line_types=lines, priority=priorities[k], speed_limit=cfg.speed_limit))
        add_junction(net, "", np.zeros(2), tuple(range(N_ARMS)), geometry, priorities, cfg.speed_limit,
                     sources=(k,), node_names=("ir", "il"))
        # Exit of arm ``prv`` (built in this arm's frame, like highway-env).
        for offset, lines in ((0.5 * w, [c, s]), (1.5 * w, [n, c])):  # lane 0 inner, 1 outer
            net.add_lane(f"il{prv}", f"o{prv}", StraightLane(
                rot @ np.array([half, offset]), rot @ np.array([far, offset]), width=w,
                line_types=lines, priority=priorities[k], speed_limit=cfg.speed_limit))
    return net


@dataclass(frozen=True)
class IntersectionScenario(Scenario):
    """The Intersection road, its lane graph and where traffic enters and leaves."""

    @classmethod
    def build(cls, config: IntersectionConfig) -> IntersectionScenario:
        """The Intersection scenario of ``config``: traffic enters and leaves on both lanes of every arm."""
        network = build_intersection_network(config)
        graph = LaneGraph(network)
        entrances = tuple((f"o{k}", f"ir{k}", i) for k in range(N_ARMS) for i in (0, 1))
        exits = tuple((f"il{k}", f"o{k}", i) for k in range(N_ARMS) for i in (0, 1))
        return cls(name="intersection", config=config, network=network, graph=graph, entrance_lanes=entrances,
                   exit_lanes=exits, spawn_lanes=entrances + exits, speed_limit=config.speed_limit,
                   cruise_speed=config.cruise_speed, render_bounds=RENDER_BOUNDS)

    def movements_from(self, approach: LaneIndex) -> list[list[LaneIndex]]:
        """Every lane route from an approach lane through the junction to the end of an exit lane."""
        routes = []
        for connector in self.graph.successors(approach):
            for exit_lane in self.graph.successors(connector):
                routes.append([approach, connector, exit_lane])
        return routes

    def random_route(self, approach: LaneIndex, rng: np.random.Generator) -> list[LaneIndex]:
        """A uniformly chosen movement from ``approach`` (seeded by ``rng``)."""
        routes = self.movements_from(approach)
        return routes[int(rng.integers(len(routes)))]

    def bv_route(self, lane: LaneIndex, rng: np.random.Generator) -> list[LaneIndex]:
        """From an approach: a uniformly chosen movement; elsewhere: the lanes to the end of the road."""
        if lane in self.entrance_lanes:
            return self.random_route(lane, rng)
        return self.graph.extend_route([lane], 0.0, 1e9, rng)

    def bv_plan(self, lane: LaneIndex, rng: np.random.Generator) -> BVPlan:
        """:meth:`bv_route`, without a goal: every movement starts from the lane it needs."""
        return BVPlan(self.bv_route(lane, rng), None)


def build(config: IntersectionConfig) -> IntersectionScenario:
    """The registered builder."""
    return IntersectionScenario.build(config)
