"""The Town scenario: a 3 x 3 grid of eight junctions and a roundabout, with long AV routes.

Cells ``(i, j)`` (column, row) lie ``block_length`` apart. The four corners are T junctions, the four
edge middles 4-way junctions, the centre a two-lane roundabout (:mod:`rift_env.scenario.roundabout`).
Every road has two lanes per direction. The middle row is a short arterial road
(``arterial_speed_limit``); east-west roads (the arterial and the map's top and bottom edges) have
priority at the junctions and north-south roads yield, so traffic meets both.
Every boundary cell has one arm leaving the map (``edge_length`` long), where traffic enters and
leaves.

The AV drives one of the shortest routes between two map edges that are ``av_route_length`` long and
cross at least ``min_av_junctions`` junctions (the roundabout counts once); background vehicles are
spread over the lanes near the AV's route (around the AV, as in the paper's scheme) and enter at the
map's edges. The view follows the AV.

Junction arms are numbered as in :mod:`rift_env.scenario.junctions` (0: +y, 1: -x, 2: -y, 3: +x).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import cast

import numpy as np
from highway_env.road.lane import LineType, StraightLane
from highway_env.road.road import LaneIndex, RoadNetwork

from rift_env.road.geometry import lane_positions
from rift_env.road.lane_graph import LaneGraph
from rift_env.scenario.base import AVRoute, Scenario, ScenarioConfig
from rift_env.scenario.junctions import JunctionGeometry, add_junction, arm_end
from rift_env.scenario.roundabout import ARMS as ROUNDABOUT_ARMS
from rift_env.scenario.roundabout import RoundaboutConfig, add_roundabout, entry_join_distance
from rift_env.validation import check_int, check_interval, check_range

GRID = 3
CENTRE = (1, 1)
ROUNDABOUT_ARM = {0: "s", 3: "e", 2: "n", 1: "w"}  # junction arm -> the roundabout's arm name
DIRECTIONS = {0: (0, 1), 1: (-1, 0), 2: (0, -1), 3: (1, 0)}  # arm -> grid step
HIGH, LOW = 3, 1  # lane priorities of roads with and without the right of way
VIEW_SIZE = 200.0  # [m] side of the rendered window around the AV
SPAWN_RADIUS = 60.0  # [m] background vehicles start on lanes this close to the AV's route
SPAWN_AHEAD = 400.0  # [m] ... within this distance ahead of the AV along it


@dataclass(frozen=True)
class TownConfig(ScenarioConfig):
    """Geometry and routes of the Town scenario."""

    episode_duration_s: float = 150.0
    block_length: float = 240.0
    """Distance between neighbouring junction centres [m]."""
    edge_length: float = 120.0
    """Length of the roads leaving the map [m]."""
    lane_width: float = 4.0
    """[m]"""
    speed_limit: float = 13.9
    """Speed limit of the town roads [m/s] (50 km/h)."""
    arterial_speed_limit: float = 16.7
    """Speed limit of the arterial (middle row) [m/s] (60 km/h)."""
    cruise_speed: float = 10.0
    """Nominal cruising speed of a rule-following CBV [m/s]."""
    av_route_length: tuple[float, float] = (600.0, 1500.0)
    """Lengths of the AV's routes [m]."""
    min_av_junctions: int = 4
    """Junctions (and the roundabout) an AV route crosses at least."""
    av_spawn_range: tuple[float, float] = (10.0, 60.0)

    def __post_init__(self) -> None:
        super().__post_init__()
        check_range("lane_width", self.lane_width, 3.0, 5.0)
        roundabout_size = entry_join_distance(self.roundabout_config()) + JunctionGeometry(self.lane_width).half
        check_range("block_length", self.block_length, roundabout_size + 60.0, 2000.0)
        check_range("edge_length", self.edge_length, 40.0, 2000.0)
        check_range("speed_limit", self.speed_limit, 1.0, 40.0)
        check_range("arterial_speed_limit", self.arterial_speed_limit, 1.0, 40.0)
        check_range("cruise_speed", self.cruise_speed, 0.5, self.speed_limit)
        check_interval("av_route_length", self.av_route_length, 50.0, 20000.0)
        check_int("min_av_junctions", self.min_av_junctions, 0, 20)
        check_range("av_spawn_range[1]", self.av_spawn_range[1], 0.0, self.edge_length - 10.0)

    def roundabout_config(self) -> RoundaboutConfig:
        """The config of the central roundabout: this Town's lane width and speed limit."""
        return RoundaboutConfig(lane_width=self.lane_width, arm_offset=self.lane_width / 2,
                                speed_limit=self.speed_limit)


