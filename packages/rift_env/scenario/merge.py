"""The Merge scenario: a three-lane motorway with an on-ramp whose acceleration lane ends, and an
off-ramp further on.

Roads (highway-env ``StraightLane``, ``SineLane`` and ``CircularLane``; lanes at ``y = i * lane_width``
along +x, lane 0 the outermost from the ramps' side):

* motorway ``m0 -> m1`` (before the merge), ``m1 -> m2`` (the merge: lanes 0-2 plus lane 3, the
  acceleration lane, which ends at ``m2``), ``m2 -> m3``, then the fork at ``m3``: ``m3 -> m4``
  straight on, or the off-ramp ``m3 -> x0`` (an arc diverging from lane 2) and ``x0 -> x1``;
* on-ramp ``r0 -> r1`` (parallel, ``2 * ramp_offset`` beyond the acceleration lane) and ``r1 -> m1``,
  a sine-shaped converging lane that joins the acceleration lane.

Ramp traffic must leave the acceleration lane for lane 2 before it ends (a mandatory lane change
with gap acceptance, :mod:`rift_env.sim.vehicles`); background vehicles bound for the off-ramp change
to lane 2 in time in the same way (``lane_change_goals``).
The AV starts on the motorway.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from highway_env.road.lane import CircularLane, LineType, SineLane, StraightLane
from highway_env.road.road import RoadNetwork

from rift_env.road.lane_graph import LaneGraph
from rift_env.scenario.base import AVRoute, Scenario, ScenarioConfig
from rift_env.validation import check_range

MOTORWAY_LANES = 3
VIEW_SIZE = 240.0  # [m] side of the rendered window around the AV


@dataclass(frozen=True)
class MergeConfig(ScenarioConfig):
    """Geometry of the Merge scenario."""

    lane_width: float = 4.0
    """[m]"""
    approach_length: float = 250.0
    """Motorway before the acceleration lane, and the on-ramp's length [m]."""
    converge_length: float = 80.0
    """Length of the on-ramp's converging (sine) section, part of ``approach_length`` [m]."""
    acceleration_lane_length: float = 150.0
    """[m]"""
    off_ramp_distance: float = 200.0
    """Motorway from the end of the acceleration lane to the off-ramp [m]."""
    exit_length: float = 200.0
    """Motorway after the off-ramp, and the off-ramp's straight part [m]."""
    off_ramp_radius: float = 150.0
    """Radius of the off-ramp's diverging arc [m]."""
    ramp_offset: float = 3.25
    """Half the lateral offset the converging section covers [m] (highway-env's merge amplitude)."""
    speed_limit: float = 25.0
    """Motorway speed limit [m/s] (90 km/h)."""
    ramp_speed_limit: float = 20.0
    """On- and off-ramp speed limit [m/s]."""
    cruise_speed: float = 18.0
    """Nominal cruising speed of a rule-following CBV [m/s]."""
    av_spawn_range: tuple[float, float] = (30.0, 120.0)

    def __post_init__(self) -> None:
        super().__post_init__()
        check_range("lane_width", self.lane_width, 2.5, 6.0)
        check_range("approach_length", self.approach_length, 100.0, 3000.0)
        check_range("converge_length", self.converge_length, 20.0, self.approach_length - 20.0)
        check_range("acceleration_lane_length", self.acceleration_lane_length, 30.0, 1000.0)
        check_range("off_ramp_distance", self.off_ramp_distance, 50.0, 3000.0)
        check_range("exit_length", self.exit_length, 50.0, 3000.0)
        check_range("off_ramp_radius", self.off_ramp_radius, 30.0, 2000.0)
        check_range("ramp_offset", self.ramp_offset, 0.5, 20.0)
        check_range("speed_limit", self.speed_limit, 5.0, 45.0)
        check_range("ramp_speed_limit", self.ramp_speed_limit, 5.0, 45.0)
        check_range("cruise_speed", self.cruise_speed, 0.5, self.speed_limit)
        check_range("av_spawn_range[1]", self.av_spawn_range[1], 0.0, self.approach_length - 10.0)


