"""Scenarios: road networks with where and how their traffic drives, and their registry.

:data:`SCENARIOS` maps a name to a :class:`ScenarioSpec` (the scenario's config class, its builder and
its Gymnasium id). :func:`register` adds a scenario, also for users' own roads::

    from rift_env.scenario import register
    register("my_road", MyRoadConfig, build_my_road, env_id="MyRoad-v0")
    env = rift_env.parallel_env(scenario="my_road")

A name ``"highway-env:ENV_ID"`` builds a scenario from the road network of highway-env's own
environment ``ENV_ID`` (:mod:`rift_env.scenario.highway_env_roads`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import gymnasium as gym

from rift_env.scenario import highway, intersection, merge, roundabout, town
from rift_env.scenario.base import AVRoute, Scenario, ScenarioConfig, network_bounds

HIGHWAY_ENV_PREFIX = "highway-env:"


@dataclass(frozen=True)
class ScenarioSpec:
    """A registered scenario.

    Attributes:
        name: the name given to ``scenario=``.
        config_class: its frozen config class (a :class:`ScenarioConfig`); ``config_class()`` is the default.
        build: ``config -> Scenario``.
        env_id: its Gymnasium id (None: not registered with Gymnasium).
        description: one line for tables and docs.
        make_default: the default config (None: ``config_class()``).
    """

    name: str
    config_class: type[ScenarioConfig]
    build: Callable[[Any], Scenario]
    env_id: str | None = None
    description: str = ""
    make_default: Callable[[], ScenarioConfig] | None = None

    def default_config(self) -> ScenarioConfig:
        """The scenario's default config (``make_default()``, else ``config_class()``)."""
        return self.make_default() if self.make_default is not None else self.config_class()


SCENARIOS: dict[str, ScenarioSpec] = {}
"""Registered scenarios by name."""


def register(name: str, config_class: type[ScenarioConfig], build: Callable[[Any], Scenario], *,
             env_id: str | None = None, description: str = "", replace: bool = False) -> ScenarioSpec:
    """Register a scenario (and its Gymnasium id ``env_id``, whose env is :class:`rift_env.RiftGymEnv`
    with ``scenario=name``, and the id of its AV-training view, ``env_id`` with ``-AV`` after the name).

    Raises:
        ValueError: for a name already registered (unless ``replace``), a name with the reserved
            ``"highway-env:"`` prefix, a config class that is not a :class:`ScenarioConfig` subclass or a
            builder that is not callable.
    """
    if not isinstance(name, str) or not name or name.startswith(HIGHWAY_ENV_PREFIX):
        raise ValueError(f"a scenario name must be a non-empty string without the {HIGHWAY_ENV_PREFIX!r} prefix, "
                         f"got {name!r}")
    if name in SCENARIOS and not replace:
        raise ValueError(f"scenario {name!r} is already registered (pass replace=True to replace it)")
    if not (isinstance(config_class, type) and issubclass(config_class, ScenarioConfig)):
        raise ValueError(f"config_class must be a subclass of ScenarioConfig, got {config_class!r}")
    if not callable(build):
        raise ValueError(f"build must be callable, got {build!r}")
    spec = ScenarioSpec(name, config_class, build, env_id, description)
    SCENARIOS[name] = spec
    build_scenario.cache_clear()
    if env_id is not None and env_id not in gym.registry:
        gym.register(id=env_id, entry_point="rift_env.envs.single:RiftGymEnv", kwargs={"scenario": name})
    if env_id is not None:
        from rift_env.envs.registration import register_av_env  # imports this module: not at the top

        register_av_env(name, env_id)
    return spec


def scenario_spec(name: str) -> ScenarioSpec:
    """The spec of a registered scenario or of a ``"highway-env:ENV_ID"`` road.

    Raises:
        ValueError: for an unknown name (the message lists the registered ones).
    """
    if name in SCENARIOS:
        return SCENARIOS[name]
    if isinstance(name, str) and name.startswith(HIGHWAY_ENV_PREFIX):
        from rift_env.scenario import highway_env_roads

        return highway_env_roads.spec(name[len(HIGHWAY_ENV_PREFIX):])
    raise ValueError(f"scenario must be one of {sorted(SCENARIOS)} or 'highway-env:ENV_ID', got {name!r}")


def default_config(name: str) -> ScenarioConfig:
    """The default config of a scenario."""
    return scenario_spec(name).default_config()


@lru_cache(maxsize=32)
def build_scenario(name: str, config: ScenarioConfig) -> Scenario:
    """The built scenario (cached: scenarios are immutable)."""
    spec = scenario_spec(name)
    check_scenario_config(name, config)
    return spec.build(config)


def check_scenario_config(name: str, config: ScenarioConfig) -> None:
    """Raise ValueError unless ``config`` is a config of scenario ``name``."""
    spec = scenario_spec(name)
    if type(config) is not spec.config_class:
        raise ValueError(f"scenario_config of scenario {name!r} must be a {spec.config_class.__name__}, "
                         f"got {config!r}")
    if name.startswith(HIGHWAY_ENV_PREFIX) and getattr(config, "env_id", None) != name[len(HIGHWAY_ENV_PREFIX):]:
        raise ValueError(f"scenario {name!r} needs env_id={name[len(HIGHWAY_ENV_PREFIX):]!r} in its config, "
                         f"got {getattr(config, 'env_id', None)!r}")


register("intersection", intersection.IntersectionConfig, intersection.build, env_id="RIFT-Intersection-v0",
         description="4-way junction, two lanes per direction, priority arms and right of way")
register("highway", highway.HighwayConfig, highway.build, env_id="RIFT-Highway-v0",
         description="four-lane carriageway with a left and a right curve, MOBIL lane changes")
register("merge", merge.MergeConfig, merge.build, env_id="RIFT-Merge-v0",
         description="three-lane motorway, on-ramp with an ending acceleration lane, off-ramp")
register("roundabout", roundabout.RoundaboutConfig, roundabout.build, env_id="RIFT-Roundabout-v0",
         description="two-lane roundabout, four two-lane arms, yield on entry, every exit incl. the U-turn")
register("town", town.TownConfig, town.build, env_id="RIFT-Town-v0",
         description="3 x 3 town grid: 8 junctions (T and 4-way, priority and yield), a roundabout, an arterial")

__all__ = ["SCENARIOS", "AVRoute", "Scenario", "ScenarioConfig", "ScenarioSpec", "build_scenario",
           "check_scenario_config", "default_config", "network_bounds", "register", "scenario_spec"]
