"""One evaluator for every caller: metrics with bootstrap confidence intervals over scenario instances.

:func:`evaluate` runs a CBV policy on evaluation *episodes* (a scenario and a seed each), records
every episode with :class:`rift_env.metrics.MetricsRecorder` and returns an :class:`EvaluationReport`:
``report.metrics[KEY]`` and ``report.per_scenario[NAME][KEY]`` are :class:`Estimate` objects (``mean``,
``ci_low``, ``ci_high``) for every metric of :data:`rift_env.metrics.METRICS`. :func:`paired_difference`
compares two reports on identical episodes.

Policies:

* a planner (:class:`~rift_agents.planner.model.PlutoPolicy`, or a greedy
  :class:`~rift_agents.agent.PlannerAgent`): ``concurrent_scenarios`` scenarios run at once, each a
  stream of the episodes (:func:`rift_agents.rollout.collect`), spread over the env workers and stepped
  in lock step, and the CBVs of all of them are planned in one batched call per step; the greedy
  candidate is executed. The planner's floats depend on its batch, so the report depends on
  ``concurrent_scenarios`` (to rounding, seen as a near-tie decided the other way now and then), never
  on the number of workers or the backend. ``concurrent_scenarios=None`` plans each scenario's CBVs in
  a call of their own, whatever runs beside it: the evaluations recorded before the option existed,
  reproduced bit for bit, and about half as fast;
  ``horizon > 0`` also forward-simulates every candidate for the mean executed return (a diagnostic);
* any callable from one CBV observation to its action (e.g. :class:`rift_env.ReferenceLineFollower`,
  a sampling :class:`~rift_agents.agent.PlannerAgent`, a Stable-Baselines3 ``predict`` wrapper with
  ``env_overrides`` for its action and observation layout); with ``workers > 1`` it runs in ``spawn``
  worker processes and must be picklable.

Determinism: everything runs under ``torch.inference_mode()`` with the planner in eval mode and every
parameter's ``requires_grad`` off for the duration (restored afterwards), so a planner gives the same
numbers whatever its training state, wherever it is evaluated. A seeded reset determines a scenario, a
planner's choices do not depend on how the episodes are split over workers, and the bootstrap is
seeded: the same policy, episodes and settings give an identical report.

Confidence intervals (:class:`BootstrapConfig`): percentile bootstrap over **episodes**, the
resampling unit being one scenario instance (scenario, seed): a resample draws episodes with
replacement and recomputes each metric from the drawn episodes' records exactly as the point estimate
is computed (ratio metrics from summed per-episode totals, the distribution statistics from the pooled
samples). The overall metrics resample within each scenario (stratified: each resample keeps the
number of episodes per scenario, as the evaluation design fixes it); ``per_scenario`` resamples that
scenario's episodes with the same draws. ``ci_low``/``ci_high`` are the ``(1 -+ confidence) / 2``
quantiles (numpy's linear interpolation) of the resampled values that are defined; a metric undefined
on a resample (e.g. 2D-TTC without any frame) is left out of it, and :attr:`Estimate.undefined` counts
those resamples.

Reports serialise to strict JSON (:meth:`EvaluationReport.save`, atomic, :mod:`rift_env.io`), with
the per-episode records where asked (needed for :func:`paired_difference` after loading).
"""

from __future__ import annotations

import dataclasses
import json
import math
import zlib
from collections.abc import Callable, Iterable, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any, Literal, cast

import numpy as np
import torch

from rift_agents.backends import BackendConfig, backend_config, make_executor
from rift_agents.planner.model import PlutoPolicy
from rift_agents.workers import DEFAULT_CONCURRENT_SCENARIOS
from rift_env.io import atomic_write_json
from rift_env.metrics import METRICS, PAPER, EpisodeRecord, MetricOptions, MetricsRecorder
from rift_env.metrics.recorder import episode_record_from_dict, episode_record_to_dict

REPORT_FORMAT = "rift-evaluation-report/1"
EVAL_SEED_OFFSET = 1_000_000
"""Evaluation seeds start here, disjoint from the training seeds (below 1,000,000)."""


# --- configuration and results ------------------------------------------------------------------
@dataclass(frozen=True, order=True)
class Episode:
    """One scenario instance: the resampling unit of the confidence intervals."""

    scenario: str
    seed: int


def episodes_for(scenarios: str | Sequence[str], seeds: Iterable[int],
                 pairing: Literal["cross", "cycle"] = "cross") -> tuple[Episode, ...]:
    """The episodes of an evaluation.

    Args:
        scenarios: a scenario name or several.
        seeds: the seeds.
        pairing: ``"cross"``: every scenario with every seed (``len(scenarios) x len(seeds)``
            episodes, scenario-major); ``"cycle"``: seed ``s`` runs ``scenarios[s % len(scenarios)]``
            (:func:`rift_agents.scenarios.scenario_of`, the convention of the fine-tuning collection).

    Raises:
        ValueError: an unknown or repeated scenario, no or repeated seeds, or another pairing.
    """
    from rift_agents.scenarios import check_scenarios, scenario_of

    names = check_scenarios((scenarios,) if isinstance(scenarios, str) else tuple(scenarios), "scenarios")
    seed_list = [int(s) for s in seeds]
    if not seed_list:
        raise ValueError("seeds must not be empty")
    if len(set(seed_list)) != len(seed_list):
        raise ValueError("seeds must not repeat")
    if pairing == "cross":
        return tuple(Episode(name, s) for name in names for s in seed_list)
    if pairing == "cycle":
        return tuple(Episode(scenario_of(s, names), s) for s in seed_list)
    raise ValueError(f"pairing must be 'cross' or 'cycle', got {pairing!r}")


