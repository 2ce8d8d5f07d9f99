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
highway-env.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from highway_env.road.lane import CircularLane, LineType, StraightLane
from highway_env.road.road import LaneIndex, RoadNetwork

from rift_env.config import IntersectionConfig
from rift_env.road.lane_graph import LaneGraph

N_ARMS = 4


def _rotation(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s], [s, c]])


def build_intersection_network(cfg: IntersectionConfig) -> RoadNetwork:
    """Build the highway-env :class:`RoadNetwork` of the Intersection scenario.

    Args:
        cfg: geometry (lane width, approach length, turn radius, speed limits).

    Returns:
        The road network; lanes are highway-env ``StraightLane`` and ``CircularLane`` objects.
    """
    w = cfg.lane_width
    r_right = cfg.right_turn_radius
    half = r_right + 1.5 * w  # distance from the centre to the junction's edge [m]
    r_left = half + 0.5 * w
    far = half + cfg.approach_length
    n, c, s = LineType.NONE, LineType.CONTINUOUS, LineType.STRIPED
    net = RoadNetwork()
    for k in range(N_ARMS):
        angle = np.radians(90 * k)
        rot = _rotation(angle)
        priority = 3 if k % 2 else 1
        nxt, prv, opp = (k + 1) % N_ARMS, (k - 1) % N_ARMS, (k + 2) % N_ARMS
        for offset, lines in ((0.5 * w, [c, s]), (1.5 * w, [n, c])):  # lane 0 inner, 1 outer
            net.add_lane(f"o{k}", f"ir{k}", StraightLane(
                rot @ np.array([offset, far]), rot @ np.array([offset, half]), width=w,
                line_types=lines, priority=priority, speed_limit=cfg.speed_limit))
        for offset in (0.5 * w, 1.5 * w):
            net.add_lane(f"ir{k}", f"il{opp}", StraightLane(
                rot @ np.array([offset, half]), rot @ np.array([offset, -half]), width=w,
                line_types=[n, n], priority=priority, speed_limit=cfg.speed_limit))
        net.add_lane(f"ir{k}", f"il{nxt}", CircularLane(
            rot @ np.array([0.5 * w - r_left, half]), r_left, angle, angle - np.pi / 2,
            clockwise=False, width=w, line_types=[n, n], priority=priority - 1,
            speed_limit=cfg.left_turn_speed_limit))
        net.add_lane(f"ir{k}", f"il{prv}", CircularLane(
            rot @ np.array([half, half]), r_right, angle + np.pi, angle + 1.5 * np.pi,
            width=w, line_types=[n, n], priority=priority, speed_limit=cfg.right_turn_speed_limit))
        # Exit of arm ``prv`` (built in this arm's frame, like highway-env).
        for offset, lines in ((0.5 * w, [c, s]), (1.5 * w, [n, c])):  # lane 0 inner, 1 outer
            net.add_lane(f"il{prv}", f"o{prv}", StraightLane(
                rot @ np.array([half, offset]), rot @ np.array([far, offset]), width=w,
                line_types=lines, priority=priority, speed_limit=cfg.speed_limit))
    return net


@dataclass(frozen=True)
class IntersectionScenario:
    """The Intersection road, its lane graph and where traffic enters and leaves."""

    config: IntersectionConfig
    network: RoadNetwork
    graph: LaneGraph

    @classmethod
    def build(cls, config: IntersectionConfig) -> IntersectionScenario:
        network = build_intersection_network(config)
        return cls(config=config, network=network, graph=LaneGraph(network))

    @property
    def entrance_lanes(self) -> list[LaneIndex]:
        """Approach lanes, where new vehicles enter."""
        return [(f"o{k}", f"ir{k}", i) for k in range(N_ARMS) for i in (0, 1)]

    @property
    def exit_lanes(self) -> list[LaneIndex]:
        return [(f"il{k}", f"o{k}", i) for k in range(N_ARMS) for i in (0, 1)]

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
