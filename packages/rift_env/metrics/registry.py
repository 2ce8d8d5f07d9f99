r"""The metric registry: every evaluation metric as a pure function of episode records.

:data:`METRICS` maps each key (in the order of the paper's tables, then the comfort and AV metrics)
to a :class:`MetricSpec`: the function that computes it from a sequence of
:class:`~rift_env.metrics.recorder.EpisodeRecord` objects under :class:`MetricOptions`, its unit, a
one-line description and which direction is better. It is the single source of the keys, units and
descriptions (``METRIC_KEYS``, ``METRIC_UNITS`` and ``METRIC_DESCRIPTIONS`` are views of it).

Two kinds of metric:

* **ratio metrics** (CPK, RP, 2D-TTC, ACT, ORR, UCR, Jerk, \|Jerk\|, HA, HA-BV and the AV metrics): the value is a
  function of per-episode totals that add up over episodes (e.g. collisions and metres for CPK,
  the sum and the number of per-frame TTC values for 2D-TTC). :attr:`MetricSpec.totals` gives an
  episode's totals and :attr:`MetricSpec.ratio` turns their sum into the value, vectorised, so a
  bootstrap over episodes needs no recomputation from samples.
* **distribution statistics** (S-SW, S-WD, A-SW): computed from the pooled CBV samples of all
  given episodes (at most ``max_samples``, a seeded subsample).

Conventions (:class:`MetricOptions`; :data:`CONVENTIONS` names the two sets). The defaults are the
paper's:

* 2D-TTC and ACT per frame: at each step where the AV is faster than 3 m/s, the minimum over every
  vehicle within ``interaction_radius`` (60 m, centre to centre) of the AV for which the value is
  defined; frames whose minimum is ``ttc_threshold`` (5 s) or more are dropped; the metric is the
  mean over the remaining frames (``interaction="frame-min"``). The variant
  ``interaction="cbv-pairs"`` keeps one value per (step, driven CBV), capped at 5 s and kept.
* A-SW on ``|a_long|`` (``acceleration_normality="abs"``); the variant ``"signed"``.
* Jerk: the signed mean; \|Jerk\|: the mean of ``|jerk|`` (both reported).
* HA: the share (%) of CBV samples with ``|a_long| > harsh_acceleration`` (3 m/s2); HA-BV the same
  share for the rule-based background vehicles, the reference.

The AV metrics (DS, BR, RC, IP and the infraction counts Collisions, Off-road, Right-of-way, Blocked,
Timeouts) follow the CARLA leaderboard (:mod:`rift_env.metrics.driving`); each infraction count is the
mean number per route, its sample count the total.

This module does not import torch.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any, Literal

import numpy as np

from rift_env.config import ActionConfig
from rift_env.metrics.driving import COMFORT_BOUNDS, ComfortBounds, infraction_penalty
from rift_env.metrics.interaction import TTC_CAP
from rift_env.metrics.recorder import HARSH_ACCELERATION, INTERACTION_RADIUS, EpisodeRecord, MetricsRecorder
from rift_env.metrics.statistics import MAX_SAMPLES, MIN_SAMPLES, Statistic, shapiro_w, wasserstein

ACCELERATION_LIMIT = ActionConfig.max_acceleration
"""[m/s2] The default |a_long| bound of CBVs (the env's ``max_acceleration``), the A-Lim threshold."""
INTERACTION_CONVENTIONS = ("frame-min", "cbv-pairs")
"""Values of :attr:`MetricOptions.interaction`."""
NORMALITY_CONVENTIONS = ("abs", "signed")
"""Values of :attr:`MetricOptions.acceleration_normality`."""


@dataclass(frozen=True)
class MetricOptions:
    """The conventions the metric functions apply (defaults: the paper's; see the module docstring)."""

    interaction: Literal["frame-min", "cbv-pairs"] = "frame-min"
    """2D-TTC/ACT: per-frame minimum over all vehicles within the radius (values >= the threshold
    dropped), or one value per (step, driven CBV) capped at the threshold."""
    interaction_radius: float = INTERACTION_RADIUS
    """[m] vehicles within this centre distance of the AV enter the per-frame minimum (at most the
    radius the records were made with)."""
    ttc_threshold: float = TTC_CAP
    """[s] frame-min: frames whose minimum is this or more are dropped; cbv-pairs: the cap."""
    acceleration_normality: Literal["abs", "signed"] = "abs"
    """A-SW: Shapiro-Wilk W of ``|a_long|`` or of the signed ``a_long``."""
    harsh_acceleration: float = HARSH_ACCELERATION
    """[m/s2] HA threshold on ``|a_long|`` (HA-BV needs records made with the same threshold)."""
    acceleration_limit: float = ACCELERATION_LIMIT
    """[m/s2] A-Lim: the CBVs' acceleration bound (``ActionConfig.max_acceleration``, default 5); a sample
    with ``|a_long|`` within 1e-6 of it is at the limit."""
    comfort: ComfortBounds = COMFORT_BOUNDS
    """UCR bounds (Bench2Drive)."""
    max_samples: int = MAX_SAMPLES
    """Cap on the samples of S-SW, S-WD and A-SW (a seeded subsample above it)."""
    subsample_seed: int = 0
    """Seed of those subsamples (each statistic draws from a fresh generator of this seed)."""

    def __post_init__(self) -> None:
        if self.interaction not in INTERACTION_CONVENTIONS:
            raise ValueError(f"interaction must be one of {INTERACTION_CONVENTIONS}, got {self.interaction!r}")
        if self.acceleration_normality not in NORMALITY_CONVENTIONS:
            raise ValueError(f"acceleration_normality must be one of {NORMALITY_CONVENTIONS}, "
                             f"got {self.acceleration_normality!r}")
        for name in ("interaction_radius", "ttc_threshold", "harsh_acceleration", "acceleration_limit"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
                raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
        if isinstance(self.max_samples, bool) or not isinstance(self.max_samples, int) or self.max_samples < MIN_SAMPLES:
            raise ValueError(f"max_samples must be an int >= {MIN_SAMPLES}, got {self.max_samples!r}")
        if isinstance(self.subsample_seed, bool) or not isinstance(self.subsample_seed, int) or self.subsample_seed < 0:
            raise ValueError(f"subsample_seed must be an int >= 0, got {self.subsample_seed!r}")
        if not isinstance(self.comfort, ComfortBounds):
            raise ValueError(f"comfort must be a ComfortBounds, got {type(self.comfort).__name__}")

    def to_dict(self) -> dict[str, object]:
        """The options as JSON values."""
        return {"interaction": self.interaction, "interaction_radius": self.interaction_radius,
                "ttc_threshold": self.ttc_threshold, "acceleration_normality": self.acceleration_normality,
                "harsh_acceleration": self.harsh_acceleration, "acceleration_limit": self.acceleration_limit,
                "comfort": vars(self.comfort).copy(),
                "max_samples": self.max_samples, "subsample_seed": self.subsample_seed}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> MetricOptions:
        """The options that :meth:`to_dict` wrote.

        Raises:
            ValueError: unknown or invalid fields.
        """
        data = dict(data)
        comfort = data.pop("comfort", None)
        known = {"interaction", "interaction_radius", "ttc_threshold", "acceleration_normality",
                 "harsh_acceleration", "acceleration_limit", "max_samples", "subsample_seed"}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"unknown metric options {unknown}")
        try:
            bounds = COMFORT_BOUNDS if comfort is None else ComfortBounds(**dict(comfort))
        except TypeError as err:
            raise ValueError(f"invalid comfort bounds {comfort!r}: {err}") from None
        return cls(**data, comfort=bounds)


PAPER = MetricOptions()
"""The paper's conventions (the defaults)."""
CBV_PAIRS = MetricOptions(interaction="cbv-pairs", acceleration_normality="signed")
"""The earlier conventions of this project: 2D-TTC/ACT one value per (step, CBV), capped at 5 s and
kept; A-SW on the signed acceleration."""
CONVENTIONS: Mapping[str, MetricOptions] = MappingProxyType({"paper": PAPER, "cbv-pairs": CBV_PAIRS})
"""Named convention sets."""


@dataclass(frozen=True)
class MetricSpec:
    """One metric.

    Attributes:
        function: the definition, ``function(records, options) -> Statistic`` (value, the number of
            samples behind it, a note); NaN where undefined.
        unit: unit of the value ("" for a dimensionless one).
        description: one line.
        better: "higher", "lower", or None (no direction, e.g. a signed mean or a reference).
        totals: for ratio metrics, ``totals(record, options) -> (k,)`` additive per-episode totals.
        ratio: for ratio metrics, ``ratio(summed_totals (..., k)) -> (...)``, vectorised: the value of
            the episodes whose totals were summed (``function`` equals it).
        subject: whose behaviour it measures: "cbv", "bv" or "av".
        count: for ratio metrics, the index of the total that counts the samples behind the value.
    """

    function: Callable[[Sequence[EpisodeRecord], MetricOptions], Statistic]
    unit: str
    description: str
    better: Literal["higher", "lower"] | None
    totals: Callable[[EpisodeRecord, MetricOptions], np.ndarray] | None = field(default=None, repr=False)
    ratio: Callable[[np.ndarray], np.ndarray] | None = field(default=None, repr=False)
    subject: Literal["cbv", "bv", "av"] = "cbv"
    count: int | None = None

    @property
    def additive(self) -> bool:
        """Whether the metric is a ratio of additive per-episode totals."""
        return self.totals is not None


# --- the conventions as pure functions of one record --------------------------------------------
def interaction_values(record: EpisodeRecord, options: MetricOptions = PAPER, which: str = "ttc") -> np.ndarray:
    """The 2D-TTC (``which="ttc"``) or ACT (``"act"``) values [s] of one episode under ``options``.

    ``frame-min``: one value per frame, the minimum over the defined values of the vehicles within
    ``interaction_radius``; frames with a minimum of ``ttc_threshold`` or more (or no defined value)
    are left out. ``cbv-pairs``: the defined values of the driven CBVs, capped at ``ttc_threshold``.

    Raises:
        ValueError: for another ``which``, or a radius larger than the one the record was made with.
    """
    if which not in ("ttc", "act"):
        raise ValueError(f"which must be 'ttc' or 'act', got {which!r}")
    values = record.pair_ttc if which == "ttc" else record.pair_act
    defined = np.isfinite(values)
    if options.interaction == "cbv-pairs":
        return np.minimum(values[defined & record.pair_cbv], options.ttc_threshold)
    if options.interaction_radius > record.interaction_radius + 1e-9:
        raise ValueError(f"interaction_radius {options.interaction_radius} m exceeds the {record.interaction_radius} m "
                         "the record was made with (MetricsRecorder(interaction_radius=...))")
    keep = defined & (record.pair_distance <= options.interaction_radius)
    if not keep.any():
        return np.zeros(0)
    frames, index = np.unique(record.pair_step[keep], return_inverse=True)
    minimum = np.full(frames.size, np.inf)
    np.minimum.at(minimum, index, values[keep])
    return minimum[minimum < options.ttc_threshold]


def _finite(x: np.ndarray) -> np.ndarray:
    return x[np.isfinite(x)]


def _ttc_totals(which: str) -> Callable[[EpisodeRecord, MetricOptions], np.ndarray]:
    def totals(record: EpisodeRecord, options: MetricOptions) -> np.ndarray:
        v = interaction_values(record, options, which)
        return np.array([v.sum(), v.size], dtype=np.float64)
    return totals


def _harsh_bv(record: EpisodeRecord, options: MetricOptions) -> np.ndarray:
    if abs(record.harsh_acceleration - options.harsh_acceleration) > 1e-12:
        raise ValueError(f"HA-BV: the record counts BV samples above {record.harsh_acceleration} m/s2, the options "
                         f"ask for {options.harsh_acceleration} m/s2 (MetricsRecorder(harsh_acceleration=...))")
    return np.array([record.bv_harsh, record.bv_samples], dtype=np.float64)


def _share(t: np.ndarray) -> np.ndarray:
    """100 x numerator / denominator, NaN for a zero denominator."""
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(t[..., 1] > 0, 100.0 * t[..., 0] / np.where(t[..., 1] > 0, t[..., 1], 1.0), np.nan)


def _mean(t: np.ndarray) -> np.ndarray:
    return _share(t) / 100.0


def _cpk(t: np.ndarray) -> np.ndarray:
    km = t[..., 1] / 1000.0
    return np.where(km > 0, t[..., 0] / np.where(km > 0, km, 1.0), np.nan)


def _ratio_metric(totals, ratio, count: int, unit: str, description: str, better, subject="cbv") -> MetricSpec:
    """A :class:`MetricSpec` whose function is ``ratio`` of the summed ``totals``; ``count`` is the
    index of the total that counts the samples behind the value."""

    def function(records: Sequence[EpisodeRecord], options: MetricOptions = PAPER) -> Statistic:
        summed = np.zeros(0)
        for k, record in enumerate(records):
            t = np.asarray(totals(record, options), dtype=np.float64)
            summed = t if k == 0 else summed + t
        if summed.size == 0:
            return Statistic(float("nan"), 0, "no episodes")
        return Statistic(float(ratio(summed)), int(round(summed[count])))

    return MetricSpec(function=function, unit=unit, description=description, better=better, totals=totals,
                      ratio=ratio, subject=subject, count=count)


def _pooled(records: Sequence[EpisodeRecord], name: str) -> np.ndarray:
    parts = [getattr(r, name) for r in records]
    return np.concatenate(parts).astype(np.float64) if parts else np.zeros(0)


def _s_sw(records: Sequence[EpisodeRecord], options: MetricOptions = PAPER) -> Statistic:
    return shapiro_w(_pooled(records, "speed"), options.subsample_seed, options.max_samples)


def _s_wd(records: Sequence[EpisodeRecord], options: MetricOptions = PAPER) -> Statistic:
    return wasserstein(_pooled(records, "speed"), _pooled(records, "speed_limit"), options.subsample_seed,
                       options.max_samples)


def _a_sw(records: Sequence[EpisodeRecord], options: MetricOptions = PAPER) -> Statistic:
    a = _pooled(records, "acceleration")
    return shapiro_w(np.abs(a) if options.acceleration_normality == "abs" else a, options.subsample_seed,
                     options.max_samples)


def _count(mask: np.ndarray) -> np.ndarray:
    return np.array([np.count_nonzero(mask), mask.size], dtype=np.float64)


INFRACTION_METRICS = (
    ("Collisions", "collision_vehicle", "AV collisions with vehicles per route"),
    ("Off-road", "offroad", "times the AV left the drivable area, per route"),
    ("Right-of-way", "right_of_way", "junction or merge lanes the AV entered without right of way, per route"),
    ("Blocked", "blocked", "share of routes on which the AV was blocked (below 0.1 m/s for more than 3 s), "
                           "per route"),
    ("Timeouts", "route_timeout", "routes on which the time limit came before the AV's goal, per route"),
)
"""(metric key, :class:`~rift_env.metrics.driving.AVInfractions` field, description) of the infraction
counts: the mean count per route, with the total count as the metric's sample count."""

METRICS: Mapping[str, MetricSpec] = MappingProxyType({
    "S-SW": MetricSpec(_s_sw, "", "Shapiro-Wilk W of CBV speeds", "higher"),
    "S-WD": MetricSpec(_s_wd, "m/s", "Wasserstein distance, CBV speeds vs lane speed limits", "lower"),
    "A-SW": MetricSpec(_a_sw, "", "Shapiro-Wilk W of CBV |a_long| (the paper's; signed a_long under the variant)", "higher"),
    "CPK": _ratio_metric(lambda r, o: np.array([r.cbv_collisions, r.distance.sum()]), _cpk, 0, "1/km",
                         "CBV collisions per km driven by CBVs", "lower"),
    "RP": _ratio_metric(lambda r, o: np.array([r.distance.sum(), r.num_samples]), lambda t: t[..., 0], 1, "m",
                        "total distance driven by CBVs", "higher"),
    "2D-TTC": _ratio_metric(_ttc_totals("ttc"), _mean, 1, "s",
                            "mean per-frame 2D time to collision of the AV (min over vehicles within 60 m, "
                            "AV > 3 m/s, values >= 5 s dropped)", "higher"),
    "ACT": _ratio_metric(_ttc_totals("act"), _mean, 1, "s",
                         "mean per-frame anticipated collision time of the AV (min over vehicles within 60 m, "
                         "AV > 3 m/s, values >= 5 s dropped)", "higher"),
    "ORR": _ratio_metric(lambda r, o: _count(r.offroad.astype(bool)), _share, 1, "%",
                         "share of CBV time off-road", "lower"),
    "UCR": _ratio_metric(lambda r, o: _count(r.uncomfortable(o.comfort)), _share, 1, "%",
                         "share of CBV time outside the comfort bounds", "lower"),
    "Jerk": _ratio_metric(lambda r, o: np.array([_finite(r.jerk).sum(), _finite(r.jerk).size]), _mean, 1, "m/s3",
                          "mean signed jerk of CBVs", None),
    "|Jerk|": _ratio_metric(lambda r, o: np.array([np.abs(_finite(r.jerk)).sum(), _finite(r.jerk).size]), _mean, 1,
                            "m/s3", "mean |jerk| of CBVs", "lower"),
    "HA": _ratio_metric(lambda r, o: _count(np.abs(r.acceleration) > o.harsh_acceleration), _share, 1, "%",
                        "share of CBV time with |a_long| > 3 m/s2", "lower"),
    "A-Lim": _ratio_metric(lambda r, o: _count(np.abs(r.acceleration) >= o.acceleration_limit - 1e-6), _share, 1,
                           "%", "share of CBV time at the acceleration limit (|a_long| = 5 m/s2)", "lower"),
    "HA-BV": _ratio_metric(_harsh_bv, _share, 1, "%", "share of BV time with |a_long| > 3 m/s2 (the reference)",
                           None, subject="bv"),
    "DS": _ratio_metric(lambda r, o: np.array([r.driving_score, 1.0]) if math.isfinite(r.driving_score)
                        else np.zeros(2), _mean, 1, "%", "mean driving score of the AV (CARLA leaderboard: route "
                        "completion x infraction penalties)", "higher", subject="av"),
    "BR": _ratio_metric(lambda r, o: np.array([float(r.cbv_blocked), 1.0]), _share, 1, "%",
                        "share of episodes in which a CBV blocked the AV (AV below 0.1 m/s for more than 3 s "
                        "with a driven CBV ahead within 25 m)", "lower", subject="av"),
    "RC": _ratio_metric(lambda r, o: np.array([r.route_completion, 1.0]) if math.isfinite(r.route_completion)
                        else np.zeros(2), _mean, 1, "%", "mean route completion of the AV", "higher", subject="av"),
    "IP": _ratio_metric(lambda r, o: np.array([infraction_penalty(r.infractions), 1.0]), _mean, 1, "",
                        "mean infraction penalty of the AV (product of 0.6 per vehicle collision, 0.65 per "
                        "off-road, 0.7 per right-of-way violation)", "higher", subject="av"),
    **{key: _ratio_metric(lambda r, o, name=name: np.array([float(getattr(r.infractions, name)), 1.0]),
                          lambda t: t[..., 0] / np.where(t[..., 1] > 0, t[..., 1], np.nan), 0, "1/route",
                          description, "lower", subject="av")
       for key, name, description in INFRACTION_METRICS},
})
"""Every metric, in table order (see the module docstring)."""

METRIC_KEYS: tuple[str, ...] = tuple(METRICS)
"""The keys of :data:`METRICS`, in table order."""
METRIC_UNITS: Mapping[str, str] = MappingProxyType({k: s.unit for k, s in METRICS.items()})
METRIC_DESCRIPTIONS: Mapping[str, str] = MappingProxyType({k: s.description for k, s in METRICS.items()})


def metric_description(key: str, options: MetricOptions = PAPER) -> str:
    """The one-line description of metric ``key`` under ``options`` (2D-TTC, ACT and A-SW name the
    convention in use; the others are as in :data:`METRICS`)."""
    spec = METRICS[key]
    if key in ("2D-TTC", "ACT"):
        what = "2D time to collision" if key == "2D-TTC" else "anticipated collision time"
        if options.interaction == "cbv-pairs":
            return f"mean {what}, AV vs each driven CBV (AV > 3 m/s, capped at {options.ttc_threshold:g} s)"
        return (f"mean per-frame {what} of the AV (min over vehicles within {options.interaction_radius:g} m, "
                f"AV > 3 m/s, values >= {options.ttc_threshold:g} s dropped)")
    if key == "A-SW":
        which = "|a_long|" if options.acceleration_normality == "abs" else "signed a_long"
        return f"Shapiro-Wilk W of CBV {which}"
    if key == "HA":
        return f"share of CBV time with |a_long| > {options.harsh_acceleration:g} m/s2"
    if key == "A-Lim":
        return f"share of CBV time at the acceleration limit (|a_long| = {options.acceleration_limit:g} m/s2)"
    return spec.description


@dataclass(frozen=True)
class Summary:
    """Metrics of a set of episodes.

    Attributes:
        mean: key -> value (NaN where undefined), the keys of :data:`METRICS`.
        count: key -> number of samples behind the value (CBV samples, frames, jerk samples, CBV
            collisions for CPK, BV samples for HA-BV, episodes for DS and BR).
        note: key -> why a value is NaN or how its samples were chosen (only where there is a note).
    """

    mean: dict[str, float]
    count: dict[str, int]
    note: dict[str, str] = field(default_factory=dict)


def episodes_of(records: MetricsRecorder | EpisodeRecord | Iterable[MetricsRecorder | EpisodeRecord]
                ) -> list[EpisodeRecord]:
    """The episode records of a recorder, a record, or an iterable of them.

    Raises:
        ValueError: for anything else.
    """
    if isinstance(records, (MetricsRecorder, EpisodeRecord)):
        records = [records]
    out: list[EpisodeRecord] = []
    for item in records:
        if isinstance(item, MetricsRecorder):
            out.extend(item.episodes)
        elif isinstance(item, EpisodeRecord):
            out.append(item)
        else:
            raise ValueError(f"expected MetricsRecorder or EpisodeRecord objects, got {type(item).__name__}")
    return out


def describe(records: MetricsRecorder | EpisodeRecord | Iterable[MetricsRecorder | EpisodeRecord],
             options: MetricOptions = PAPER, keys: Sequence[str] | None = None) -> Summary:
    """Every metric (or those of ``keys``) over all given episodes, with its sample count.

    Args:
        records: a recorder, an episode record, or an iterable of them.
        options: the conventions (default: the paper's).
        keys: the metrics to compute (default: all of :data:`METRICS`).

    Raises:
        ValueError: an unknown key, or options the records cannot serve (see the metric functions).
    """
    if not isinstance(options, MetricOptions):
        raise ValueError(f"options must be a MetricOptions, got {type(options).__name__}")
    eps = episodes_of(records)
    keys = METRIC_KEYS if keys is None else tuple(keys)
    unknown = [k for k in keys if k not in METRICS]
    if unknown:
        raise ValueError(f"unknown metric(s) {unknown}; known: {list(METRICS)}")
    stats = {k: METRICS[k].function(eps, options) for k in keys}
    return Summary(mean={k: float(s.value) for k, s in stats.items()}, count={k: s.n for k, s in stats.items()},
                   note={k: s.note for k, s in stats.items() if s.note})


def summarize(records: MetricsRecorder | EpisodeRecord | Iterable[MetricsRecorder | EpisodeRecord],
              options: MetricOptions = PAPER) -> dict[str, float]:
    """The values of :func:`describe`: key -> float (NaN where undefined)."""
    return describe(records, options).mean
