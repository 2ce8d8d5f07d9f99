"""The flat names of the nested config: every field of a section of :class:`~rift_env.config.EnvConfig`
is also a keyword of :func:`~rift_env.config.make_config` (and of the environments) and a read-only
attribute of the config, under its own name.

:data:`SECTIONS` names the sections, :data:`FIELD_SECTIONS` maps each flat name to the section that
owns it (names are unique across sections), and :class:`FlatAliases` gives
:class:`~rift_env.config.EnvConfig` its read-only flat attributes (``cfg.dt`` is ``cfg.episode.dt``),
kept for code written against the flat config.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Generic, TypeVar

from rift_env.config.action import ActionConfig
from rift_env.config.cbv import CBVConfig
from rift_env.config.episode import EpisodeConfig
from rift_env.config.observation import ObservationConfig
from rift_env.config.reward import RewardConfig
from rift_env.config.traffic import TrafficConfig

SECTIONS: dict[str, type] = {
    "episode": EpisodeConfig,
    "traffic": TrafficConfig,
    "cbv": CBVConfig,
    "observation": ObservationConfig,
    "action": ActionConfig,
    "reward": RewardConfig,
}
"""The sections of :class:`~rift_env.config.EnvConfig`: field name -> config class."""


def _field_sections() -> dict[str, str]:
    owners: dict[str, str] = {}
    for section, cls in SECTIONS.items():
        for f in dataclasses.fields(cls):
            if f.name in owners or f.name in SECTIONS:
                raise RuntimeError(f"config field {f.name!r} of {cls.__name__} is not unique among the sections")
            owners[f.name] = section
    return owners


FIELD_SECTIONS: dict[str, str] = _field_sections()
"""Flat name -> the section that owns it (e.g. ``"dt" -> "episode"``)."""

T = TypeVar("T")


class FlatAlias(Generic[T]):
    """A read-only attribute that reads the field of the same name of its section (see
    :data:`FIELD_SECTIONS`); on the class, the field's default."""

    name: str
    section: str

    def __set_name__(self, owner: type, name: str) -> None:
        if name not in FIELD_SECTIONS:
            raise RuntimeError(f"{owner.__name__}.{name} is no field of a config section")
        self.name, self.section = name, FIELD_SECTIONS[name]

    def __get__(self, obj: Any, owner: type | None = None) -> T:
        if obj is None:
            return getattr(SECTIONS[self.section], self.name)
        return getattr(getattr(obj, self.section), self.name)

    def __set__(self, obj: Any, value: Any) -> None:
        raise dataclasses.FrozenInstanceError(f"cannot assign to field {self.name!r}: {self.section}.{self.name} of a "
                                              "frozen config; use make_config or dataclasses.replace")


class FlatAliases:
    """The read-only flat attributes of :class:`~rift_env.config.EnvConfig`, one per field of its
    sections: ``cfg.max_cbvs`` reads ``cfg.cbv.max_cbvs``."""

    # episode
    dt = FlatAlias[float]()
    blocked_speed = FlatAlias[float]()
    blocked_duration_s = FlatAlias[float]()
    end_on_av_collision = FlatAlias[bool]()
    max_cycles = FlatAlias[int | None]()
    # traffic
    num_vehicles = FlatAlias[int]()
    bv_speed_factor = FlatAlias[tuple[float, float]]()
    bv_time_headway = FlatAlias[tuple[float, float]]()
    bv_politeness = FlatAlias[tuple[float, float]]()
    bv_acceleration_exponent = FlatAlias[tuple[float, float]]()
    spawn_min_gap = FlatAlias[float]()
    entrance_speed_factor = FlatAlias[float]()
    initial_spawn_attempts = FlatAlias[int]()
    initial_spawn_gap_factor = FlatAlias[float]()
    initial_spawn_av_clearance = FlatAlias[float]()
    initial_spawn_end_margin = FlatAlias[float]()
    initial_speed_factor = FlatAlias[tuple[float, float]]()
    max_vehicle_ids = FlatAlias[int]()
    traffic_backend = FlatAlias[str]()
    # cbv
    max_cbvs = FlatAlias[int]()
    cbv_selection_interval = FlatAlias[int]()
    cbv_warmup_s = FlatAlias[float]()
    cbv_distance_range = FlatAlias[tuple[float, float]]()
    interaction_horizon = FlatAlias[float]()
    interaction_spacing = FlatAlias[float]()
    interaction_max_distance = FlatAlias[float]()
    interaction_cone_deg = FlatAlias[float]()
    delta = FlatAlias[float]()
    cbv_route_length = FlatAlias[float]()
    # observation
    max_agents = FlatAlias[int]()
    history_frames = FlatAlias[int]()
    neighbour_radius = FlatAlias[float]()
    max_polylines = FlatAlias[int]()
    polyline_points = FlatAlias[int]()
    polyline_length = FlatAlias[float]()
    map_radius = FlatAlias[float]()
    max_reference_lines = FlatAlias[int]()
    reference_line_points = FlatAlias[int]()
    reference_line_spacing = FlatAlias[float]()
    reference_line_merge_distance = FlatAlias[float]()
    observation_layout = FlatAlias[str]()
    # action
    action_type = FlatAlias[str]()
    trajectory_length = FlatAlias[int]()
    trajectory_channels = FlatAlias[int]()
    max_acceleration = FlatAlias[float]()
    max_steering = FlatAlias[float]()
    n_lon = FlatAlias[int]()
    av_action_type = FlatAlias[str]()
    # reward
    reward_style = FlatAlias[str]()
    comfort_acceleration = FlatAlias[float]()
    comfort_yaw_acceleration = FlatAlias[float]()
    align_heading_weight = FlatAlias[float]()
    center_heading_cos = FlatAlias[float]()
    center_bonus = FlatAlias[float]()
    center_bonus_offset = FlatAlias[float]()
    velocity_reward_range = FlatAlias[tuple[float, float]]()


_missing = sorted(set(FIELD_SECTIONS) - {k for k, v in vars(FlatAliases).items() if isinstance(v, FlatAlias)})
if _missing:
    raise RuntimeError(f"FlatAliases lacks the flat attribute(s) {_missing}")
del _missing