@dataclass(frozen=True)
class BootstrapConfig:
    """How the confidence intervals are computed (see the module docstring)."""

    resamples: int = 2000
    """bootstrap resamples (0: no intervals, ``ci_low``/``ci_high`` NaN)"""
    confidence: float = 0.95
    """coverage of the interval"""
    seed: int = 0
    """seed of the resampling"""
    stratified: bool = True
    """resample the overall metrics within each scenario (False: over all episodes together)"""

    def __post_init__(self) -> None:
        if isinstance(self.resamples, bool) or not isinstance(self.resamples, int) or self.resamples < 0:
            raise ValueError(f"resamples must be an int >= 0, got {self.resamples!r}")
        if not isinstance(self.confidence, (int, float)) or not 0.0 < self.confidence < 1.0:
            raise ValueError(f"confidence must be in (0, 1), got {self.confidence!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"seed must be an int >= 0, got {self.seed!r}")

    def to_dict(self) -> dict[str, Any]:
        """The settings as a JSON-ready dict."""
        return {"resamples": self.resamples, "confidence": self.confidence, "seed": self.seed,
                "stratified": self.stratified}


DEFAULT_BOOTSTRAP = BootstrapConfig()
"""2000 percentile-bootstrap resamples, 95 %, seed 0, stratified by scenario."""


@dataclass(frozen=True, eq=False)
class Estimate:
    """A metric over a set of episodes with its bootstrap confidence interval.

    Attributes:
        mean: the metric on all the episodes (NaN where undefined).
        ci_low, ci_high: the interval's bounds (NaN without resamples or without a defined resample).
        episodes: episodes behind it.
        samples: samples behind ``mean`` (CBV samples, frames, ...; see the metric).
        undefined: resamples on which the metric was undefined (left out of the interval).
    """

    mean: float
    ci_low: float
    ci_high: float
    episodes: int
    samples: int = 0
    undefined: int = 0

    def __eq__(self, other: object) -> bool:
        """Field-wise equality in which NaN equals NaN (an undefined metric is reproduced exactly too)."""
        if not isinstance(other, Estimate):
            return NotImplemented
        return all(a == b or (isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b))
                   for a, b in zip(self._values(), other._values(), strict=True))

    __hash__ = None  # type: ignore[assignment]

    def _values(self) -> tuple:
        return (float(self.mean), float(self.ci_low), float(self.ci_high), self.episodes, self.samples, self.undefined)

    @property
    def excludes_zero(self) -> bool:
        """Whether the interval lies strictly on one side of 0 (for a difference: significant)."""
        return bool(self.ci_low > 0.0 or self.ci_high < 0.0)

    def to_dict(self) -> dict[str, Any]:
        """The estimate as a JSON-ready dict (non-finite floats as strings; :meth:`from_dict` reads it)."""
        return {"mean": _json_float(self.mean), "ci_low": _json_float(self.ci_low),
                "ci_high": _json_float(self.ci_high), "episodes": self.episodes, "samples": self.samples,
                "undefined": self.undefined}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Estimate:
        """The estimate that :meth:`to_dict` wrote."""
        return cls(mean=float(data["mean"]), ci_low=float(data["ci_low"]), ci_high=float(data["ci_high"]),
                   episodes=int(data["episodes"]), samples=int(data.get("samples", 0)),
                   undefined=int(data.get("undefined", 0)))


def _json_float(value: float) -> float | str:
    """NaN and infinities as ``"NaN"``, ``"Infinity"``, ``"-Infinity"`` (``float()`` reads them back)."""
    value = float(value)
    if math.isfinite(value):
        return value
    return "NaN" if math.isnan(value) else ("Infinity" if value > 0 else "-Infinity")


