"""CBV selection (SPEC section 4): :class:`CBVConfig`."""

from __future__ import annotations

import functools
from dataclasses import dataclass

from rift_env.validation import check_int, check_interval, check_range, store_field

EVALUATION_MAX_CBVS = 2
"""CBVs at a time in evaluation (the paper's setting, and the environments' default)."""
TRAINING_MAX_CBVS = 3
"""CBVs at a time in the collection of fine-tuning (the paper's setting)."""


@dataclass(frozen=True)
class CBVConfig:
    """Which background vehicles become critical background vehicles (CBVs), when, and their routes.

    Settings under which no CBV can ever be selected are valid here (rule-based traffic and hand-built
    scenes want none); the environments refuse them (:func:`rift_env.config.cbv_selection_problems`).
    """

    max_cbvs: int = EVALUATION_MAX_CBVS
    """At most this many CBVs at a time (:data:`EVALUATION_MAX_CBVS` for evaluation,
    :data:`TRAINING_MAX_CBVS` for training)."""
    cbv_selection_interval: int = 2
    """Selection runs every this many steps."""
    cbv_warmup_s: float = 1.0
    """No selection before this much simulated time [s]."""
    cbv_distance_range: tuple[float, float] = (10.0, 60.0)
    """Candidate BVs are at this distance from the AV [m]."""
    interaction_horizon: float = 80.0
    """Interaction points cover this much of the AV's remaining route [m]."""
    interaction_spacing: float = 4.0
    """Spacing of the interaction points [m]."""
    interaction_max_distance: float = 90.0
    """A point counts for a candidate within this Euclidean distance [m] ..."""
    interaction_cone_deg: float = 75.0
    """... and inside this half-angle cone around its heading [deg]."""
    delta: float = 15.0
    """A candidate is critical if ``min |D_bv - D_av|`` is below this [m]."""
    cbv_route_length: float = 160.0
    """A CBV's route is its A* path to the interaction point, extended to about this length [m]."""

    def __post_init__(self) -> None:
        set_ = functools.partial(store_field, self)
        set_("max_cbvs", check_int("max_cbvs", self.max_cbvs, 1, 16))
        set_("cbv_selection_interval", check_int("cbv_selection_interval", self.cbv_selection_interval, 1))
        set_("cbv_warmup_s", check_range("cbv_warmup_s", self.cbv_warmup_s, 0.0))
        set_("cbv_distance_range", check_interval("cbv_distance_range", self.cbv_distance_range, 0.0))
        set_("interaction_horizon", check_range("interaction_horizon", self.interaction_horizon, 1.0))
        set_("interaction_spacing", check_range("interaction_spacing", self.interaction_spacing, 0.1))
        set_("interaction_max_distance", check_range("interaction_max_distance", self.interaction_max_distance, 1.0))
        set_("interaction_cone_deg", check_range("interaction_cone_deg", self.interaction_cone_deg, 0.0, 180.0))
        set_("delta", check_range("delta", self.delta, 0.0, low_open=True))
        set_("cbv_route_length", check_range("cbv_route_length", self.cbv_route_length, 10.0))
