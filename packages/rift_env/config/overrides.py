"""Building a config from keyword overrides: :func:`make_config`."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

from rift_env.config.env import EnvConfig, check_scenario_name
from rift_env.config.flat import FIELD_SECTIONS, SECTIONS
from rift_env.config.policies import POLICY_FIELDS
from rift_env.errors import UnknownFieldError
from rift_env.scenario import scenario_spec

TOP_LEVEL_FIELDS = ("scenario", "scenario_config", "agent_ids")
"""The keywords of :func:`make_config` that are fields of :class:`EnvConfig` itself, besides its sections."""
ENV_KEYWORDS = tuple(sorted({*TOP_LEVEL_FIELDS, *SECTIONS, *FIELD_SECTIONS}))
"""Every keyword of :func:`make_config` except the fields of the scenarios' configs."""


def _unknown(names: list[str], where: str, valid: object) -> UnknownFieldError:
    return UnknownFieldError(f"unknown config field(s) {names}{where} (got an unexpected keyword argument "
                             f"{names[0]!r}); valid fields are {valid}")


def _section(name: str, base: Any, value: Any) -> Any:
    """The section ``name`` after the keyword ``name=value``: a section config replaces ``base``, a mapping
    of its fields updates it (as ``EnvSpec.to_json()`` writes a section)."""
    cls = SECTIONS[name]
    if isinstance(value, cls):
        return value
    if isinstance(value, Mapping):
        valid = [f.name for f in dataclasses.fields(cls)]
        unknown = sorted(set(value) - set(valid))
        if unknown:
            raise _unknown(unknown, f" of {name}= ({cls.__name__})", sorted(valid))
        return dataclasses.replace(base, **value)
    raise ValueError(f"{name} must be a {cls.__name__} or a mapping of its fields, got {value!r}")


def make_config(config: EnvConfig | None = None, **overrides: Any) -> EnvConfig:
    """Build an :class:`EnvConfig` from a base config (default: ``EnvConfig()``) and keyword overrides.

    The keywords:

    * ``scenario``, ``scenario_config`` and ``agent_ids``;
    * a section (``episode=``, ``traffic=``, ``cbv=``, ``observation=``, ``action=``, ``reward=``): a
      section config (e.g. :class:`TrafficConfig`) replaces the base's, a mapping of its fields updates it;
    * the flat name of a section's field (``dt=``, ``num_vehicles=``, ``max_cbvs=``, ...;
      :data:`~rift_env.config.flat.FIELD_SECTIONS`): it goes to the section that owns it, after that
      section's own keyword if both are given;
    * a field of the chosen scenario's config class (``scenario=`` or the base's scenario): it goes to
      ``scenario_config``; a change of scenario starts from the new scenario's default config;

    The policy arguments (``candidate_generator``, ``av_policy``, ``background_cbv_policy``) are not
    config values: give them to the environment (``rift_env.parallel_env(av_policy=...)``,
    ``gymnasium.make(..., av_policy=...)``, :class:`~rift_env.envs.core.RiftSimulation`); here they
    raise a ``ValueError`` that says so.

    Raises:
        UnknownFieldError: for an unknown keyword, naming it as ``got an unexpected keyword argument``
            and listing the valid ones (a :class:`TypeError` and a :class:`ValueError`).
        ValueError: for an unknown scenario or an invalid value (the message names the field).
    """
    base = config if config is not None else EnvConfig()
    if not isinstance(base, EnvConfig):
        raise ValueError(f"config must be an EnvConfig, got {base!r}")
    scenario = overrides.get("scenario", base.scenario)
    check_scenario_name(scenario)
    spec = scenario_spec(scenario)
    scenario_fields = {f.name for f in dataclasses.fields(spec.config_class)}
    policies = sorted(set(overrides) & set(POLICY_FIELDS))
    if policies:
        raise ValueError(f"{policies} are not config values but arguments of the environment: pass them to "
                         "rift_env.parallel_env(...), gymnasium.make(...) or RiftSimulation(config, ...)")
    unknown = sorted(set(overrides) - set(ENV_KEYWORDS) - scenario_fields)
    if unknown:
        raise _unknown(unknown, "", f"{list(ENV_KEYWORDS)} and, for scenario {scenario!r}, {sorted(scenario_fields)}")
    sections = {}
    for name in SECTIONS:
        section = getattr(base, name)
        if name in overrides:
            section = _section(name, section, overrides[name])
        flat = {k: v for k, v in overrides.items() if FIELD_SECTIONS.get(k) == name}
        if flat:
            section = dataclasses.replace(section, **flat)
        sections[name] = section
    if "scenario_config" in overrides:
        scenario_config = overrides["scenario_config"]
    else:
        scenario_config = base.scenario_config if scenario == base.scenario else spec.default_config()
    scenario_overrides = {k: v for k, v in overrides.items() if k in scenario_fields}
    if scenario_overrides:
        if not isinstance(scenario_config, spec.config_class):
            raise ValueError(f"scenario_config of scenario {scenario!r} must be a {spec.config_class.__name__}, "
                             f"got {scenario_config!r}")
        scenario_config = dataclasses.replace(scenario_config, **scenario_overrides)
    return EnvConfig(scenario=scenario, scenario_config=scenario_config,
                     agent_ids=overrides.get("agent_ids", base.agent_ids), **sections)
