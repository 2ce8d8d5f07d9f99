"""Observation sizes and layout (SPEC section 5): :class:`ObservationConfig`."""

from __future__ import annotations

import functools
from dataclasses import dataclass

from rift_env.validation import check_choice, check_int, check_range, store_field

OBSERVATION_LAYOUTS = ("nested", "flat", "box")
"""Values of :attr:`ObservationConfig.observation_layout`."""


@dataclass(frozen=True)
class ObservationConfig:
    """What a vehicle observes (:mod:`rift_env.features.observation`) and in which layout."""

    max_agents: int = 33
    """Rows of ``agent_history``: the observed vehicle plus ``max_agents - 1`` neighbours."""
    history_frames: int = 21
    """Frames of history (2 s at 10 Hz plus the current one)."""
    neighbour_radius: float = 60.0
    """Neighbours are observed within this distance [m]."""
    max_polylines: int = 64
    """Rows of ``map``: nearest lane segments."""
    polyline_points: int = 20
    """Points per lane segment."""
    polyline_length: float = 20.0
    """Lanes are cut into segments of at most this length [m]."""
    map_radius: float = 120.0
    """Lane segments are observed within this distance [m]."""
    max_reference_lines: int = 4
    """Rows of ``reference_lines``."""
    reference_line_points: int = 120
    """Points per reference line."""
    reference_line_spacing: float = 1.0
    """Euclidean spacing of reference-line points [m]."""
    reference_line_merge_distance: float = 0.5
    """Lines whose max point distance over the common prefix is below this are merged [m]."""
    observation_layout: str = "nested"
    """"nested": arrays as in SPEC section 5; "flat": every array flattened to one dimension (row-major,
    e.g. ``agent_history`` ``(A * T * 8,)``), as Stable-Baselines3 expects of ``Dict`` entries; "box":
    one float32 ``Box`` vector, the flat arrays concatenated in the documented order of
    :mod:`rift_env.features.layout` (for libraries that take one array)."""

    def __post_init__(self) -> None:
        set_ = functools.partial(store_field, self)
        set_("max_agents", check_int("max_agents", self.max_agents, 1, 256))
        set_("history_frames", check_int("history_frames", self.history_frames, 1, 200))
        set_("neighbour_radius", check_range("neighbour_radius", self.neighbour_radius, 1.0))
        set_("max_polylines", check_int("max_polylines", self.max_polylines, 1, 1024))
        set_("polyline_points", check_int("polyline_points", self.polyline_points, 2, 200))
        set_("polyline_length", check_range("polyline_length", self.polyline_length, 1.0))
        set_("map_radius", check_range("map_radius", self.map_radius, 1.0))
        set_("max_reference_lines", check_int("max_reference_lines", self.max_reference_lines, 1, 16))
        set_("reference_line_points", check_int("reference_line_points", self.reference_line_points, 2, 1000))
        set_("reference_line_spacing", check_range("reference_line_spacing", self.reference_line_spacing, 0.1, 10.0))
        set_("reference_line_merge_distance", check_range("reference_line_merge_distance",
                                                           self.reference_line_merge_distance, 0.0))
        set_("observation_layout", check_choice("observation_layout", self.observation_layout, OBSERVATION_LAYOUTS))
