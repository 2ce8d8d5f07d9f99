"""Fine-tuning methods compared from their small result files (the protocol of docs/results.md).

Every finished run of ``examples/compare_methods.py --record-dir DIR`` leaves ``DIR/<method>/seed<k>.json``
(the run's ``results.json``: its rounds, the evaluation after fine-tuning with its
:class:`~rift_agents.evaluation.paired.EpisodeTotals`, and its paired comparison with the pre-trained planner)
and the pre-trained planner's evaluation ``DIR/pluto/eval_<style>.json``. From those files alone:

* :func:`load_record_dir` reads them (:class:`RunRecord`, :class:`Baseline`);
* :func:`pooled_totals` averages the episode totals of a method's runs episode by episode, so each
  scenario carries all training seeds of the method: the ratio metrics over the seeds and their paired
  differences (to the pre-trained planner or to another method) then have a bootstrap interval over
  scenarios, the resampling unit of the evaluation (:func:`method_difference`);
* the distribution statistics (S-SW, S-WD, A-SW), which need the records, come from each run's own
  paired comparison with the pre-trained planner (:func:`seed_differences`): their mean over the
  seeds and how many runs' intervals exclude 0.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np

from rift_agents.evaluation.paired import EpisodeTotals, PairedDifference, totals_difference
from rift_agents.evaluation.reports import DEFAULT_BOOTSTRAP, BootstrapConfig, Estimate, EvaluationReport


@dataclass(frozen=True)
class Baseline:
    """The pre-trained planner's evaluation of one reward style."""

    report: EvaluationReport
    totals: EpisodeTotals


@dataclass(frozen=True)
class RunRecord:
    """One finished fine-tuning run, read from its results file.

    Attributes:
        method, seed: the method and training seed.
        report: the evaluation after fine-tuning (no records).
        totals: its episode totals.
        comparison: ``results["comparison"]``, the paired comparison after - before (JSON values).
        results: the whole results file.
    """

    method: str
    seed: int
    report: EvaluationReport
    totals: EpisodeTotals
    comparison: Mapping[str, Any]
    results: Mapping[str, Any]


def _evaluation(entry: Mapping[str, Any], source: Path) -> tuple[EvaluationReport, EpisodeTotals]:
    if "report" not in entry or "episode_totals" not in entry:
        raise ValueError(f"{source}: the evaluation has no report or no episode totals (a run recorded before "
                         "they were kept cannot be compared from its file)")
    return EvaluationReport.from_dict(entry["report"]), EpisodeTotals.from_dict(entry["episode_totals"])


def load_record_dir(path: str | Path) -> tuple[dict[str, Baseline], dict[str, list[RunRecord]]]:
    """The pre-trained evaluations (by style) and the finished runs (by method, in seed order) of a
    record folder.

    Raises:
        FileNotFoundError: no such folder.
        ValueError: a file without a report or episode totals.
    """
    root = Path(path)
    if not root.is_dir():
        raise FileNotFoundError(f"no record folder {root}")
    baselines = {}
    for file in sorted((root / "pluto").glob("eval_*.json")):
        report, totals = _evaluation(json.loads(file.read_text()), file)
        baselines[file.stem.removeprefix("eval_")] = Baseline(report, totals)
    runs: dict[str, list[RunRecord]] = {}
    for folder in sorted(p for p in root.iterdir() if p.is_dir() and p.name != "pluto"):
        for file in sorted(folder.glob("seed*.json"), key=lambda f: int(f.stem.removeprefix("seed"))):
            results = json.loads(file.read_text())
            report, totals = _evaluation(results["after"], file)
            runs.setdefault(folder.name, []).append(RunRecord(folder.name, int(file.stem.removeprefix("seed")), report,
                                                              totals, results.get("comparison", {}), results))
    return baselines, runs


def pooled_totals(totals: Sequence[EpisodeTotals]) -> EpisodeTotals:
    """The episode totals of several runs on the same episodes, averaged episode by episode (in sorted
    episode order): each episode then stands for that scenario under the mean run. A ratio of totals
    (CPK: collisions over kilometres) is the ratio of the runs' sums; a plain total (RP, the distance
    driven) is the mean run's, so one run and three compare on the same scale. The sample counts of the
    estimates are then per run (rounded).

    Raises:
        ValueError: no totals, or runs on different episodes or under different options.
    """
    if not totals:
        raise ValueError("no runs to pool")
    episodes = tuple(sorted(totals[0].episodes))
    for t in totals[1:]:
        if set(t.episodes) != set(episodes):
            raise ValueError("the runs cover different episodes; pool only runs of one protocol")
        if t.options != totals[0].options:
            raise ValueError("the runs use different metric options")
    keys = [k for k in totals[0].totals if all(k in t.totals for t in totals)]
    averaged = {}
    for key in keys:
        parts = []
        for t in totals:
            order = {e: i for i, e in enumerate(t.episodes)}
            parts.append(t.totals[key][[order[e] for e in episodes]])
        averaged[key] = np.mean(parts, axis=0)
    return EpisodeTotals(episodes, MappingProxyType(averaged), totals[0].options)


def method_estimates(runs: Sequence[RunRecord], bootstrap: BootstrapConfig = DEFAULT_BOOTSTRAP) -> dict[str, Estimate]:
    """A method's ratio metrics over all its runs (:func:`pooled_totals`), with 95 % intervals over scenarios."""
    return pooled_totals([r.totals for r in runs]).estimates(bootstrap)[0]


def method_difference(a: Sequence[EpisodeTotals], b: Sequence[EpisodeTotals], keys: Sequence[str] | None = None,
                      bootstrap: BootstrapConfig = DEFAULT_BOOTSTRAP) -> PairedDifference:
    """The paired difference ``a - b`` of the ratio metrics of two sets of runs on the same episodes
    (each pooled over its runs), with a bootstrap over scenarios."""
    return totals_difference(pooled_totals(list(a)), pooled_totals(list(b)), keys, bootstrap)


@dataclass(frozen=True)
class SeedDifferences:
    """A metric's paired difference to the pre-trained planner in each run of a method."""

    means: tuple[float, ...]
    significant: tuple[bool, ...]

    @property
    def mean(self) -> float:
        """The mean difference over the runs (NaN without a run)."""
        return float(np.mean(self.means)) if self.means else float("nan")

    def summary(self) -> str:
        """``mean (k/n)``: the mean difference over the runs, and in how many of them it was significant."""
        return f"{self.mean:.3g} ({sum(self.significant)}/{len(self.means)})"


def seed_differences(runs: Sequence[RunRecord], key: str) -> SeedDifferences:
    """The difference after - before of ``key`` in each run's own paired comparison (the distribution
    statistics, which the episode totals do not carry)."""
    means, significant = [], []
    for run in runs:
        diff = run.comparison.get("difference", {}).get(key)
        if diff is None:
            continue
        estimate = Estimate.from_dict(diff)
        means.append(estimate.mean)
        significant.append(estimate.excludes_zero)
    return SeedDifferences(tuple(means), tuple(significant))
