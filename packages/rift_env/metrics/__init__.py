"""Evaluation metrics of SPEC section 13: pure functions and a per-step recorder.

Pure, vectorised functions (numpy/scipy):

* :func:`shapiro_w`, :func:`wasserstein`: distribution statistics with guards (NaN and a note for
  fewer than 3 samples, seeded subsample above 5000), returned as :class:`Statistic`;
* :func:`ttc_2d`, :func:`ttc_components`, :func:`act`, :func:`box_distance`: interaction between
  oriented boxes at constant velocity (definitions in :mod:`rift_env.metrics.interaction`);
* :func:`uncomfortable`, :func:`driving_score`, :func:`route_completion`, :func:`is_blocked`.

:class:`MetricsRecorder` reads a :class:`~rift_env.envs.core.RiftSimulation` after every step and
only records (:class:`EpisodeRecord`). The registry :data:`METRICS` (:mod:`rift_env.metrics.registry`)
defines every metric as a pure function of records under :class:`MetricOptions` (the paper's
conventions by default, :data:`CONVENTIONS` names the variants): "S-SW", "S-WD", "A-SW", "CPK", "RP",
"2D-TTC", "ACT", "ORR", "UCR", "Jerk", "|Jerk|", "HA", "HA-BV", "DS" and "BR"; :func:`describe` and
:func:`summarize` compute them over a set of episodes. Confidence intervals over episodes are
computed by ``rift_agents.evaluation``.

This package does not import torch.
"""

from __future__ import annotations

from rift_env.metrics.driving import (
    COMFORT_BOUNDS,
    INFRACTION_PENALTIES,
    ComfortBounds,
    driving_score,
    is_blocked,
    longest_stop,
    route_completion,
    uncomfortable,
)
from rift_env.metrics.interaction import (
    TTC_CAP,
    act,
    box_corners,
    box_distance,
    box_separation,
    boxes_overlap,
    make_box,
    ttc_2d,
    ttc_components,
    velocity,
)
from rift_env.metrics.recorder import (
    HARSH_ACCELERATION,
    INTERACTION_RADIUS,
    TTC_MIN_AV_SPEED,
    EpisodeRecord,
    MetricsRecorder,
)
from rift_env.metrics.registry import (
    CBV_PAIRS,
    CONVENTIONS,
    METRIC_DESCRIPTIONS,
    METRIC_KEYS,
    METRIC_UNITS,
    METRICS,
    PAPER,
    MetricOptions,
    MetricSpec,
    Summary,
    describe,
    episodes_of,
    interaction_values,
    metric_description,
    summarize,
)
from rift_env.metrics.statistics import MAX_SAMPLES, Statistic, shapiro_w, wasserstein

__all__ = [
    "CBV_PAIRS",
    "COMFORT_BOUNDS",
    "CONVENTIONS",
    "HARSH_ACCELERATION",
    "INTERACTION_RADIUS",
    "INFRACTION_PENALTIES",
    "MAX_SAMPLES",
    "METRIC_DESCRIPTIONS",
    "METRIC_KEYS",
    "METRICS",
    "METRIC_UNITS",
    "PAPER",
    "TTC_CAP",
    "TTC_MIN_AV_SPEED",
    "ComfortBounds",
    "EpisodeRecord",
    "MetricOptions",
    "MetricSpec",
    "MetricsRecorder",
    "Statistic",
    "Summary",
    "act",
    "box_corners",
    "box_distance",
    "box_separation",
    "boxes_overlap",
    "describe",
    "driving_score",
    "episodes_of",
    "interaction_values",
    "is_blocked",
    "longest_stop",
    "make_box",
    "metric_description",
    "route_completion",
    "shapiro_w",
    "summarize",
    "ttc_2d",
    "ttc_components",
    "uncomfortable",
    "velocity",
    "wasserstein",
]
