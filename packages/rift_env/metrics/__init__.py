"""Evaluation metrics of SPEC section 13: pure functions and a per-step recorder.

Pure, vectorised functions (numpy/scipy):

* :func:`shapiro_w`, :func:`wasserstein`: distribution statistics with guards (NaN and a note for
  fewer than 3 samples, seeded subsample above 5000), returned as :class:`Statistic`;
* :func:`ttc_2d`, :func:`ttc_components`, :func:`act`, :func:`box_distance`: interaction between
  oriented boxes at constant velocity (definitions in :mod:`rift_env.metrics.interaction`);
* :func:`uncomfortable`, :func:`driving_score`, :func:`route_completion`, :func:`is_blocked`.

:class:`MetricsRecorder` reads a :class:`~rift_env.envs.core.RiftSimulation` after every step and
:func:`summarize` / :func:`describe` turn its episodes into the metrics "S-SW", "S-WD", "A-SW", "CPK",
"RP", "2D-TTC", "ACT", "ORR", "UCR", "Jerk", "DS" and "BR" (with standard deviations).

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
    METRIC_DESCRIPTIONS,
    METRIC_KEYS,
    METRIC_UNITS,
    TTC_MIN_AV_SPEED,
    EpisodeRecord,
    MetricsRecorder,
    Summary,
    describe,
    summarize,
)
from rift_env.metrics.statistics import MAX_SAMPLES, Statistic, shapiro_w, wasserstein

__all__ = [
    "COMFORT_BOUNDS",
    "INFRACTION_PENALTIES",
    "MAX_SAMPLES",
    "METRIC_DESCRIPTIONS",
    "METRIC_KEYS",
    "METRIC_UNITS",
    "TTC_CAP",
    "TTC_MIN_AV_SPEED",
    "ComfortBounds",
    "EpisodeRecord",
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
    "is_blocked",
    "longest_stop",
    "make_box",
    "route_completion",
    "shapiro_w",
    "summarize",
    "ttc_2d",
    "ttc_components",
    "uncomfortable",
    "velocity",
    "wasserstein",
]
