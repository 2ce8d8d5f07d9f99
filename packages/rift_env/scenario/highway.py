"""The Highway scenario: a four-lane carriageway with a left and a right curve.

Roads ``h0 -> h1 -> ... -> h5`` alternate straight sections and curves (highway-env ``StraightLane`` and
``CircularLane``, one road per section with ``lanes`` lanes); lane ``i`` of a road continues as lane ``i`` of the next. Traffic enters at the start of
every lane and leaves at the end; background vehicles change lanes with MOBIL, the AV keeps its lane.
A CBV sees its own lane and every other lane of its road as reference lines, so a CBV in one of the
middle lanes of the four has four.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from highway_env.road.lane import AbstractLane, CircularLane, LineType, StraightLane
from highway_env.road.road import RoadNetwork

from rift_env.road.lane_graph import LaneGraph
from rift_env.scenario.base import AVRoute, Scenario, ScenarioConfig
from rift_env.validation import check_int, check_range

VIEW_SIZE = 240.0  # [m] side of the rendered window around the AV
SPAWN_ROADS = ("h0",)  # background vehicles start on the first section, around the AV


@dataclass(frozen=True)
class HighwayConfig(ScenarioConfig):
    """Geometry of the Highway scenario."""

    lanes: int = 4
    """Lanes in the direction of travel."""
    lane_width: float = 4.0
    """[m]"""
    straight_length: float = 250.0
    """Length of each of the three straight sections [m]."""
    curve_radius: float = 400.0
    """Radius of the centre of lane 0 in both curves [m]."""
    curve_angle_deg: float = 30.0
    """Turning angle of each curve [deg]."""
    speed_limit: float = 25.0
    """[m/s] (90 km/h)"""
    cruise_speed: float = 20.0
    """Nominal cruising speed of a rule-following CBV [m/s]."""
    av_spawn_range: tuple[float, float] = (30.0, 120.0)

    def __post_init__(self) -> None:
        super().__post_init__()
        check_int("lanes", self.lanes, 2, 6)
        check_range("lane_width", self.lane_width, 2.5, 6.0)
        check_range("straight_length", self.straight_length, 100.0, 5000.0)
        check_range("curve_radius", self.curve_radius, 50.0 + self.lanes * self.lane_width, 5000.0)
        check_range("curve_angle_deg", self.curve_angle_deg, 0.0, 90.0, low_open=True)
        check_range("speed_limit", self.speed_limit, 5.0, 45.0)
        check_range("cruise_speed", self.cruise_speed, 0.5, self.speed_limit)
        check_range("av_spawn_range[1]", self.av_spawn_range[1], 0.0, self.straight_length - 10.0)


def _lane_lines(i: int, lanes: int) -> list[LineType]:
    """highway-env's line types of lane ``i``: a continuous edge on the outer sides, stripes between."""
    c, s, n = LineType.CONTINUOUS, LineType.STRIPED, LineType.NONE
    return [c if i == 0 else n, c if i == lanes - 1 else s]


def build_highway_network(cfg: HighwayConfig) -> RoadNetwork:
    """The carriageway: straight, left curve, straight, right curve, straight (from ``x = 0`` along +x).

    As in highway-env's ``straight_road_network``, lane ``i`` lies ``i * lane_width`` from lane 0 on the
    side of the lanes' positive lateral coordinate; the innermost lane of each curve has ``curve_radius``.
    """
    net = RoadNetwork()
    w, n_lanes = cfg.lane_width, cfg.lanes
    angle = np.radians(cfg.curve_angle_deg)
    outer = cfg.curve_radius + (n_lanes - 1) * w
    position, heading = np.zeros(2), 0.0  # of lane 0's centre line
    for k, kind in enumerate(("straight", "ccw", "straight", "cw", "straight")):
        forward = np.array([np.cos(heading), np.sin(heading)])
        lateral = np.array([-np.sin(heading), np.cos(heading)])  # positive lateral coordinate
        lanes: list[AbstractLane] = []
        for i in range(n_lanes):
            start = position + i * w * lateral
            lines = _lane_lines(i, n_lanes)
            if kind == "straight":
                lane: AbstractLane = StraightLane(start, start + cfg.straight_length * forward, width=w,
                                                  line_types=lines, speed_limit=cfg.speed_limit)
            else:
                ccw = kind == "ccw"  # heading increases; the centre lies on the lanes' side
                centre = position + outer * lateral if ccw else position - cfg.curve_radius * lateral
                radius = outer - i * w if ccw else cfg.curve_radius + i * w
                phase = float(np.arctan2(*(start - centre)[::-1]))
                lane = CircularLane(centre, radius, phase, phase + (angle if ccw else -angle), clockwise=ccw,
                                    width=w, line_types=lines, speed_limit=cfg.speed_limit)
            lanes.append(lane)
            net.add_lane(f"h{k}", f"h{k + 1}", lane)
        position = np.asarray(lanes[0].position(lanes[0].length, 0.0), dtype=np.float64)
        heading = float(lanes[0].heading_at(lanes[0].length))
    return net


@dataclass(frozen=True)
class HighwayScenario(Scenario):
    """The Highway road; the AV starts in a random lane of the first section and drives to the end."""

    @classmethod
    def build(cls, config: HighwayConfig) -> HighwayScenario:
        """The Highway scenario of ``config``: entrances at the start of the first section, exits at the
        end of the last one."""
        network = build_highway_network(config)
        graph = LaneGraph(network)
        entrances = tuple(("h0", "h1", i) for i in range(config.lanes))
        exits = tuple(("h4", "h5", i) for i in range(config.lanes))
        return cls(name="highway", config=config, network=network, graph=graph, entrance_lanes=entrances,
                   exit_lanes=exits, spawn_lanes=tuple(idx for idx in graph.lane_indices if idx[0] in SPAWN_ROADS),
                   speed_limit=config.speed_limit,
                   cruise_speed=config.cruise_speed, render_bounds=(-VIEW_SIZE / 2, -VIEW_SIZE / 2,
                                                                    VIEW_SIZE / 2, VIEW_SIZE / 2),
                   follow_av=True)

    def av_route(self, rng: np.random.Generator) -> AVRoute:
        """The base route (:meth:`Scenario.av_route`), started at 80 % of the speed limit."""
        route = super().av_route(rng)
        return AVRoute(route.lanes, route.s, 0.8 * self.speed_limit)


def build(config: HighwayConfig) -> HighwayScenario:
    """The registered builder."""
    return HighwayScenario.build(config)


__all__ = ["HighwayConfig", "HighwayScenario", "build", "build_highway_network"]
