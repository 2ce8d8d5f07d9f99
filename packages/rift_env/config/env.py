"""The config of a RIFT environment: :class:`EnvConfig`, one frozen section per concern."""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass, field
from typing import Any

from rift_env.config.action import ActionConfig
from rift_env.config.cbv import CBVConfig
from rift_env.config.episode import EpisodeConfig
from rift_env.config.flat import FIELD_SECTIONS, SECTIONS, FlatAliases
from rift_env.config.observation import ObservationConfig
from rift_env.config.reward import RewardConfig
from rift_env.config.traffic import TrafficConfig
from rift_env.scenario import ScenarioConfig, check_scenario_config, scenario_spec
from rift_env.validation import check_choice, store_field

AGENT_IDS = ("vehicles", "slots")
"""Values of :attr:`EnvConfig.agent_ids`."""
FLAT_FIELDS = tuple(FIELD_SECTIONS)
"""The flat names of the sections' fields, in the order of :data:`~rift_env.config.flat.SECTIONS`."""


def check_scenario_name(value: Any) -> None:
    """Raise :class:`ValueError` unless ``value`` is a string (a scenario name)."""
    if not isinstance(value, str):
        raise ValueError(f"scenario must be a scenario name (str), got {value!r} ({type(value).__name__})")


@dataclass(frozen=True)
class EnvConfig(FlatAliases):
    """Everything about a RIFT environment except the road geometry, as plain data.

    The settings are grouped in frozen sections that validate themselves (:class:`EpisodeConfig`,
    :class:`TrafficConfig`, :class:`CBVConfig`, :class:`ObservationConfig`, :class:`ActionConfig`,
    :class:`RewardConfig`); :func:`make_config` builds a config from flat keywords (``max_cbvs=3``) or
    sections (``traffic=TrafficConfig(num_vehicles=8)``). Every field of a section can also be read
    under its flat name (``cfg.max_cbvs`` is ``cfg.cbv.max_cbvs``; read-only).

    The policies (``candidate_generator``, ``av_policy``, ``background_cbv_policy``) are arguments of
    the environments, not config values (:mod:`rift_env.config.policies`): a config is plain data.
    """

    scenario: str = "intersection"
    """Scenario name: a key of :data:`rift_env.scenario.SCENARIOS` or ``"highway-env:ENV_ID"``."""
    scenario_config: ScenarioConfig | None = None
    """The scenario's own config (road geometry, episode length, AV start); None: its default."""
    episode: EpisodeConfig = field(default_factory=EpisodeConfig)
    """Time step and episode end."""
    traffic: TrafficConfig = field(default_factory=TrafficConfig)
    """Background vehicles: number, drivers, spawning, backend."""
    cbv: CBVConfig = field(default_factory=CBVConfig)
    """CBV selection (SPEC section 4)."""
    observation: ObservationConfig = field(default_factory=ObservationConfig)
    """Observation sizes and layout (SPEC section 5)."""
    action: ActionConfig = field(default_factory=ActionConfig)
    """Action format and control limits (SPEC section 6)."""
    reward: RewardConfig = field(default_factory=RewardConfig)
    """Reward style and thresholds (SPEC section 8)."""
    agent_ids: str = "vehicles"
    """PettingZoo view: "vehicles": one agent ``cbv_<vehicle id>`` per CBV, from its selection until it
    leaves; "slots": the fixed agents ``cbv_0 .. cbv_<max_cbvs - 1>``, present from reset until the
    scenario ends, each holding at most one CBV at a time (see :class:`rift_env.RiftParallelEnv`). The
    Gymnasium view takes "vehicles" only."""

    def __post_init__(self) -> None:
        set_ = functools.partial(store_field, self)
        check_scenario_name(self.scenario)
        if self.scenario_config is None:
            set_("scenario_config", scenario_spec(self.scenario).default_config())
        assert self.scenario_config is not None  # set just above
        check_scenario_config(self.scenario, self.scenario_config)
        for name, cls in SECTIONS.items():
            value = getattr(self, name)
            if not isinstance(value, cls):
                raise ValueError(f"{name} must be a {cls.__name__}, got {value!r}")
        set_("agent_ids", check_choice("agent_ids", self.agent_ids, AGENT_IDS))

    @property
    def num_candidates(self) -> int:
        """``G``: candidates per CBV for the ``"candidates"`` action type (``max_reference_lines * n_lon``)."""
        return self.observation.max_reference_lines * self.action.n_lon

    @property
    def episode_duration_s(self) -> float:
        """A scenario ends after this much simulated time [s] (a field of ``scenario_config``)."""
        assert self.scenario_config is not None  # __post_init__ sets the default
        return self.scenario_config.episode_duration_s

    @property
    def episode_steps(self) -> int:
        """Number of steps of a full-length scenario."""
        return int(round(self.episode_duration_s / self.episode.dt))


def _check_sections_are_fields() -> None:
    names = [f.name for f in dataclasses.fields(EnvConfig)]
    if [n for n in names if n in SECTIONS] != list(SECTIONS):
        raise RuntimeError(f"the sections of EnvConfig {names} are not those of SECTIONS {list(SECTIONS)}")


_check_sections_are_fields()

__all__ = ["AGENT_IDS", "FLAT_FIELDS", "ActionConfig", "CBVConfig", "EnvConfig", "EpisodeConfig",
           "ObservationConfig", "RewardConfig", "TrafficConfig", "check_scenario_name"]