@dataclass(frozen=True)
class EvaluationReport:
    """The result of :func:`evaluate` (or :func:`report_of`).

    Attributes:
        metrics: key -> :class:`Estimate` over all episodes.
        per_scenario: scenario -> key -> :class:`Estimate` over that scenario's episodes.
        episodes: the episodes that ran, in order (a seed whose reset selects no CBV runs none).
        options: the metric conventions.
        bootstrap: the interval settings.
        records: the per-episode records, aligned with ``episodes`` (empty for a report loaded
            without them).
        policy: a name of the evaluated policy.
        executed_return: mean forward-simulation return of the executed candidates over the CBV
            steps (planner with ``horizon > 0``; NaN otherwise): a diagnostic.
        cbv_steps: CBV steps planned (planner path; 0 otherwise).
        releases: how CBVs left (callable path): route_end, collision, lost, truncated, ...
        skipped: episodes requested that ran no CBV step (their reset selected no CBV).
        meta: free JSON data of the caller.
        transitions: the planner path's transitions (with ``keep_transitions``; never serialised).
    """

    metrics: Mapping[str, Estimate]
    per_scenario: Mapping[str, Mapping[str, Estimate]]
    episodes: tuple[Episode, ...]
    options: MetricOptions = PAPER
    bootstrap: BootstrapConfig = DEFAULT_BOOTSTRAP
    records: tuple[EpisodeRecord, ...] = field(default=(), repr=False, compare=False)
    policy: str = ""
    executed_return: float = float("nan")
    cbv_steps: int = 0
    releases: Mapping[str, int] = field(default_factory=dict)
    skipped: tuple[Episode, ...] = ()
    meta: Mapping[str, Any] = field(default_factory=dict)
    transitions: Any = field(default=None, repr=False, compare=False)

    @property
    def means(self) -> dict[str, float]:
        """Key -> mean over all episodes."""
        return {k: e.mean for k, e in self.metrics.items()}

    def scenario_means(self) -> dict[str, dict[str, float]]:
        """Scenario -> key -> mean."""
        return {name: {k: e.mean for k, e in m.items()} for name, m in self.per_scenario.items()}

    def records_of(self, scenario: str) -> list[EpisodeRecord]:
        """The records of one scenario's episodes."""
        return [r for e, r in zip(self.episodes, self.records, strict=True) if e.scenario == scenario]

    def restricted_to(self, episodes: Iterable[Episode]) -> EvaluationReport:
        """The report of a subset of its episodes, its statistics computed again from their records
        (:func:`report_of`, the same options and bootstrap settings), e.g. the seeds another report shares.

        Raises:
            ValueError: a report without records, or an episode it does not hold.
        """
        wanted = set(episodes)
        missing = sorted(wanted - set(self.episodes) - set(self.skipped))
        if missing:
            raise ValueError(f"the report holds no episode {missing[:5]}")
        if not self.records:
            raise ValueError("restricted_to needs the per-episode records (EvaluationReport.save(path, records=True))")
        kept = [(e, r) for e, r in zip(self.episodes, self.records, strict=True) if e in wanted]
        return report_of([r for _, r in kept], [e for e, _ in kept], self.options, self.bootstrap,
                         keys=tuple(self.metrics), policy=self.policy, meta=dict(self.meta),
                         skipped=tuple(e for e in self.skipped if e in wanted))

    def to_dict(self, records: bool = True) -> dict[str, Any]:
        """Strict-JSON values of the report (with the per-episode records when ``records``)."""
        return {
            "format": REPORT_FORMAT, "policy": self.policy,
            "episodes": [[e.scenario, e.seed] for e in self.episodes],
            "skipped": [[e.scenario, e.seed] for e in self.skipped],
            "options": self.options.to_dict(), "bootstrap": self.bootstrap.to_dict(),
            "metrics": {k: e.to_dict() for k, e in self.metrics.items()},
            "per_scenario": {name: {k: e.to_dict() for k, e in m.items()} for name, m in self.per_scenario.items()},
            "executed_return": _json_float(self.executed_return), "cbv_steps": int(self.cbv_steps),
            "releases": dict(self.releases), "meta": dict(self.meta),
            "records": [episode_record_to_dict(r) for r in self.records] if records else None,
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> EvaluationReport:
        """The report that :meth:`to_dict` wrote.

        Raises:
            ValueError: not a report of this format, or incomplete.
        """
        if not isinstance(data, Mapping) or data.get("format") != REPORT_FORMAT:
            raise ValueError(f"not an evaluation report of format {REPORT_FORMAT!r}")
        try:
            episodes = tuple(Episode(str(s), int(seed)) for s, seed in data["episodes"])
            records = tuple(episode_record_from_dict(r) for r in (data.get("records") or ()))
            if records and len(records) != len(episodes):
                raise ValueError(f"{len(records)} records for {len(episodes)} episodes")
            return cls(
                metrics=MappingProxyType({str(k): Estimate.from_dict(v) for k, v in data["metrics"].items()}),
                per_scenario=MappingProxyType({str(n): MappingProxyType({str(k): Estimate.from_dict(v)
                                                                         for k, v in m.items()})
                                               for n, m in data["per_scenario"].items()}),
                episodes=episodes, options=MetricOptions.from_dict(data["options"]),
                bootstrap=BootstrapConfig(**data["bootstrap"]), records=records, policy=str(data.get("policy", "")),
                executed_return=float(data.get("executed_return", "NaN")), cbv_steps=int(data.get("cbv_steps", 0)),
                releases={str(k): int(v) for k, v in data.get("releases", {}).items()},
                skipped=tuple(Episode(str(s), int(seed)) for s, seed in data.get("skipped", ())),
                meta=dict(data.get("meta", {})))
        except (KeyError, TypeError, AttributeError) as err:
            raise ValueError(f"incomplete evaluation report ({type(err).__name__}: {err})") from None

    def save(self, path: str | Path, records: bool = True) -> None:
        """Write the report as strict JSON, atomically (the folder is created)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_json(path, self.to_dict(records), indent=1, allow_nan=False)

    @classmethod
    def load(cls, path: str | Path) -> EvaluationReport:
        """A report written by :meth:`save` (plain JSON; nothing is unpickled).

        Raises:
            FileNotFoundError: no such file.
            ValueError: the file is not a report of this format.
        """
        path = Path(path)
        try:
            data = json.loads(path.read_bytes().decode("utf-8"))
        except (UnicodeDecodeError, ValueError) as err:
            raise ValueError(f"{path} is not an evaluation report (not JSON: {type(err).__name__})") from None
        try:
            return cls.from_dict(data)
        except ValueError as err:
            raise ValueError(f"{path}: {err}") from None


# --- the statistics -------------------------------------------------------------------------------
def _stratum_draws(episodes: Sequence[Episode], config: BootstrapConfig) -> dict[str, np.ndarray]:
    """Scenario -> ``(B, n_s)`` indices into ``episodes`` of its resamples (its own seeded stream)."""
    draws = {}
    for name in dict.fromkeys(e.scenario for e in episodes):
        members = np.array([i for i, e in enumerate(episodes) if e.scenario == name], dtype=np.int64)
        rng = np.random.default_rng([config.seed, zlib.crc32(name.encode())])
        draws[name] = members[rng.integers(0, members.size, size=(config.resamples, members.size))]
    return draws


def _overall_draws(episodes: Sequence[Episode], config: BootstrapConfig,
                   strata: Mapping[str, np.ndarray]) -> np.ndarray:
    if config.stratified:
        return np.concatenate(list(strata.values()), axis=1) if strata else np.zeros((config.resamples, 0), np.int64)
    rng = np.random.default_rng(config.seed)
    return rng.integers(0, len(episodes), size=(config.resamples, len(episodes)))


def metric_values(key: str, records: Sequence[EpisodeRecord], draws: np.ndarray,
                  options: MetricOptions = PAPER) -> tuple[float, int, np.ndarray]:
    """A metric on ``records`` and on each resample.

    Args:
        key: a key of :data:`rift_env.metrics.METRICS`.
        records: the episodes.
        draws: ``(B, m)`` indices into ``records``, one resample per row.
        options: the conventions.

    Returns:
        ``(value, samples, resampled (B,))``.
    """
    spec = METRICS[key]
    if spec.additive:
        assert spec.totals is not None  # additive: a ratio metric
        return additive_values(key, np.stack([np.asarray(spec.totals(r, options), dtype=np.float64)
                                              for r in records]), draws)
    stat = spec.function(records, options)
    if draws.shape[0] == 0:
        return float(stat.value), stat.n, np.zeros(0)
    resampled = np.array([spec.function([records[i] for i in row], options).value for row in draws])
    return float(stat.value), stat.n, resampled


def additive_values(key: str, totals: np.ndarray, draws: np.ndarray) -> tuple[float, int, np.ndarray]:
    """:func:`metric_values` of a ratio metric from its per-episode totals ``(m, k)``
    (:attr:`rift_env.metrics.MetricSpec.totals`), with the same floats as from the records."""
    spec = METRICS[key]
    assert spec.ratio is not None and spec.count is not None  # a ratio metric
    summed = totals.sum(axis=0)
    value, samples = float(spec.ratio(summed)), int(round(summed[spec.count]))
    if draws.shape[0] == 0:
        return value, samples, np.zeros(0)
    weights = np.stack([np.bincount(row, minlength=totals.shape[0]) for row in draws]).astype(np.float64)
    return value, samples, np.asarray(spec.ratio(weights @ totals), dtype=np.float64)


def _estimate(value: float, samples: int, resampled: np.ndarray, episodes: int,
              config: BootstrapConfig) -> Estimate:
    finite = resampled[np.isfinite(resampled)]
    undefined = int(resampled.size - finite.size)
    if finite.size == 0:
        return Estimate(value, float("nan"), float("nan"), episodes, samples, undefined)
    alpha = (1.0 - config.confidence) / 2.0
    low, high = np.percentile(finite, [100.0 * alpha, 100.0 * (1.0 - alpha)])
    return Estimate(value, float(low), float(high), episodes, samples, undefined)


def _check_records(records: Sequence[EpisodeRecord], episodes: Sequence[Episode]) -> None:
    if len(records) != len(episodes):
        raise ValueError(f"{len(records)} records for {len(episodes)} episodes")
    if len(set(episodes)) != len(episodes):
        raise ValueError("episodes must not repeat")
    if not episodes:
        raise ValueError("no episodes to report on")


def report_of(records: Sequence[EpisodeRecord], episodes: Sequence[Episode], options: MetricOptions = PAPER,
              bootstrap: BootstrapConfig = DEFAULT_BOOTSTRAP, keys: Sequence[str] | None = None,
              **info: Any) -> EvaluationReport:
    """The :class:`EvaluationReport` of recorded episodes (pure: no simulation).

    Args:
        records: one record per episode.
        episodes: the episodes, aligned with ``records``.
        options: the metric conventions.
        bootstrap: the interval settings.
        keys: the metrics (default: all of :data:`rift_env.metrics.METRICS`).
        info: further :class:`EvaluationReport` fields (policy, executed_return, releases, meta, ...).

    Raises:
        ValueError: misaligned or repeated episodes, an unknown key.
    """
    records, episodes = tuple(records), tuple(episodes)
    _check_records(records, episodes)
    keys = tuple(METRICS) if keys is None else tuple(keys)
    unknown = [k for k in keys if k not in METRICS]
    if unknown:
        raise ValueError(f"unknown metric(s) {unknown}; known: {list(METRICS)}")
    strata = _stratum_draws(episodes, bootstrap)
    overall = _overall_draws(episodes, bootstrap, strata)
    metrics = {}
    for key in keys:
        value, n, resampled = metric_values(key, records, overall, options)
        metrics[key] = _estimate(value, n, resampled, len(records), bootstrap)
    per_scenario = {}
    for name, members, draws in _strata_members(episodes, strata):
        sub = [records[i] for i in members]
        per_scenario[name] = MappingProxyType({
            key: _estimate(*metric_values(key, sub, draws, options)[:3], len(sub), bootstrap) for key in keys})
    return EvaluationReport(metrics=MappingProxyType(metrics), per_scenario=MappingProxyType(per_scenario),
                            episodes=episodes, options=options, bootstrap=bootstrap, records=records, **info)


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


def _strata_members(episodes: Sequence[Episode], strata: Mapping[str, np.ndarray]):
    """``(name, members, remapped draws)`` of each scenario: its episodes' indices into ``episodes``
    and its resamples as indices into those members."""
    for name, draws in strata.items():
        members = [i for i, e in enumerate(episodes) if e.scenario == name]
        local = {g: k for k, g in enumerate(members)}
        yield name, members, np.vectorize(local.__getitem__, otypes=[np.int64])(draws) if draws.size else draws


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


def as_planner(policy: Any) -> PlutoPolicy | None:
    """The planner behind ``policy`` when it is one (a PlutoPolicy, or a greedy PlannerAgent), else None."""
    from rift_agents.agent import PlannerAgent

    if isinstance(policy, PlutoPolicy):
        return policy
    if isinstance(policy, PlannerAgent) and policy.deterministic:
        return policy.policy
    return None


@contextmanager
def fixed_parameter_state(policy: torch.nn.Module):
    """Eval mode and ``requires_grad`` off for every parameter, inside ``torch.inference_mode()``;
    the previous modes and flags are restored on exit."""
    modes = {m: m.training for m in policy.modules()}
    flags = {p: p.requires_grad for p in policy.parameters()}
    policy.eval()
    policy.requires_grad_(False)
    try:
        with torch.inference_mode():
            yield policy
    finally:
        for module, mode in modes.items():
            module.training = mode
        for parameter, flag in flags.items():
            parameter.requires_grad_(flag)


def _clone_out_of_inference(data):
    """Transitions made under inference mode, as ordinary tensors (usable with autograd later)."""
    import dataclasses

    from rift_agents.batch import PlannerBatch

    values = {}
    for f in dataclasses.fields(data):
        value = getattr(data, f.name)
        if isinstance(value, torch.Tensor):
            value = value.clone()
        elif isinstance(value, PlannerBatch):
            value = PlannerBatch(**{g.name: getattr(value, g.name).clone() for g in dataclasses.fields(value)})
        values[f.name] = value
    return type(data)(**values)


def _overrides_key(overrides: Mapping[str, Any] | None) -> tuple:
    return tuple(sorted((overrides or {}).items()))


def _run_planner(planner: PlutoPolicy, episodes: Sequence[Episode], env: dict[str, Any], horizon: int,
                 workers: int, pool, keep_transitions: bool,
                 episode_overrides: Mapping[Episode, Mapping[str, Any]] | None = None,
                 backend: BackendConfig | None = None, concurrent_scenarios: int | None = None):
    from rift_agents.rollout import CollectConfig, collect
    from rift_agents.scenarios import scenario_of
    from rift_agents.workers import EpisodeJob

    max_cbvs = env.pop("max_cbvs")
    style = env.pop("reward_style")
    episode_overrides = episode_overrides or {}
    names = tuple(dict.fromkeys(e.scenario for e in episodes))
    cycled = not episode_overrides and all(scenario_of(e.seed, names) == e.scenario for e in episodes)
    # one collection over every episode: plain seeds where seed s runs names[s % n], else jobs that name
    # their scenario and settings (a route's density and time limit), so that all run concurrently
    jobs = [e.seed if cycled else EpisodeJob(e.seed, e.scenario, _overrides_key(episode_overrides.get(e)))
            for e in episodes]
    backend = backend_config(backend, workers)
    own = pool is None and backend.remote
    executor = make_executor(backend) if own else None
    if own:
        assert executor is not None  # made just above
        pool = executor.runner_pool(CollectConfig(max_cbvs=max_cbvs, reward_style=style, env_overrides=env,
                                                  horizon=horizon).runner_config(True))
    by_episode: dict[Episode, EpisodeRecord] = {}
    try:
        with fixed_parameter_state(planner):
            config = CollectConfig(horizon=horizon, max_cbvs=max_cbvs, reward_style=style, env_overrides=env,
                                   scenarios=names, record_teacher=False, concurrent_scenarios=concurrent_scenarios)
            data, stats = collect(planner, 0, jobs, config, whole_episodes=True, workers=workers,
                                  record_metrics=True, pool=pool, batch_per_runner=concurrent_scenarios is None)
            for seed, scenario, record in zip(stats["episode_seeds"], stats["episode_scenarios"],
                                              stats["episode_records"], strict=True):
                by_episode[Episode(scenario, seed)] = record
    finally:
        if own:
            assert pool is not None and executor is not None  # made above
            pool.close()
            executor.close()
    steps = len(data)
    executed = float(data.executed_returns.mean()) if horizon > 0 and steps else float("nan")
    transitions = _clone_out_of_inference(data) if keep_transitions else None
    return by_episode, {}, executed, steps, transitions


_WORKER_ENVS: dict[tuple, Any] = {}


def _callable_episode(policy: Callable, env_kwargs: dict[str, Any], episode: Episode,
                      overrides: Mapping[str, Any] | None = None) -> tuple[EpisodeRecord | None, dict[str, int]]:
    """Run one episode with a per-observation policy (in this process); None when no CBV ran. A policy
    with a ``for_scenario(name)`` method (e.g. :class:`rift_env.benchmark.RuleBasedCBVs`) drives with
    the policy it returns for the episode's scenario."""
    import rift_env

    key = (episode.scenario, id(env_kwargs), _overrides_key(overrides))
    entry = _WORKER_ENVS.get(key)
    if entry is None:
        env = rift_env.parallel_env(scenario=episode.scenario, **{**env_kwargs, **(overrides or {})})
        recorder = MetricsRecorder()
        recorder.attach(env.sim)
        entry = _WORKER_ENVS[key] = (env, recorder, env_kwargs)
    env, recorder, _ = entry
    recorder.clear()
    if callable(getattr(policy, "for_scenario", None)):
        policy = cast(Any, policy).for_scenario(episode.scenario)
    releases: dict[str, int] = {}
    obs, _ = env.reset(seed=episode.seed)
    ran = bool(env.agents)
    while env.agents:
        obs, _, terms, truncs, infos = env.step({agent: policy(obs[agent]) for agent in env.agents})
        for agent in terms:
            if terms[agent] or truncs[agent]:
                reason = infos[agent].get("release_reason", "truncated")
                releases[reason] = releases.get(reason, 0) + 1
    if not ran or not recorder.episodes:
        return None, releases
    return recorder.episodes[-1], releases


def _callable_chunk(policy: Callable, env_kwargs: dict[str, Any], episodes: list[Episode],
                    overrides: Sequence[Mapping[str, Any] | None] | None = None):
    overrides = overrides or [None] * len(episodes)
    with torch.inference_mode():
        out = [_callable_episode(policy, env_kwargs, e, o) for e, o in zip(episodes, overrides, strict=True)]
    for env, _, kwargs in list(_WORKER_ENVS.values()):
        if kwargs is env_kwargs:
            env.close()
    for key in [k for k, v in _WORKER_ENVS.items() if v[2] is env_kwargs]:
        del _WORKER_ENVS[key]
    return out


def _run_callable(policy: Callable, episodes: Sequence[Episode], env: dict[str, Any], workers: int,
                  episode_overrides: Mapping[Episode, Mapping[str, Any]] | None = None,
                  backend: BackendConfig | None = None):
    backend = backend_config(backend, workers)
    chunks = [list(episodes[w::workers]) for w in range(workers)]
    extra = [[(episode_overrides or {}).get(e) for e in chunk] for chunk in chunks]
    with make_executor(backend) as executor:  # local with 1 worker: in this process
        try:
            results = executor.map(_callable_chunk, [policy] * workers, [env] * workers, chunks, extra)
        except Exception as err:
            if not backend.remote or not any(word in f"{type(err).__name__} {err}".lower()
                                             for word in ("pickl", "serializ")):
                raise
            raise ValueError(f"workers > 1 and the Ray backend run the policy in worker processes, so it and the "
                             f"env settings must be picklable ({type(err).__name__}: {err}); use workers=1") from None
    releases: dict[str, int]
    by_episode, releases = {}, {}
    for chunk, out in zip(chunks, results, strict=True):
        for episode, (record, rel) in zip(chunk, out, strict=True):
            for k, v in rel.items():
                releases[k] = releases.get(k, 0) + v
            if record is not None:
                by_episode[episode] = record
    return by_episode, dict(sorted(releases.items())), float("nan"), 0, None


def policy_name(policy: Any) -> str:
    """A readable name of a policy (its class, or its ``__name__``)."""
    planner = as_planner(policy)
    if planner is not None:
        return type(policy).__name__ if planner is not policy else "PlutoPolicy"
    return getattr(policy, "__name__", None) or type(policy).__name__


def evaluate(policy: Any, scenarios: str | Sequence[str] | None = None, seeds: Iterable[int] | None = None, *,
             episodes: Sequence[Episode] | None = None,
             episode_overrides: Mapping[Episode, Mapping[str, Any]] | None = None, workers: int = 1,
             av_policy: Any = None, max_cbvs: int = 2, reward_style: str = "normal",
             env_overrides: Mapping[str, Any] | None = None, pairing: Literal["cross", "cycle"] = "cross",
             horizon: int = 0, options: MetricOptions = PAPER, bootstrap: BootstrapConfig = DEFAULT_BOOTSTRAP,
             pool=None, keep_transitions: bool = False, name: str | None = None,
             meta: Mapping[str, Any] | None = None, backend: BackendConfig | None = None,
             concurrent_scenarios: int | None = DEFAULT_CONCURRENT_SCENARIOS) -> EvaluationReport:
    """Evaluate a CBV policy on seeded episodes; metrics with bootstrap intervals (module docstring).

    Args:
        policy: a planner (PlutoPolicy, greedy PlannerAgent) or a callable observation -> action (one
            with a ``for_scenario(name)`` method drives each episode with the policy it returns for the
            episode's scenario, e.g. :class:`rift_env.benchmark.RuleBasedCBVs`).
        scenarios: a scenario name or several (with ``seeds``; or give ``episodes``).
        seeds: the seeds (e.g. ``range(1_000_000, 1_000_200)``).
        episodes: the episodes themselves, instead of ``scenarios`` and ``seeds`` (e.g. a route set's,
            :func:`evaluate_routes`).
        episode_overrides: further env settings of single episodes (e.g. a route's traffic density and
            time limit), over ``env_overrides``; the planner path runs all episodes in one collection
            (:class:`~rift_agents.workers.EpisodeJob`), each with its own settings.
        workers: env worker processes (1: all in this process); results do not depend on it.
            With ``backend``, its ``workers`` (this must then be 1 or the same).
        av_policy: the AV's policy (None: the rule-based AV), an ``EnvConfig.av_policy`` value.
        max_cbvs: CBVs at a time (2 for evaluation in the paper).
        reward_style: the env's reward style (it changes the CBVs' rewards and the forward-simulation
            returns, not the metrics).
        env_overrides: further :func:`rift_env.parallel_env` settings (not the scenario).
        pairing: how scenarios and seeds make episodes (:func:`episodes_for`).
        horizon: planner path: forward-simulation steps for the executed return (0: none).
        options: metric conventions (default: the paper's).
        bootstrap: interval settings.
        pool: planner path: a runner pool of ``workers`` runners to reuse (a
            :class:`~rift_agents.workers.RunnerPool` or :meth:`rift_agents.backends.Executor.runner_pool`'s).
        keep_transitions: planner path: keep the transitions in ``report.transitions``.
        name: the policy's name in the report (default: from its type).
        meta: free JSON data stored in the report.
        backend: where the env workers run (:class:`~rift_agents.backends.BackendConfig`: the local
            pool, or Ray with ``kind="ray"``); None: the local pool of ``workers``. The report is the same
            on either.
        concurrent_scenarios: planner path: scenarios run at once, their CBVs planned in one call
            (:attr:`rift_agents.rollout.CollectConfig.concurrent_scenarios`); the report depends on it
            to rounding, not on ``workers``. None: one planner call per scenario (the earlier
            evaluations, bit for bit).

    Raises:
        ValueError: bad arguments, or no episode ran a CBV step.
    """
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be an int >= 1, got {workers!r}")
    if backend is not None:
        if not isinstance(backend, BackendConfig):
            raise ValueError(f"backend must be a BackendConfig, got {type(backend).__name__}")
        if workers not in (1, backend.workers):
            raise ValueError(f"workers={workers} and a backend of {backend.workers} workers; give one of them")
        workers = backend.workers
    if isinstance(horizon, bool) or not isinstance(horizon, int) or horizon < 0:
        raise ValueError(f"horizon must be an int >= 0, got {horizon!r}")
    if not isinstance(options, MetricOptions) or not isinstance(bootstrap, BootstrapConfig):
        raise ValueError("options must be a MetricOptions and bootstrap a BootstrapConfig")
    env = dict(env_overrides or {})
    for reserved in ("scenario", "scenario_config"):
        if reserved in env:
            raise ValueError(f"env_overrides must not name {reserved!r}: give the scenarios")
    if av_policy is not None:
        env["av_policy"] = av_policy
    if episodes is not None:
        if scenarios is not None or seeds is not None:
            raise ValueError("give either episodes or scenarios and seeds, not both")
        episodes = tuple(episodes)
        if not episodes or not all(isinstance(e, Episode) for e in episodes):
            raise ValueError("episodes must be a non-empty sequence of Episode objects")
        if len(set(episodes)) != len(episodes):
            raise ValueError("episodes must not repeat")
    elif scenarios is None or seeds is None:
        raise ValueError("give scenarios and seeds, or episodes")
    else:
        episodes = episodes_for(scenarios, seeds, pairing)
    for e, extra in (episode_overrides or {}).items():
        reserved = sorted({"scenario", "scenario_config", "av_policy"} & set(extra))
        if reserved:
            raise ValueError(f"episode_overrides of {e} must not name {reserved}")
    planner = as_planner(policy)
    if planner is not None:
        env.update(max_cbvs=max_cbvs, reward_style=reward_style)
        ran, releases, executed, steps, transitions = _run_planner(planner, episodes, env, horizon, workers, pool,
                                                                   keep_transitions, episode_overrides,
                                                                   backend=backend,
                                                                   concurrent_scenarios=concurrent_scenarios)
    elif callable(policy):
        if horizon:
            raise ValueError("horizon > 0 needs a planner policy (a callable has no candidates to forward-simulate)")
        ran, releases, executed, steps, transitions = _run_callable(
            policy, episodes, {"max_cbvs": max_cbvs, "reward_style": reward_style, **env}, workers, episode_overrides,
            backend=backend)
    else:
        raise ValueError(f"policy must be a PlutoPolicy, a PlannerAgent or a callable, got {type(policy).__name__}")
    done = tuple(e for e in episodes if e in ran)
    if not done:
        raise ValueError(f"none of the {len(episodes)} episodes ran a CBV step")
    return report_of([ran[e] for e in done], done, options, bootstrap, policy=name or policy_name(policy),
                     executed_return=executed, cbv_steps=steps, releases=releases,
                     skipped=tuple(e for e in episodes if e not in ran), meta=dict(meta or {}),
                     transitions=transitions)


def route_episodes(routes) -> tuple[tuple[Episode, ...], dict[Episode, dict[str, Any]]]:
    """The episodes of a route set (:class:`rift_env.benchmark.RouteSet` or a sequence of
    :class:`~rift_env.benchmark.BenchmarkRoute`) and each one's env overrides (density, time limit)."""
    episodes = tuple(Episode(r.scenario, r.seed) for r in routes)
    return episodes, {Episode(r.scenario, r.seed): r.env_overrides() for r in routes}


def route_mismatches(report: EvaluationReport, routes, tolerance: float = 1e-6) -> list[str]:
    """The ids of the routes whose episode in ``report`` did not drive the route: the AV's recorded
    route length differs from the route's (a reset rebuilt from a derived seed gives another route)."""
    from rift_env.scenario import build_scenario, default_config

    by_episode = dict(zip(report.episodes, report.records, strict=True))
    bad = []
    for r in routes:
        record = by_episode.get(Episode(r.scenario, r.seed))
        if record is None:
            continue
        expected = r.length(build_scenario(r.scenario, default_config(r.scenario)).graph)
        if not abs(record.av_route_length - expected) <= tolerance * max(expected, 1.0):
            bad.append(r.route_id)
    return bad


def evaluate_routes(policy: Any, routes, *, av_policy: Any = None, env_overrides: Mapping[str, Any] | None = None,
                    meta: Mapping[str, Any] | None = None, **kwargs: Any) -> EvaluationReport:
    """:func:`evaluate` on the routes of a benchmark route set (e.g. :data:`rift_env.benchmark.ROUTES_V1`):
    each route is the episode ``(scenario, seed)`` with its traffic density and time limit.

    Args:
        policy: the CBV policy (as for :func:`evaluate`).
        routes: a :class:`rift_env.benchmark.RouteSet` or a sequence of its routes.
        av_policy: the AV under test (None or :class:`rift_env.avs.RuleBasedAV`: the rule-based reference AV).
        env_overrides: settings of every episode (e.g. ``{"end_on_av_collision": False}``).
        meta: free JSON data; the report's meta also holds ``route_set`` (name, digest when ``routes`` is
            a set, route ids) and ``route_mismatches`` (:func:`route_mismatches`, empty when every
            episode drove its route).
        kwargs: further :func:`evaluate` arguments (workers, bootstrap, name, ...).
    """
    episodes, overrides = route_episodes(routes)
    info: dict[str, Any] = {"route_ids": [r.route_id for r in routes]}
    if hasattr(routes, "digest"):
        info.update(name=routes.name, sha256=routes.digest())
    report = evaluate(policy, episodes=episodes, episode_overrides=overrides, av_policy=av_policy,
                      env_overrides=env_overrides, meta={**dict(meta or {}), "route_set": info}, **kwargs)
    bad = route_mismatches(report, routes)
    return dataclasses.replace(report, meta={**dict(report.meta), "route_mismatches": bad})


def evaluation_seeds(count: int, offset: int = EVAL_SEED_OFFSET) -> list[int]:
    """``count`` held-out seeds from ``offset`` (1,000,000) on."""
    if count < 0:
        raise ValueError(f"count must be >= 0, got {count}")
    return list(range(offset, offset + count))