def build_merge_network(cfg: MergeConfig) -> RoadNetwork:
    """The Merge road network (see the module docstring)."""
    c, s, n = LineType.CONTINUOUS, LineType.STRIPED, LineType.NONE
    w, v = cfg.lane_width, cfg.speed_limit
    x1 = cfg.approach_length
    x2 = x1 + cfg.acceleration_lane_length
    x3 = x2 + cfg.off_ramp_distance
    x4 = x3 + cfg.exit_length
    edges = [[c, s], [n, s], [n, c]]
    net = RoadNetwork()
    for i in range(MOTORWAY_LANES):
        y = i * w
        merge_lines = [edges[i][0], s] if i == MOTORWAY_LANES - 1 else edges[i]
        for (a, b), (xa, xb), lines in ((("m0", "m1"), (0.0, x1), edges[i]), (("m1", "m2"), (x1, x2), merge_lines),
                                        (("m2", "m3"), (x2, x3), edges[i]), (("m3", "m4"), (x3, x4), edges[i])):
            net.add_lane(a, b, StraightLane([xa, y], [xb, y], width=w, line_types=lines, speed_limit=v))
    y_acc = MOTORWAY_LANES * w
    net.add_lane("m1", "m2", StraightLane([x1, y_acc], [x2, y_acc], width=w, line_types=[n, c],
                                          speed_limit=cfg.ramp_speed_limit))
    # On-ramp: straight and parallel, then a half sine period down to the acceleration lane.
    x_converge = x1 - cfg.converge_length
    y_ramp = y_acc + 2.0 * cfg.ramp_offset
    net.add_lane("r0", "r1", StraightLane([0.0, y_ramp], [x_converge, y_ramp], width=w, line_types=[c, c],
                                          speed_limit=cfg.ramp_speed_limit))
    net.add_lane("r1", "m1", SineLane([x_converge, y_acc + cfg.ramp_offset], [x1, y_acc + cfg.ramp_offset],
                                      cfg.ramp_offset, np.pi / cfg.converge_length, np.pi / 2, width=w,
                                      line_types=[c, c], speed_limit=cfg.ramp_speed_limit))
    # Off-ramp: an arc leaving lane 2 to the side of positive y, then straight.
    y_out = (MOTORWAY_LANES - 1) * w
    radius = cfg.off_ramp_radius
    angle = np.radians(20.0)
    arc = CircularLane([x3, y_out + radius], radius, -np.pi / 2, -np.pi / 2 + angle, clockwise=True, width=w,
                       line_types=[c, c], speed_limit=cfg.ramp_speed_limit)
    net.add_lane("m3", "x0", arc)
    end, heading = arc.position(arc.length, 0.0), arc.heading_at(arc.length)
    net.add_lane("x0", "x1", StraightLane(end, end + cfg.exit_length * np.array([np.cos(heading), np.sin(heading)]),
                                          width=w, line_types=[c, c], speed_limit=cfg.ramp_speed_limit))
    return net


@dataclass(frozen=True)
class MergeScenario(Scenario):
    """The Merge road; traffic enters at the start of the motorway and of the on-ramp."""

    @classmethod
    def build(cls, config: MergeConfig) -> MergeScenario:
        """The Merge scenario of ``config``: entrances at the start of the motorway and of the on-ramp,
        exits at the motorway's end and the ramp's exit."""
        network = build_merge_network(config)
        graph = LaneGraph(network)
        motorway = tuple(("m0", "m1", i) for i in range(MOTORWAY_LANES))
        exits = tuple(("m3", "m4", i) for i in range(MOTORWAY_LANES)) + (("x0", "x1", 0),)
        return cls(name="merge", config=config, network=network, graph=graph,
                   entrance_lanes=motorway + (("r0", "r1", 0),), exit_lanes=exits,
                   spawn_lanes=tuple(graph.lane_indices), speed_limit=config.speed_limit,
                   cruise_speed=config.cruise_speed,
                   render_bounds=(-VIEW_SIZE / 2, -VIEW_SIZE / 2, VIEW_SIZE / 2, VIEW_SIZE / 2), follow_av=True,
                   lane_change_goals=True)

    def av_route(self, rng: np.random.Generator) -> AVRoute:
        """The AV starts on a motorway lane (it keeps its lane, so never on the ramp)."""
        start = self.entrance_lanes[int(rng.integers(MOTORWAY_LANES))]
        lanes = self.bv_route(start, rng)
        s = float(rng.uniform(*self.config.av_spawn_range))
        return AVRoute(tuple(lanes), s, 0.8 * self.speed_limit)


def build(config: MergeConfig) -> MergeScenario:
    """The registered builder."""
    return MergeScenario.build(config)


__all__ = ["MergeConfig", "MergeScenario", "build", "build_merge_network"]
