"""Evaluation episodes, their bootstrap confidence intervals and the :class:`EvaluationReport`.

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
the per-episode records where asked (needed for
:func:`~rift_agents.evaluation.paired.paired_difference` after loading).
"""

from __future__ import annotations

import json
import math
import zlib
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any, Literal

import numpy as np

from rift_env.io import atomic_write_json
from rift_env.metrics import METRICS, PAPER, EpisodeRecord, MetricOptions
from rift_env.metrics.recorder import episode_record_from_dict, episode_record_to_dict

REPORT_FORMAT = "rift-evaluation-report/1"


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


def _strata_members(episodes: Sequence[Episode], strata: Mapping[str, np.ndarray]):
    """``(name, members, remapped draws)`` of each scenario: its episodes' indices into ``episodes``
    and its resamples as indices into those members."""
    for name, draws in strata.items():
        members = [i for i, e in enumerate(episodes) if e.scenario == name]
        local = {g: k for k, g in enumerate(members)}
        yield name, members, np.vectorize(local.__getitem__, otypes=[np.int64])(draws) if draws.size else draws