def _prefix(cell: tuple[int, int]) -> str:
    return "rb:" if cell == CENTRE else f"j{cell[0]}{cell[1]}:"


def _arms(cell: tuple[int, int]) -> tuple[int, ...]:
    """Arms of a cell: towards its grid neighbours, plus one leaving the map on the boundary."""
    i, j = cell
    inner = tuple(k for k, (di, dj) in DIRECTIONS.items() if 0 <= i + di < GRID and 0 <= j + dj < GRID)
    if cell == CENTRE:
        return inner
    if j == GRID - 1 or (j == 0):
        outward = 0 if j == GRID - 1 else 2  # top and bottom rows leave upwards and downwards
    else:
        outward = 1 if i == 0 else 3  # the middle row (the arterial) leaves sideways
    return tuple(sorted(set(inner) | {outward}))


def _outward_arm(cell: tuple[int, int]) -> int | None:
    i, j = cell
    if cell == CENTRE:
        return None
    missing = [k for k in _arms(cell) if not (0 <= i + DIRECTIONS[k][0] < GRID and 0 <= j + DIRECTIONS[k][1] < GRID)]
    return missing[0]


def _priority(cell: tuple[int, int], arm: int) -> int:
    """East-west roads (the arterial and the map's top and bottom edges) have priority, north-south roads
    yield."""
    return HIGH if arm in (1, 3) else LOW


def _node(cell: tuple[int, int], arm: int, incoming: bool) -> str:
    if cell == CENTRE:
        return f"rb:{ROUNDABOUT_ARM[arm]}{'i' if incoming else 'o'}"
    return f"{_prefix(cell)}{'in' if incoming else 'out'}{arm}"


def build_town_network(cfg: TownConfig) -> RoadNetwork:
    """The Town road network (see the module docstring)."""
    c, s, n = LineType.CONTINUOUS, LineType.STRIPED, LineType.NONE
    geometry = JunctionGeometry(lane_width=cfg.lane_width)
    roundabout = cfg.roundabout_config()
    reach = {cell: entry_join_distance(roundabout) if cell == CENTRE else geometry.half
             for cell in np.ndindex(GRID, GRID)}
    centres = {cell: np.array(cell, dtype=np.float64) * cfg.block_length for cell in np.ndindex(GRID, GRID)}
    net = RoadNetwork()

    def speed(cell, arm) -> float:
        return cfg.arterial_speed_limit if cell[1] == 1 and arm in (1, 3) else cfg.speed_limit

    def road(start: str, end: str, lanes: list[tuple[np.ndarray, np.ndarray]], limit: float, priority: int) -> None:
        for lane, (a, b) in enumerate(lanes):
            net.add_lane(start, end, StraightLane(a, b, width=cfg.lane_width, line_types=[c, s] if lane == 0 else [n, c],
                                                  priority=priority, speed_limit=limit))

    for cell in np.ndindex(GRID, GRID):
        centre, arms = centres[cell], _arms(cell)
        if cell == CENTRE:
            add_roundabout(net, roundabout, prefix="rb:", centre=centre)
        else:
            add_junction(net, _prefix(cell), centre, arms, geometry, {k: _priority(cell, k) for k in arms},
                         cfg.speed_limit)
        for arm in arms:
            limit, priority = speed(cell, arm), _priority(cell, arm)
            di, dj = DIRECTIONS[arm]
            other = (cell[0] + di, cell[1] + dj)
            if 0 <= other[0] < GRID and 0 <= other[1] < GRID:  # towards a neighbour: its incoming lanes
                back = (arm + 2) % 4
                lanes = [(arm_end(centre, arm, geometry, False, j, reach[cell]),
                          arm_end(centres[other], back, geometry, True, j, reach[other])) for j in (0, 1)]
                road(_node(cell, arm, False), _node(other, back, True), lanes, limit, _priority(other, back))
            else:  # the map's edge: traffic enters and leaves here
                far = reach[cell] + cfg.edge_length
                road(f"{_prefix(cell)}edge{arm}", _node(cell, arm, True),
                     [(arm_end(centre, arm, geometry, True, j, far), arm_end(centre, arm, geometry, True, j, reach[cell]))
                      for j in (0, 1)], limit, priority)
                road(_node(cell, arm, False), f"{_prefix(cell)}leave{arm}",
                     [(arm_end(centre, arm, geometry, False, j, reach[cell]), arm_end(centre, arm, geometry, False, j, far))
                      for j in (0, 1)], limit, priority)
    return net


