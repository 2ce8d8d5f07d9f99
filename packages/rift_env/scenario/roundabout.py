"""The Roundabout scenario: a two-lane roundabout with four two-lane arms.

The ring follows highway-env's roundabout (centre ``(0, 0)``, lanes of radius 20 and 24 m, traffic in
the direction of decreasing polar angle, one road between each entry and the next exit). Each arm has
two entry and two exit lanes 2 and 6 m off its axis; unlike highway-env's, whose entries meet the
ring with a kink, every entry is a circular arc tangent to its approach and to its ring lane, and every
exit likewise, so that all joints are smooth: the inner entry lane (0) joins the inner ring lane (0),
the outer one the outer ring lane, and both arcs of an arm share one centre. The entry node of arm
``k`` (``"se"``, ``"ee"``, ``"ne"``, ``"we"``) lies at polar angle ``entry_angle - 90 k`` deg and its exit
node (``"sx"``, ...) at ``180 - entry_angle - 90 k`` deg.

Roads of arm ``k`` (``k`` in ``s, e, n, w``): approach ``ka -> ki``, entry arcs ``ki -> ke``, the ring
``ke -> (next exit) -> ...``, exit arcs ``kx -> ko``, exit ``ko -> kf``. Traffic enters at the outer end
of the approaches and leaves at the end of the exits, by any exit including its own (a U-turn); ring
traffic has priority (higher lane priority), entering traffic yields (:mod:`rift_env.sim.junction`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from highway_env.road.lane import CircularLane, LineType, StraightLane
from highway_env.road.road import LaneIndex, RoadNetwork

from rift_env.road.lane_graph import LaneGraph
from rift_env.scenario.base import Scenario, ScenarioConfig
from rift_env.validation import check_range

ARMS = ("s", "e", "n", "w")  # in the order ring traffic passes them
RING_PRIORITY, ENTRY_PRIORITY = 3, 1
RENDER_BOUNDS = (-90.0, -90.0, 90.0, 90.0)  # [m]


@dataclass(frozen=True)
class RoundaboutConfig(ScenarioConfig):
    """Geometry of the Roundabout scenario."""

    ring_radius: float = 20.0
    """Radius of the inner ring lane [m] (the outer one is ``lane_width`` larger)."""
    lane_width: float = 4.0
    """[m]"""
    arm_offset: float = 2.0
    """Distance of the inner entry and exit lanes from the arm's axis [m]."""
    entry_angle_deg: float = 60.0
    """Polar angle of arm 0's entry node (arm 0 lies on the +y axis) [deg]; the arcs' radii follow."""
    approach_length: float = 140.0
    """Length of every approach and exit road [m]."""
    speed_limit: float = 13.9
    """Speed limit on approaches and exits [m/s]."""
    ring_speed_limit: float = 8.0
    """Speed limit on the ring and the entry and exit arcs [m/s]."""
    cruise_speed: float = 8.0
    """Nominal cruising speed of a rule-following CBV [m/s]."""

    def __post_init__(self) -> None:
        super().__post_init__()
        check_range("ring_radius", self.ring_radius, 8.0, 200.0)
        check_range("lane_width", self.lane_width, 2.5, 6.0)
        check_range("arm_offset", self.arm_offset, 0.5 * self.lane_width, self.ring_radius / 2)
        check_range("entry_angle_deg", self.entry_angle_deg, 30.0, 80.0)
        check_range("approach_length", self.approach_length, 40.0, 2000.0)
        check_range("speed_limit", self.speed_limit, 1.0, 40.0)
        check_range("ring_speed_limit", self.ring_speed_limit, 1.0, self.speed_limit)
        check_range("cruise_speed", self.cruise_speed, 0.5, self.speed_limit)
        check_range("av_spawn_range[1]", self.av_spawn_range[1], 0.0, self.approach_length - 10.0)


def _rotate(angle: float, p) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s], [s, c]]) @ np.asarray(p, dtype=np.float64)


def entry_join_distance(cfg: RoundaboutConfig) -> float:
    """Distance from the centre, along an arm, where the entry and exit arcs meet the arm's lanes [m]."""
    theta = np.radians(cfg.entry_angle_deg)
    rho = (cfg.ring_radius * np.cos(theta) - cfg.arm_offset) / (1.0 - np.cos(theta))
    return float((cfg.ring_radius + rho) * np.sin(theta))


