"""Paired comparisons of two evaluations on the same episodes: differences with bootstrap intervals,
per-episode totals (the small record of an evaluation), the table and the verdict sentence.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any, cast

import numpy as np

from rift_agents.evaluation.reports import (
    DEFAULT_BOOTSTRAP,
    BootstrapConfig,
    Episode,
    Estimate,
    EvaluationReport,
    _estimate,
    _json_float,
    _overall_draws,
    _strata_members,
    _stratum_draws,
    additive_values,
    metric_values,
)
from rift_env.metrics import METRICS, PAPER, MetricOptions


@dataclass(frozen=True)
class PairedDifference:
    """``a - b`` of two reports on identical episodes (see :func:`paired_difference`).

    Attributes:
        metrics: key -> :class:`Estimate` of the difference over all episodes.
        per_scenario: scenario -> key -> the same over that scenario's episodes.
        episodes: the common episodes.
    """

    metrics: Mapping[str, Estimate]
    per_scenario: Mapping[str, Mapping[str, Estimate]]
    episodes: tuple[Episode, ...]

    def significant(self) -> dict[str, bool]:
        """Key -> whether the interval of the difference excludes 0."""
        return {k: e.excludes_zero for k, e in self.metrics.items()}

    def verdicts(self, scenario: str | None = None) -> dict[str, str]:
        """Key -> what the difference ``a - b`` says of ``a`` (over all episodes, or those of
        ``scenario``), by the metric's direction (:attr:`rift_env.metrics.MetricSpec.better`): "better"
        or "worse" where the interval excludes 0, "higher" or "lower" for a metric without a direction,
        "no significant difference" otherwise (an undefined interval included)."""
        out = {}
        for key, e in (self.metrics if scenario is None else self.per_scenario[scenario]).items():
            if not e.excludes_zero:
                out[key] = "no significant difference"
                continue
            higher = e.ci_low > 0.0
            better = METRICS[key].better if key in METRICS else None
            out[key] = ("higher" if higher else "lower") if better is None else \
                ("better" if higher == (better == "higher") else "worse")
        return out

    def to_dict(self) -> dict[str, Any]:
        """The difference as a JSON-ready dict: episodes, and the estimates over all episodes and per
        scenario."""
        return {"episodes": [[e.scenario, e.seed] for e in self.episodes],
                "metrics": {k: e.to_dict() for k, e in self.metrics.items()},
                "per_scenario": {n: {k: e.to_dict() for k, e in m.items()} for n, m in self.per_scenario.items()}}


def paired_difference(a: EvaluationReport, b: EvaluationReport, keys: Sequence[str] | None = None,
                      bootstrap: BootstrapConfig | None = None) -> PairedDifference:
    """``metric(a) - metric(b)`` on identical episodes, with a paired bootstrap interval.

    Each resample draws the same episodes for both reports (stratified by scenario as in
    :func:`report_of`) and takes the difference of the two metrics computed on them, so the
    scenario-to-scenario variation common to both cancels.

    Args:
        a: a report with records (the minuend).
        b: a report with records over the same episodes as ``a`` (the order may differ) and equal options.
        keys: the metrics (default: those both reports have).
        bootstrap: the interval settings (default: ``a``'s).

    Raises:
        ValueError: different episodes or options, or a report without records.
    """
    if not a.records or not b.records:
        raise ValueError("paired_difference needs the per-episode records of both reports "
                         "(save them with EvaluationReport.save(path, records=True))")
    if set(a.episodes) != set(b.episodes):
        only_a, only_b = sorted(set(a.episodes) - set(b.episodes)), sorted(set(b.episodes) - set(a.episodes))
        raise ValueError(f"the reports cover different episodes (only in a: {only_a[:5]}, only in b: {only_b[:5]}); "
                         "a paired difference needs identical seeds")
    if a.options != b.options:
        raise ValueError(f"the reports use different metric options ({a.options} vs {b.options})")
    config = bootstrap or a.bootstrap
    episodes = tuple(sorted(a.episodes))
    rec_a = dict(zip(a.episodes, a.records, strict=True))
    rec_b = dict(zip(b.episodes, b.records, strict=True))
    ra, rb = [rec_a[e] for e in episodes], [rec_b[e] for e in episodes]
    keys = [k for k in a.metrics if k in b.metrics] if keys is None else list(keys)

    def diff(key, members, draws):
        va, _, sa = metric_values(key, [ra[i] for i in members], draws, a.options)
        vb, _, sb = metric_values(key, [rb[i] for i in members], draws, a.options)
        return _estimate(va - vb, 0, sa - sb, len(members), config)

    return _difference(episodes, keys, config, diff)


def _difference(episodes: tuple[Episode, ...], keys: Sequence[str], config: BootstrapConfig, diff) -> PairedDifference:
    """A :class:`PairedDifference` from ``diff(key, members, draws) -> Estimate`` over all episodes and
    per scenario, with :func:`report_of`'s stratified draws."""
    strata = _stratum_draws(episodes, config)
    overall = _overall_draws(episodes, config, strata)
    metrics = {k: diff(k, list(range(len(episodes))), overall) for k in keys}
    per_scenario = {name: MappingProxyType({k: diff(k, members, draws) for k in keys})
                    for name, members, draws in _strata_members(episodes, strata)}
    return PairedDifference(MappingProxyType(metrics), MappingProxyType(per_scenario), episodes)


TOTALS_FORMAT = "rift-episode-totals/1"


@dataclass(frozen=True)
class EpisodeTotals:
    """The per-episode totals of every ratio metric of a report (:attr:`rift_env.metrics.MetricSpec.totals`).

    A few numbers per episode and metric instead of the records: enough to recompute those metrics,
    their intervals (:meth:`estimates`) and paired differences between two policies on the same
    episodes (:func:`totals_difference`) with the same floats as from the records. What a small result
    file keeps (the distribution metrics S-SW, S-WD and A-SW need the records).

    Attributes:
        episodes: the episodes, in the report's order.
        totals: metric key -> ``(episodes, k)`` totals.
        options: the metric conventions they were computed under.
    """

    episodes: tuple[Episode, ...]
    totals: Mapping[str, np.ndarray]
    options: MetricOptions = PAPER

    @classmethod
    def of(cls, report: EvaluationReport) -> EpisodeTotals:
        """The totals of ``report``'s records (every ratio metric of :data:`rift_env.metrics.METRICS`)."""
        if not report.records:
            raise ValueError("EpisodeTotals.of needs a report with its per-episode records")
        totals = {k: np.stack([np.asarray(cast(Callable, spec.totals)(r, report.options), dtype=np.float64)
                               for r in report.records])
                  for k, spec in METRICS.items() if spec.additive}  # additive: totals is set
        return cls(tuple(report.episodes), MappingProxyType(totals), report.options)

    def estimates(self, bootstrap: BootstrapConfig = DEFAULT_BOOTSTRAP,
                  ) -> tuple[dict[str, Estimate], dict[str, dict[str, Estimate]]]:
        """The metrics with their intervals over all episodes and per scenario, as :func:`report_of`
        gives them for the same episodes."""
        strata = _stratum_draws(self.episodes, bootstrap)
        overall = _overall_draws(self.episodes, bootstrap, strata)

        def estimate(key, members, draws):
            return _estimate(*additive_values(key, self.totals[key][members], draws), len(members), bootstrap)

        metrics = {k: estimate(k, list(range(len(self.episodes))), overall) for k in self.totals}
        per_scenario = {name: {k: estimate(k, members, draws) for k in self.totals}
                        for name, members, draws in _strata_members(self.episodes, strata)}
        return metrics, per_scenario

    def to_dict(self) -> dict[str, Any]:
        """The totals as a JSON-ready dict with their format tag (what :meth:`from_dict` reads)."""
        return {"format": TOTALS_FORMAT, "episodes": [[e.scenario, e.seed] for e in self.episodes],
                "options": self.options.to_dict(),
                "totals": {k: [[_json_float(x) for x in row] for row in v.tolist()] for k, v in self.totals.items()}}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> EpisodeTotals:
        """The totals that :meth:`to_dict` wrote.

        Raises:
            ValueError: not totals of this format, or misaligned.
        """
        if not isinstance(data, Mapping) or data.get("format") != TOTALS_FORMAT:
            raise ValueError(f"not episode totals of format {TOTALS_FORMAT!r}")
        episodes = tuple(Episode(str(s), int(seed)) for s, seed in data["episodes"])
        totals = {str(k): np.array([[float(x) for x in row] for row in v], dtype=np.float64).reshape(len(episodes), -1)
                  for k, v in data["totals"].items()}
        unknown = [k for k in totals if k not in METRICS or not METRICS[k].additive]
        if unknown:
            raise ValueError(f"totals of unknown or non-ratio metrics {unknown}")
        return cls(episodes, MappingProxyType(totals), MetricOptions.from_dict(data["options"]))


def totals_difference(a: EpisodeTotals, b: EpisodeTotals, keys: Sequence[str] | None = None,
                      bootstrap: BootstrapConfig = DEFAULT_BOOTSTRAP) -> PairedDifference:
    """:func:`paired_difference` of the ratio metrics from two :class:`EpisodeTotals` on identical
    episodes (the same floats as from the records).

    Raises:
        ValueError: different episodes or options, or an unknown key.
    """
    if set(a.episodes) != set(b.episodes):
        raise ValueError("the totals cover different episodes; a paired difference needs identical seeds")
    if a.options != b.options:
        raise ValueError(f"the totals use different metric options ({a.options} vs {b.options})")
    keys = [k for k in a.totals if k in b.totals] if keys is None else list(keys)
    missing = [k for k in keys if k not in a.totals or k not in b.totals]
    if missing:
        raise ValueError(f"no totals of {missing}")
    episodes = tuple(sorted(a.episodes))
    order_a, order_b = ({e: i for i, e in enumerate(t.episodes)} for t in (a, b))
    ia, ib = [order_a[e] for e in episodes], [order_b[e] for e in episodes]

    def diff(key, members, draws):
        va, _, sa = additive_values(key, a.totals[key][ia][members], draws)
        vb, _, sb = additive_values(key, b.totals[key][ib][members], draws)
        return _estimate(va - vb, 0, sa - sb, len(members), bootstrap)

    return _difference(episodes, keys, bootstrap, diff)


# --- running the episodes -------------------------------------------------------------------------
def _cell(estimate: Estimate) -> str:
    return f"{estimate.mean:.3g} [{estimate.ci_low:.3g}, {estimate.ci_high:.3g}]"


def comparison_table(a: EvaluationReport, b: EvaluationReport, diff: PairedDifference,
                     labels: tuple[str, str] = ("a", "b"), keys: Sequence[str] | None = None,
                     scenario: str | None = None) -> list[str]:
    """Markdown rows: each metric of ``a`` and ``b`` with its 95 % interval, the paired difference
    ``a - b`` with its interval (``*`` where it excludes 0) and its verdict
    (:meth:`PairedDifference.verdicts`); over all episodes, or those of ``scenario``."""
    keys = list(diff.metrics if keys is None else keys)
    la, lb = labels
    if scenario is None:
        ma, mb, md = a.metrics, b.metrics, diff.metrics
    else:
        ma, mb, md = a.per_scenario[scenario], b.per_scenario[scenario], diff.per_scenario[scenario]
    verdicts = diff.verdicts(scenario)
    rows = [f"| metric | {la} | {lb} | {la} - {lb} | {la} is |", "|---|---|---|---|---|"]
    for k in keys:
        mark = " *" if md[k].excludes_zero else ""
        rows.append(f"| {k} | {_cell(ma[k])} | {_cell(mb[k])} | {_cell(md[k])}{mark} | {verdicts[k]} |")
    return rows


def paired_comparison(a: EvaluationReport, b: EvaluationReport, keys: Sequence[str] | None = None) -> dict[str, Any]:
    """The paired comparison of ``a`` against ``b`` on their common metrics as JSON values: each side's
    estimates, the difference ``a - b`` (:func:`paired_difference`) and its verdicts
    (:meth:`PairedDifference.verdicts`), over all episodes and per scenario."""
    keys = [k for k in (a.metrics if keys is None else keys) if k in a.metrics and k in b.metrics]
    diff = paired_difference(a, b, keys)
    return {"episodes": len(diff.episodes), "verdicts": diff.verdicts(),
            "difference": {k: e.to_dict() for k, e in diff.metrics.items()},
            "a": {k: a.metrics[k].to_dict() for k in keys}, "b": {k: b.metrics[k].to_dict() for k in keys},
            "per_scenario": {name: {"difference": {k: e.to_dict() for k, e in m.items()},
                                    "verdicts": diff.verdicts(name)}
                             for name, m in diff.per_scenario.items()}}


def verdict_sentence(diff: PairedDifference, label: str, keys: Sequence[str] | None = None) -> str:
    """The verdicts of ``diff`` in one sentence: which metrics ``label`` (the minuend) made
    significantly better or worse, and how many showed no significant difference."""
    verdicts = {k: v for k, v in diff.verdicts().items() if keys is None or k in keys}
    groups = {word: [k for k, v in verdicts.items() if v == word] for word in ("better", "worse", "higher", "lower")}
    parts = [f"significantly {word}: {', '.join(names)}" for word, names in groups.items() if names]
    rest = sum(v == "no significant difference" for v in verdicts.values())
    if not parts:
        return (f"{label}: no significant difference on any of the {rest} metrics "
                f"({len(diff.episodes)} paired episodes, 95 % intervals).")
    return (f"{label}: " + "; ".join(parts) + f"; no significant difference on the other {rest} "
            f"({len(diff.episodes)} paired episodes, 95 % intervals).")