@dataclass(frozen=True)
class TownScenario(Scenario):
    """The Town road with its long AV routes."""

    @classmethod
    def build(cls, config: TownConfig) -> TownScenario:
        """The Town scenario of ``config``: entrances and exits where the grid's arms leave the map.

        Raises:
            ValueError: no AV route meets ``av_route_length`` and ``min_av_junctions``.
        """
        network = build_town_network(config)
        graph = LaneGraph(network)
        entrances, exits = [], []
        for cell in np.ndindex(GRID, GRID):
            arm = _outward_arm(cell)
            if arm is None:
                continue
            entrances += [(f"{_prefix(cell)}edge{arm}", _node(cell, arm, True), j) for j in (0, 1)]
            exits += [(_node(cell, arm, False), f"{_prefix(cell)}leave{arm}", j) for j in (0, 1)]
        scenario = cls(name="town", config=config, network=network, graph=graph, entrance_lanes=tuple(entrances),
                       exit_lanes=tuple(exits), spawn_lanes=tuple(graph.lane_indices), speed_limit=config.speed_limit,
                       cruise_speed=config.cruise_speed,
                       render_bounds=(-VIEW_SIZE / 2, -VIEW_SIZE / 2, VIEW_SIZE / 2, VIEW_SIZE / 2), follow_av=True)
        if not scenario.av_routes:
            raise ValueError("no AV route of the Town meets av_route_length and min_av_junctions; relax them")
        return scenario

    @staticmethod
    def junctions_crossed(lanes: tuple[LaneIndex, ...]) -> int:
        """Junctions (the roundabout once) a lane route passes through: distinct cells of the lanes that
        start where a junction's incoming lanes end (its movements, or the roundabout's entry arcs)."""
        entries = {f"{arm}i" for arm in ROUNDABOUT_ARMS}
        cells = [a.split(":")[0] for a, _, _ in lanes if ":" in a
                 and (a.split(":")[1].startswith("in") or a.split(":")[1] in entries)]
        return len(dict.fromkeys(cells))

    @cached_property
    def av_routes(self) -> tuple[tuple[LaneIndex, ...], ...]:
        """Every shortest route between an entrance and an exit of another cell that meets the config."""
        low, high = cast(TownConfig, self.config).av_route_length
        out = []
        for start in self.entrance_lanes:
            for goal in self.exit_lanes:
                if goal[0].split(":")[0] == start[0].split(":")[0]:
                    continue
                route = self.graph.shortest_route(start, goal)
                if route is None:
                    continue
                length = route.length + self.graph.lengths[goal]
                if low <= length <= high and \
                        self.junctions_crossed(route.lanes) >= cast(TownConfig, self.config).min_av_junctions:
                    out.append(route.lanes)
        return tuple(out)

    def av_route(self, rng: np.random.Generator) -> AVRoute:
        """A uniformly chosen route of :attr:`av_routes`, from ``av_spawn_range`` on its entrance."""
        lanes = self.av_routes[int(rng.integers(len(self.av_routes)))]
        s = float(rng.uniform(*self.config.av_spawn_range))
        return AVRoute(lanes, s, 0.8 * float(self.graph.lanes[lanes[0]].speed_limit))

    def initial_bv_lanes(self, av: AVRoute) -> tuple[LaneIndex, ...]:
        """Lanes with a point within ``SPAWN_RADIUS`` of the AV's route's first ``SPAWN_AHEAD`` metres."""
        path = self.graph.path(av.lanes)
        route_points = path.positions(np.arange(av.s, min(av.s + SPAWN_AHEAD, path.length), 10.0))
        near = []
        for idx in self.graph.lane_indices:
            lane = self.graph.lanes[idx]
            pts = lane_positions(lane, np.linspace(0.0, lane.length, max(2, int(lane.length / 10.0) + 1)))
            d = np.linalg.norm(pts[:, None, :] - route_points[None, :, :], axis=-1).min()
            if d <= SPAWN_RADIUS:
                near.append(idx)
        return tuple(near) or self.spawn_lanes


def build(config: TownConfig) -> TownScenario:
    """The registered builder."""
    return TownScenario.build(config)


__all__ = ["TownConfig", "TownScenario", "build", "build_town_network"]
