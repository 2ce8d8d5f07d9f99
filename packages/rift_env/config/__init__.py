"""Configuration of the RIFT environments.

:class:`EnvConfig` describes everything about a RIFT environment except the road, which is the chosen
scenario's own frozen config (``scenario_config``, e.g.
:class:`~rift_env.scenario.intersection.IntersectionConfig`; it also holds the episode length and the
AV's start). It is plain data, grouped in frozen sections, one module each:

* ``episode``: :class:`~rift_env.config.episode.EpisodeConfig`, the time step and the episode end;
* ``traffic``: :class:`~rift_env.config.traffic.TrafficConfig`, the background vehicles (number,
  drivers, spawning, traffic backend);
* ``cbv``: :class:`~rift_env.config.cbv.CBVConfig`, the CBV selection;
* ``observation``: :class:`~rift_env.config.observation.ObservationConfig`, observation sizes and layout;
* ``action``: :class:`~rift_env.config.action.ActionConfig`, the action format and control limits;
* ``reward``: :class:`~rift_env.config.reward.RewardConfig`, the reward style and thresholds.

Every config validates itself in ``__post_init__`` and raises :class:`ValueError` naming the field and
the allowed values. :func:`make_config` builds a config from keyword overrides: the flat name of any
section field (``max_cbvs=3``, routed to the section that owns it, :mod:`rift_env.config.flat`),
whole sections (``traffic=TrafficConfig(num_vehicles=8)``) and the scenario config's fields; unknown
names are refused with the list of valid ones. The policies an environment runs are arguments of the
environments, not config values (:mod:`rift_env.config.policies`); :mod:`rift_env.config.feasibility`
tells whether a config can ever select a CBV.
"""

from __future__ import annotations

from rift_env.config.action import (
    ACTION_TYPES,
    AV_ACTION_TYPES,
    MAX_TRAJECTORY_LENGTH,
    TRAJECTORY_CHANNELS,
    TRAJECTORY_POSITION_BOUND,
    ActionConfig,
)
from rift_env.config.cbv import EVALUATION_MAX_CBVS, TRAINING_MAX_CBVS, CBVConfig
from rift_env.config.env import AGENT_IDS, FLAT_FIELDS, EnvConfig
from rift_env.config.episode import EpisodeConfig
from rift_env.config.feasibility import cbv_selection_problems, check_cbv_selection, first_selection_step
from rift_env.config.flat import FIELD_SECTIONS, SECTIONS
from rift_env.config.observation import OBSERVATION_LAYOUTS, ObservationConfig
from rift_env.config.overrides import ENV_KEYWORDS, make_config
from rift_env.config.policies import POLICY_FIELDS, Policies, PolicyArgument, resolve_callable, resolve_policy
from rift_env.config.reward import REWARD_STYLES, RewardConfig
from rift_env.config.traffic import TRAFFIC_BACKENDS, TrafficConfig
from rift_env.errors import UnknownFieldError
from rift_env.scenario import SCENARIOS
from rift_env.scenario.intersection import IntersectionConfig

__all__ = ["EVALUATION_MAX_CBVS", "TRAINING_MAX_CBVS", "ACTION_TYPES", "AGENT_IDS", "AV_ACTION_TYPES", "ENV_KEYWORDS", "FIELD_SECTIONS", "FLAT_FIELDS",
           "MAX_TRAJECTORY_LENGTH", "OBSERVATION_LAYOUTS", "POLICY_FIELDS", "REWARD_STYLES", "SCENARIOS", "SECTIONS",
           "TRAFFIC_BACKENDS", "TRAJECTORY_CHANNELS", "TRAJECTORY_POSITION_BOUND",
           "ActionConfig", "CBVConfig", "EnvConfig", "EpisodeConfig", "IntersectionConfig", "ObservationConfig",
           "Policies", "PolicyArgument", "RewardConfig", "TrafficConfig", "UnknownFieldError",
           "cbv_selection_problems", "check_cbv_selection", "first_selection_step", "make_config",
           "resolve_callable", "resolve_policy"]
