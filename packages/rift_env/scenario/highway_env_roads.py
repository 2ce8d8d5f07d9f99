"""Any highway-env road network as a scenario: ``scenario="highway-env:ENV_ID"``.

The road is built by highway-env's own environment ``ENV_ID`` (its ``_make_road`` or ``_create_road``, so the network is
exactly highway-env's), then read from the geometry alone:

* entrances: lanes without a predecessor in the lane graph (traffic enters there);
* exits: lanes without a successor on a road whose lanes all end there (the end of the road; a lane
  that ends beside a continuing one, such as an acceleration lane, is an *ending lane*, left by a
  mandatory lane change);
* junction right of way: from the lane graph's conflicts (:mod:`rift_env.sim.junction`);
* the speed limit: the largest lane speed limit; the cruising speed 72 % of it (as on the
  Intersection, 10 of 13.9 m/s).

highway-env's vehicles are not used: the traffic is this simulator's. Works for ``intersection-v0``,
``roundabout-v0``, ``merge-v0``, ``highway-v0``, ``exit-v0``, ``u-turn-v0`` and others whose road the
environment builds in ``_make_road``.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from functools import cache
from typing import Any

import gymnasium as gym

from rift_env.road.lane_graph import LaneGraph
from rift_env.scenario.base import Scenario, ScenarioConfig, network_bounds

CRUISE_FRACTION = 10.0 / 13.9  # cruising speed as a fraction of the speed limit (the Intersection's)
VIEW_SIZE = 240.0  # [m] windows around the AV on roads larger than this
SPAWN_RADIUS = 200.0  # [m] on roads larger than VIEW_SIZE, background vehicles start this close to the AV
MAX_LANE_LENGTH = 1000.0  # [m] longer straight lanes (highway-v0: 10 km) are cut to this, to keep traffic dense


@dataclass(frozen=True)
class HighwayEnvRoadConfig(ScenarioConfig):
    """A highway-env environment's road."""

    env_id: str = "roundabout-v0"
    """The highway-env Gymnasium id whose road network is used."""
    env_config: tuple[tuple[str, object], ...] = field(default=())
    """highway-env config overrides that change the road (e.g. ``(("lanes_count", 3),)``), as pairs."""
    av_spawn_range: tuple[float, float] = (5.0, 30.0)

    def __post_init__(self) -> None:
        super().__post_init__()
        if not isinstance(self.env_id, str) or not self.env_id:
            raise ValueError(f"env_id must be a highway-env environment id, got {self.env_id!r}")
        if not isinstance(self.env_config, tuple) or not all(
                isinstance(p, tuple) and len(p) == 2 and isinstance(p[0], str) for p in self.env_config):
            raise ValueError(f"env_config must be a tuple of (key, value) pairs, got {self.env_config!r}")


@cache
def highway_env_ids() -> frozenset[str]:
    """The Gymnasium ids of highway-env's environments."""
    import highway_env  # noqa: F401  (registers highway-env's environments)

    return frozenset(k for k, v in gym.registry.items()
                     if isinstance(v.entry_point, str) and v.entry_point.startswith("highway_env"))


@cache
def _network(env_id: str, env_config: tuple[tuple[str, object], ...]):
    if env_id not in highway_env_ids():
        raise ValueError(f"{env_id!r} is not a highway-env environment; highway-env's are {sorted(highway_env_ids())}")
    env: Any = gym.make(env_id, config=dict(env_config)).unwrapped  # a highway-env env (untyped)
    make_road = getattr(env, "_make_road", None) or getattr(env, "_create_road", None)
    if make_road is None:
        raise ValueError(f"{env_id!r} is not a highway-env road environment (it has no _make_road/_create_road)")
    make_road()
    network = env.road.network
    env.close()
    for lanes in network.graph.values():
        for road in lanes.values():
            for lane in road:
                if getattr(lane, "length", 0.0) > MAX_LANE_LENGTH and hasattr(lane, "end") and hasattr(lane, "direction"):
                    lane.end = lane.start + MAX_LANE_LENGTH * lane.direction
                    lane.length = MAX_LANE_LENGTH
    return network


def build(config: HighwayEnvRoadConfig) -> Scenario:
    """The scenario of ``config.env_id``'s road (see the module docstring)."""
    network = _network(config.env_id, config.env_config)
    # (the scenario's name carries the env id; EnvConfig checks that both agree)
    graph = LaneGraph(network)
    entrances = tuple(idx for idx in graph.lane_indices if not graph.predecessors(idx))
    exits = tuple(idx for idx in graph.lane_indices if not graph.successors(idx)
                  and not any(graph.successors((idx[0], idx[1], i)) for i in range(len(network.graph[idx[0]][idx[1]]))))
    if not entrances or not exits:
        raise ValueError(f"the road of {config.env_id!r} has no entrance or no exit lane "
                         f"(entrances {list(entrances)}, exits {list(exits)}): a closed road is not supported")
    limits = [float(lane.speed_limit) for lane in graph.lanes.values() if lane.speed_limit is not None]
    speed_limit = max(limits) if limits else 20.0
    bounds = network_bounds(graph)
    large = bounds[2] - bounds[0] > VIEW_SIZE or bounds[3] - bounds[1] > VIEW_SIZE
    view = (-VIEW_SIZE / 2, -VIEW_SIZE / 2, VIEW_SIZE / 2, VIEW_SIZE / 2) if large else bounds
    return Scenario(name=f"highway-env:{config.env_id}", config=config, network=network, graph=graph,
                    entrance_lanes=entrances, exit_lanes=exits, spawn_lanes=tuple(graph.lane_indices),
                    speed_limit=speed_limit, cruise_speed=CRUISE_FRACTION * speed_limit, render_bounds=view,
                    follow_av=large, spawn_radius=SPAWN_RADIUS if large else None)


def spec(env_id: str):
    """The :class:`~rift_env.scenario.ScenarioSpec` of ``"highway-env:<env_id>"`` (built on demand).

    Raises:
        ValueError: when ``env_id`` is not one of highway-env's registered environments.
    """
    from rift_env.scenario import ScenarioSpec

    known = highway_env_ids()
    if env_id not in known:
        raise ValueError(f"'highway-env:{env_id}': {env_id!r} is not a highway-env environment; "
                         f"highway-env's are {sorted(known)}")

    return ScenarioSpec(name=f"highway-env:{env_id}", config_class=HighwayEnvRoadConfig, build=build, env_id=None,
                        description=f"the road network of highway-env's {env_id}",
                        make_default=functools.partial(HighwayEnvRoadConfig, env_id=env_id))