def add_roundabout(net: RoadNetwork, cfg: RoundaboutConfig, prefix: str = "", centre=(0.0, 0.0)) -> None:
    """Add the ring and the entry and exit arcs of a roundabout centred at ``centre``; arm ``k``'s
    approach lanes must end at node ``f"{prefix}{k}i"`` and its exit lanes start at ``f"{prefix}{k}o"``,
    :func:`entry_join_distance` from the centre, ``arm_offset`` and ``arm_offset + lane_width`` off the
    arm's axis (``k`` in ``s, e, n, w``)."""
    c, s, n = LineType.CONTINUOUS, LineType.STRIPED, LineType.NONE
    w, theta = cfg.lane_width, np.radians(cfg.entry_angle_deg)
    radii = (cfg.ring_radius, cfg.ring_radius + w)
    offsets = (cfg.arm_offset, cfg.arm_offset + w)
    origin = np.asarray(centre, dtype=np.float64)
    # Tangent arcs: a circle of radius rho tangent to the line x = x_j and externally tangent to the ring
    # lane of radius R at polar angle theta has its centre at (R + rho)(cos, sin)(theta).
    rho = [(radius * np.cos(theta) - x) / (1.0 - np.cos(theta)) for radius, x in zip(radii, offsets, strict=True)]
    arc_centre = (radii[0] + rho[0]) * np.array([np.cos(theta), np.sin(theta)])  # the same for both lanes
    edge_lines = ([c, s], [n, c])
    for k, arm in enumerate(ARMS):
        rot = -np.pi / 2 * k
        for j in (0, 1):
            net.add_lane(f"{prefix}{arm}i", f"{prefix}{arm}e", CircularLane(
                origin + _rotate(rot, arc_centre), rho[j], np.pi + rot, np.pi + theta + rot, clockwise=True,
                width=w, line_types=[n, n], priority=ENTRY_PRIORITY, speed_limit=cfg.ring_speed_limit))
            net.add_lane(f"{prefix}{arm}x", f"{prefix}{arm}o", CircularLane(
                origin + _rotate(rot, arc_centre * np.array([-1.0, 1.0])), rho[j], -theta + rot, rot, clockwise=True,
                width=w, line_types=[n, n], priority=RING_PRIORITY, speed_limit=cfg.ring_speed_limit))
    # The ring, in the direction of decreasing polar angle: entry of arm k, exit of arm k + 1, ...
    nodes, angles = [], []
    for k, arm in enumerate(ARMS):
        nodes += [f"{prefix}{arm}e", f"{prefix}{ARMS[(k + 1) % 4]}x"]
        angles += [theta - np.pi / 2 * k, np.pi - theta - np.pi / 2 * (k + 1)]
    angles.append(angles[0] - 2 * np.pi)
    nodes.append(nodes[0])
    for i in range(len(nodes) - 1):
        for j in (0, 1):
            net.add_lane(nodes[i], nodes[i + 1], CircularLane(
                origin, radii[j], angles[i], angles[i + 1], clockwise=False, width=w, line_types=edge_lines[j],
                priority=RING_PRIORITY, speed_limit=cfg.ring_speed_limit))


def build_roundabout_network(cfg: RoundaboutConfig) -> RoadNetwork:
    """The Roundabout road network (see the module docstring)."""
    c, s, n = LineType.CONTINUOUS, LineType.STRIPED, LineType.NONE
    w = cfg.lane_width
    y_join = entry_join_distance(cfg)
    far = y_join + cfg.approach_length
    edge_lines = ([c, s], [n, c])
    net = RoadNetwork()
    for k, arm in enumerate(ARMS):
        rot = -np.pi / 2 * k
        for j in (0, 1):
            x = cfg.arm_offset + j * w
            net.add_lane(f"{arm}a", f"{arm}i", StraightLane(_rotate(rot, [x, far]), _rotate(rot, [x, y_join]),
                                                            width=w, line_types=edge_lines[j], priority=ENTRY_PRIORITY,
                                                            speed_limit=cfg.speed_limit))
            net.add_lane(f"{arm}o", f"{arm}f", StraightLane(_rotate(rot, [-x, y_join]), _rotate(rot, [-x, far]),
                                                            width=w, line_types=edge_lines[j], priority=RING_PRIORITY,
                                                            speed_limit=cfg.speed_limit))
    add_roundabout(net, cfg)
    return net


@dataclass(frozen=True)
class RoundaboutScenario(Scenario):
    """The Roundabout road; traffic enters at the approaches and takes any exit."""

    @classmethod
    def build(cls, config: RoundaboutConfig) -> RoundaboutScenario:
        """The Roundabout scenario of ``config``: entrances on the approaches, exits on every arm."""
        network = build_roundabout_network(config)
        graph = LaneGraph(network)
        entrances: tuple[LaneIndex, ...] = tuple((f"{a}a", f"{a}i", j) for a in ARMS for j in (0, 1))
        exits: tuple[LaneIndex, ...] = tuple((f"{a}o", f"{a}f", j) for a in ARMS for j in (0, 1))
        return cls(name="roundabout", config=config, network=network, graph=graph, entrance_lanes=entrances,
                   exit_lanes=exits, spawn_lanes=tuple(graph.lane_indices), speed_limit=config.speed_limit,
                   cruise_speed=config.cruise_speed, render_bounds=RENDER_BOUNDS)


def build(config: RoundaboutConfig) -> RoundaboutScenario:
    """The registered builder."""
    return RoundaboutScenario.build(config)


__all__ = ["RoundaboutConfig", "RoundaboutScenario", "build", "build_roundabout_network"]
