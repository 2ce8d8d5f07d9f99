"""docs/results.md from a record folder: the method tables with intervals, and a verdict per claim of the paper.

The record folder (:mod:`rift_agents.evaluation.method_comparison`) holds the pre-trained planner's evaluation and
one small results file per fine-tuning run. From those files alone this module builds

* the tables of the methods, the RIFT ablations and the adversarial baselines: each metric's mean and
  95 % interval, and each method's difference to the pre-trained planner on the same scenarios;
* the clip and dual-clip fractions of every round;
* a verdict on each claim of :data:`CLAIMS`: *reproduced*, *not reproduced*, *inconclusive*, or
  *pending* while a run it needs is missing.

How a difference ``a - b`` gets its interval (:func:`difference`):

* a ratio metric (CPK, RP, ORR, ...): the runs of each method are pooled episode by episode
  (:func:`~rift_agents.evaluation.method_comparison.pooled_totals`, the mean over runs) and the paired difference
  is bootstrapped over scenarios, the resampling unit of the evaluation;
* a distribution statistic (S-SW, S-WD, A-SW), which the result files carry only as each run's value:
  Welch's t interval over the training seeds (a one-sample interval against a single run, none between
  two single runs; with three seeds a side this interval is wide). A single run against the
  pre-trained planner has its own paired comparison, bootstrapped over scenarios while the run had
  the records (``results["comparison"]``): that interval is used.

The verdict rules (:func:`verdict`), on the predictions of a claim, each a difference whose interval lies in
the claimed direction (*as claimed*), in the other (*opposite*), or covers 0:

* rule ``all``: reproduced when every prediction is as claimed, not reproduced when any is opposite;
* rule ``majority``: reproduced when more than half are as claimed and none is opposite, not reproduced
  when at least as many are opposite as are as claimed (and one is);
* otherwise inconclusive.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
from scipy import stats

from rift_agents.evaluation.method_comparison import (
    Baseline,
    RunRecord,
    load_record_dir,
    method_difference,
    pooled_totals,
)
from rift_agents.evaluation.paired import EpisodeTotals, totals_difference
from rift_agents.evaluation.reports import DEFAULT_BOOTSTRAP, BootstrapConfig, Estimate
from rift_agents.methods import ABLATIONS, ADVERSARIAL, BASELINES, VARIANTS
from rift_env.io import atomic_write_text
from rift_env.metrics import METRICS

PRETRAINED = "pluto"
"""The name of the pre-trained planner in the tables and claims."""
LABELS: Mapping[str, str] = {
    "pluto": "Pluto (pre-trained)", "ppo": "PPO-Pluto", "reinforce": "REINFORCE-Pluto", "grpo": "GRPO-Pluto",
    "sft": "SFT-Pluto", "rs": "RS-Pluto", "rtr": "RTR-Pluto", "rift": "RIFT-Pluto", "sb3-ppo": "PPO (SB3, pure RL)",
    "rift-old-weighting": "RIFT, old-policy weighting", "rift-all-heads": "RIFT, all heads trainable",
    "rift-kl": "RIFT, with KL (beta 0.2)", "rift-ppo-clip": "RIFT, PPO clip only (no dual clip)",
    "rift-aggressive": "RIFT, aggressive style", "ppo-adv": "PPO (adversarial reward)", "fppo-rs": "FPPO-RS",
    "frea": "FREA", "grpo-old-weighting": "GRPO, old-policy weighting"}
TABLE_KEYS = ("S-SW", "S-WD", "A-SW", "CPK", "RP", "2D-TTC", "ACT", "ORR", "HA")
"""The columns of the method tables: the paper's closed-loop metrics, then HA."""
CORE_KEYS = ("S-SW", "S-WD", "A-SW", "CPK", "RP", "2D-TTC", "ACT", "ORR")
"""The paper's realism and controllability metrics (its Table 1)."""
KINEMATIC_KEYS = ("S-SW", "S-WD", "A-SW")
SECTIONS = (("Table 1: fine-tuning methods", (PRETRAINED, *BASELINES, "sb3-ppo")),
            ("RIFT ablations and variants", ("rift", *(m for m in ABLATIONS + VARIANTS if m != "rift"))),
            ("Adversarial CBV baselines", ADVERSARIAL))
Expectation = Literal["better", "worse", "higher", "lower"]
Outcome = Literal["as claimed", "opposite", "not significant"]
Verdict = Literal["reproduced", "not reproduced", "inconclusive", "pending"]


@dataclass(frozen=True)
class Prediction:
    """One difference a claim predicts: ``metric(a) - metric(b)`` is ``expect`` (better or worse by the
    metric's direction, or plainly higher or lower)."""

    a: str
    b: str
    metric: str
    expect: Expectation
    av: str | None = None
    """Table 2 only: the difference is of this AV's ΔDS (``metric`` "DS") instead of the reference AV's metric"""

    def __post_init__(self) -> None:
        if self.metric not in METRICS:
            raise ValueError(f"unknown metric {self.metric!r}")
        if self.expect in ("better", "worse") and METRICS[self.metric].better is None:
            raise ValueError(f"{self.metric} has no better direction: expect 'higher' or 'lower'")

    @property
    def label(self) -> str:
        """What is compared, as the evidence names it: the metric, or ``ΔDS of <AV>`` for an AV's ΔDS."""
        return self.metric if self.av is None else f"ΔDS of {self.av.rpartition(':')[2]}"


@dataclass(frozen=True)
class Claim:
    """A claim of the paper, as the differences that would support it."""

    key: str
    statement: str
    predictions: tuple[Prediction, ...]
    rule: Literal["all", "majority"] = "all"


def _each(a: str, bs: Sequence[str], keys: Sequence[str], expect: Expectation) -> tuple[Prediction, ...]:
    return tuple(Prediction(a, b, k, expect) for b in bs for k in keys)


CLAIMS: tuple[Claim, ...] = (
    Claim("rift-improves", "RIFT fine-tuning improves the pre-trained planner's realism and controllability",
          _each("rift", [PRETRAINED], CORE_KEYS, "better"), "majority"),
    Claim("rift-best", "RIFT is the best fine-tuning method on realism and controllability (paper Table 1)",
          _each("rift", [m for m in BASELINES if m != "rift"], CORE_KEYS, "better"), "majority"),
    Claim("aggressive-style", "The aggressive reward style raises route progress, and with it collisions and "
                              "off-road driving", (Prediction("rift-aggressive", "rift", "RP", "higher"),
                                                   Prediction("rift-aggressive", "rift", "CPK", "higher"),
                                                   Prediction("rift-aggressive", "rift", "ORR", "higher"))),
    Claim("frozen-generator", "Freezing the generator keeps realism: fine-tuning all heads degrades the "
                              "kinematic metrics", _each("rift", ["rift-all-heads"], KINEMATIC_KEYS, "better"),
          "majority"),
    Claim("equal-weighting", "Equal weighting beats old-policy weighting",
          _each("rift", ["rift-old-weighting"], CORE_KEYS, "better"), "majority"),
    Claim("no-kl", "Without the KL term controllability improves (fewer collisions, more progress)",
          _each("rift", ["rift-kl"], ("CPK", "RP"), "better"), "majority"),
    Claim("dual-clip", "PPO clipping alone makes the CBVs more conservative: less route progress than with "
                       "the dual clip", (Prediction("rift-ppo-clip", "rift", "RP", "lower"),)),
)
"""The claims of the paper that the comparison can test, in its own terms (docs/results.md)."""


# --- the records --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Records:
    """A record folder's evaluations: the pre-trained planner (by style) and the runs (by method)."""

    baselines: Mapping[str, Baseline]
    runs: Mapping[str, Sequence[RunRecord]]

    @classmethod
    def load(cls, path: str | Path) -> Records:
        """The records of a record folder (:func:`~rift_agents.evaluation.method_comparison.load_record_dir`)."""
        return cls(*load_record_dir(path))

    def count(self, method: str) -> int:
        """How many evaluations the method has (the pre-trained planner: 1 where recorded)."""
        if method == PRETRAINED:
            return int("normal" in self.baselines)
        return len(self.runs.get(method, ()))

    def totals(self, method: str) -> list[EpisodeTotals]:
        """The episode totals of each evaluation of the method."""
        if method == PRETRAINED:
            return [self.baselines["normal"].totals] if "normal" in self.baselines else []
        return [r.totals for r in self.runs.get(method, ())]

    def values(self, method: str, key: str) -> list[float]:
        """The metric's value in each evaluation of the method."""
        if method == PRETRAINED:
            return [self.baselines["normal"].report.metrics[key].mean] if "normal" in self.baselines else []
        return [r.report.metrics[key].mean for r in self.runs.get(method, ())]

    def episodes(self) -> int:
        """How many held-out scenarios the evaluations ran (0 without the pre-trained planner's)."""
        return len(self.baselines["normal"].totals.episodes) if "normal" in self.baselines else 0


def _t_interval(a: Sequence[float], b: Sequence[float], confidence: float) -> tuple[float, float]:
    """Welch's interval of mean(a) - mean(b) over runs (one-sample against a single value; NaN without
    a spread to estimate)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    if len(a) >= 2 and len(b) >= 2:
        ci = stats.ttest_ind(a, b, equal_var=False).confidence_interval(confidence)
    elif len(a) >= 2:
        ci = stats.ttest_1samp(a - b[0], 0.0).confidence_interval(confidence)
    elif len(b) >= 2:
        ci = stats.ttest_1samp(a[0] - b, 0.0).confidence_interval(confidence)
    else:
        return math.nan, math.nan
    return float(ci.low), float(ci.high)


def estimate(records: Records, method: str, key: str, bootstrap: BootstrapConfig = DEFAULT_BOOTSTRAP) -> Estimate | None:
    """A method's metric over its runs with a 95 % interval (None without a run): a ratio metric pooled
    over the runs with the bootstrap over scenarios; a distribution statistic as the mean over the runs,
    with the t interval over them (a single run: its own bootstrap interval)."""
    n = records.count(method)
    if n == 0:
        return None
    if METRICS[key].additive:
        return pooled_totals(records.totals(method)).estimates(bootstrap)[0][key]
    if n == 1:
        return (records.baselines["normal"].report.metrics[key] if method == PRETRAINED
                else records.runs[method][0].report.metrics[key])
    values = records.values(method, key)
    ci = stats.ttest_1samp(values, 0.0).confidence_interval(bootstrap.confidence)
    return Estimate(float(np.mean(values)), float(ci.low), float(ci.high), records.episodes(), n)


def difference(records: Records, a: str, b: str, key: str,
               bootstrap: BootstrapConfig = DEFAULT_BOOTSTRAP) -> Estimate | None:
    """``key(a) - key(b)`` with its 95 % interval (module docstring); None while either has no run."""
    if records.count(a) == 0 or records.count(b) == 0:
        return None
    if METRICS[key].additive:
        return method_difference(records.totals(a), records.totals(b), [key], bootstrap).metrics[key]
    for x, y, sign in ((a, b, 1.0), (b, a, -1.0)):  # one run against the pre-trained planner: its own
        if y == PRETRAINED and records.count(x) == 1:  # paired comparison (bootstrap over scenarios)
            own = records.runs[x][0].comparison.get("difference", {}).get(key)
            if own is not None:
                e = Estimate.from_dict(own)
                return e if sign > 0 else Estimate(-e.mean, -e.ci_high, -e.ci_low, e.episodes, e.samples, e.undefined)
    va, vb = records.values(a, key), records.values(b, key)
    low, high = _t_interval(va, vb, bootstrap.confidence)
    return Estimate(float(np.mean(va) - np.mean(vb)), low, high, records.episodes(), len(va) + len(vb))


# --- claims -------------------------------------------------------------------------------------------
def outcome(prediction: Prediction, diff: Estimate) -> Outcome:
    """Where the interval of the difference lies relative to the prediction."""
    if not diff.excludes_zero:
        return "not significant"
    higher = diff.ci_low > 0.0
    if prediction.expect in ("higher", "lower"):
        wanted = prediction.expect == "higher"
    else:
        wanted = (METRICS[prediction.metric].better == "higher") == (prediction.expect == "better")
    return "as claimed" if higher == wanted else "opposite"


def verdict(claim: Claim, outcomes: Sequence[Outcome | None]) -> Verdict:
    """The verdict of the module docstring's rules; pending while a prediction has no difference (None)."""
    if len(outcomes) != len(claim.predictions):
        raise ValueError(f"{len(outcomes)} outcomes for {len(claim.predictions)} predictions")
    if any(o is None for o in outcomes):
        return "pending"
    supported, against = outcomes.count("as claimed"), outcomes.count("opposite")
    if claim.rule == "all":
        if supported == len(outcomes):
            return "reproduced"
        return "not reproduced" if against else "inconclusive"
    if supported > len(outcomes) / 2 and against == 0:
        return "reproduced"
    return "not reproduced" if against and against >= supported else "inconclusive"


@dataclass(frozen=True)
class ClaimResult:
    """A claim's differences (None: a run is missing), where each lies, and the verdict."""

    claim: Claim
    differences: tuple[Estimate | None, ...]
    outcomes: tuple[Outcome | None, ...]
    verdict: Verdict
    missing: tuple[str, ...] = ()
    """what the claim needs that is not recorded yet (methods without a run, or AV cells)"""
    waiting_for: str = "runs of"
    """how the report names ``missing``"""


def judge(records: Records, claims: Sequence[Claim] = CLAIMS,
          bootstrap: BootstrapConfig = DEFAULT_BOOTSTRAP) -> list[ClaimResult]:
    """Every claim's differences, their outcomes and the verdict."""
    results = []
    for claim in claims:
        diffs = tuple(difference(records, t.a, t.b, t.metric, bootstrap) for t in claim.predictions)
        outs = tuple(None if d is None else outcome(t, d) for t, d in zip(claim.predictions, diffs, strict=True))
        missing = tuple(sorted({m for t in claim.predictions for m in (t.a, t.b) if records.count(m) == 0}))
        results.append(ClaimResult(claim, diffs, outs, verdict(claim, outs), missing))
    return results


# --- markdown -----------------------------------------------------------------------------------------
def _digits(key: str) -> int:
    return {"RP": 0, "S-SW": 3, "A-SW": 3}.get(key, 2)


def _number(x: float, digits: int) -> str:
    return "–" if not math.isfinite(x) else f"{x:.{digits}f}"


def cell(e: Estimate | None, key: str, mark: bool = False) -> str:
    """``mean [low, high]`` (``*`` after a difference whose interval excludes 0 when ``mark``)."""
    if e is None:
        return "–"
    d = _digits(key)
    interval = "" if not math.isfinite(e.ci_low) else f" [{_number(e.ci_low, d)}, {_number(e.ci_high, d)}]"
    return f"{_number(e.mean, d)}{interval}{' *' if mark and e.excludes_zero else ''}"


def _paired_return(records: Records, method: str) -> str:
    if method == PRETRAINED:  # its own choices: the paired return is its executed return
        report = records.baselines["normal"].report
        return f"{report.executed_return:.3f}" if math.isfinite(report.executed_return) else "–"
    values = [r.results.get("after", {}).get("paired_return", {}).get("after") for r in records.runs.get(method, ())]
    values = [float(v) for v in values if v is not None and math.isfinite(float(v))]
    return f"{np.mean(values):.3f}" if values else "–"


def method_table(records: Records, methods: Sequence[str], bootstrap: BootstrapConfig = DEFAULT_BOOTSTRAP,
                 reference: str = PRETRAINED) -> list[str]:
    """Two markdown tables: each method's metrics, and its difference to ``reference``."""
    present = [m for m in methods if records.count(m)]
    if not present:
        return ["No run of these methods is recorded yet."]
    head = " | ".join(TABLE_KEYS)
    rows = [f"| CBV method | runs | paired return | {head} |", "|---|---|---|" + "---|" * len(TABLE_KEYS)]
    for m in present:
        cells = " | ".join(cell(estimate(records, m, k, bootstrap), k) for k in TABLE_KEYS)
        rows.append(f"| {LABELS.get(m, m)} | {records.count(m)} | {_paired_return(records, m)} | {cells} |")
    rows += ["", f"Difference to {LABELS.get(reference, reference)} on the same scenarios (`*`: the interval "
                 "excludes 0):", "", f"| CBV method | runs | {head} |", "|---|---|" + "---|" * len(TABLE_KEYS)]
    for m in present:
        if m == reference:
            continue
        cells = " | ".join(cell(difference(records, m, reference, k, bootstrap), k, mark=True) for k in TABLE_KEYS)
        rows.append(f"| {LABELS.get(m, m)} | {records.count(m)} | {cells} |")
    return rows


def rounds_table(records: Records, methods: Sequence[str]) -> list[str]:
    """Per method, the clip and dual-clip fractions of each round (mean over the runs) and the largest
    probability ratio seen."""
    rows = ["| CBV method | runs | clip fraction by round | dual-clip fraction by round | largest ratio |",
            "|---|---|---|---|---|"]
    for m in methods:
        runs = records.runs.get(m, ())
        if not runs:
            continue
        rounds = [r.results.get("rounds", []) for r in runs]
        clip, dual = (_per_round(rounds, field) for field in ("clip_fraction", "dual_clip_fraction"))
        ratio = max((x.get("ratio_max", math.nan) for rs in rounds for x in rs), default=math.nan)
        rows.append(f"| {LABELS.get(m, m)} | {len(runs)} | {clip} | {dual} | {ratio:.3g} |")
    return rows


def _per_round(rounds: Sequence[Sequence[Mapping]], field: str) -> str:
    """``field`` of each round, the mean over the runs, as a comma-separated list."""
    depth = min((len(x) for x in rounds), default=0)
    return ", ".join(f"{np.mean([x[i].get(field, math.nan) for x in rounds]):.3g}" for i in range(depth)) or "–"


def claims_table(results: Sequence[ClaimResult]) -> list[str]:
    """The verdicts as a markdown table, with the counts of the outcomes and the differences."""
    rows = ["| claim | verdict | predictions as claimed / opposite / not significant | evidence |", "|---|---|---|---|"]
    for r in results:
        counts = "–" if r.verdict == "pending" else \
            f"{r.outcomes.count('as claimed')} / {r.outcomes.count('opposite')} / {r.outcomes.count('not significant')}"
        if r.verdict == "pending":
            evidence = f"waiting for {r.waiting_for} " + ", ".join(r.missing)
        else:
            evidence = "; ".join(f"{t.label} {t.a} - {t.b}: {cell(d, t.metric)}"
                                 for t, d in zip(r.claim.predictions, r.differences, strict=True)
                                 if len(r.claim.predictions) <= 8 or (d is not None and d.excludes_zero))
            if all(d is not None and d.mean == d.ci_low == d.ci_high == 0.0 for d in r.differences):
                evidence += " (exactly zero: the two runs gave the same value on every scenario)"
        rows.append(f"| {r.claim.statement} | **{r.verdict}** | {counts} | {evidence or '–'} |")
    return rows


def results_markdown(records: Records, bootstrap: BootstrapConfig = DEFAULT_BOOTSTRAP,
                     claims: Sequence[Claim] = CLAIMS, source: str = "docs/data/protocol",
                     av_records: Mapping[str, Mapping[str, Sequence[AVRun]]] | None = None,
                     av_source: str = "docs/data/av_testing",
                     results: Sequence[ClaimResult] | None = None) -> str:
    """The whole report (docs/results.md) from the records (and Table 2 from ``av_records``,
    :func:`load_av_records`); ``results``: the verdicts of :func:`judge_all` when already computed."""
    methods = list(dict.fromkeys(m for _, ms in SECTIONS for m in ms if m != PRETRAINED))
    recorded = {m: len(records.runs.get(m, ())) for m in methods}
    expected = 3 * len([m for m in methods if m != "sb3-ppo"]) + recorded["sb3-ppo"]
    config: Mapping[str, Any] = next((r.results["config"] for rs in records.runs.values() for r in rs if r.results.get("config")), {})
    commits = sorted({str((r.results.get("recorded_with") or {}).get("commit", "not recorded"))[:7]
                      for rs in records.runs.values() for r in rs})
    av_records = {} if av_records is None else av_records
    if results is None:
        results = judge_all(records, av_records, claims, bootstrap)
    lines = [
        "# Results: the fine-tuning methods compared",
        "",
        f"Generated by `python examples/write_results.py --record-dir {source}` from the small result files "
        f"in `{source}/` (the protocol and how to add runs: its README). Do not edit by hand.",
        "",
        f"* Evaluation: the same {records.episodes()} held-out scenarios for every method, over every registered "
        "scenario; rule-based AV; the paper's metric conventions ([metrics.md](metrics.md)); 95 % intervals "
        f"({bootstrap.resamples} bootstrap resamples over scenarios, stratified by scenario).",
        ("* Training: " + (f"{config['rounds']} rounds of {config['steps_per_round']} CBV steps per run from the "
                           f"bundled planner `pluto_{config.get('pretrained', '?')}.pt`" if config else "no run yet")
         + "; training seeds 0, 1, 2 for every method."),
        f"* Runs recorded: {sum(recorded.values())} of {expected} "
        f"({', '.join(f'{m} {n}' for m, n in recorded.items() if n) or 'none yet'}); code "
        f"{', '.join(commits) if commits else '–'}.",
        "",
        "A method's ratio metrics (CPK, RP, ORR, HA, 2D-TTC, ACT) pool its runs episode by episode (the mean "
        "run) and their intervals and differences come from the bootstrap over scenarios; the kinematic "
        "statistics (S-SW, S-WD, A-SW) are the mean over the runs with a t interval over the runs (a single "
        "run: its own bootstrap interval). The paired return (the scoring head's choice on the pre-trained "
        "planner's evaluation states, scored by the normal-style reward; aggressive for that ablation) is a "
        "diagnostic, not a result.",
        "",
        "## Verdicts on the paper's claims",
        "",
        "Each claim is a set of differences; a difference counts *as claimed* when its 95 % interval lies on "
        "the claimed side of 0. Rules: a claim of one or a few differences (all must hold) is reproduced when "
        "all are as claimed and not reproduced when one is opposite; a claim over many metrics or baselines "
        "is reproduced when more than half are as claimed and none is opposite, and not reproduced when at "
        "least as many are opposite as as claimed. Anything else is inconclusive; pending: a run it needs is "
        "not recorded yet.",
        "",
        *claims_table(results),
        "",
    ]
    for title, ms in SECTIONS:
        reference = "rift" if ms[0] == "rift" else PRETRAINED
        lines += [f"## {title}", "", *method_table(records, ms, bootstrap, reference), ""]
    lines += ["## Table 2: the AVs under each CBV method", "",
              "Each AV drives the frozen route benchmark `ROUTES_V1` (every registered scenario) under the CBVs "
              f"of each method, recorded by `python examples/evaluate_av.py --record-dir {av_source} "
              "--cbv-checkpoint <a run's checkpoint>` ([av_testing.md](av_testing.md)); ΔDS = DS(AV) - DS(reference "
              "AV) paired by route, 95 % intervals over routes.", "", *av_table(av_records, bootstrap), ""]
    lines += ["## Clip and dual-clip fractions", "",
              "Share of the update's samples at the PPO clip and at the dual clip (negative advantage, ratio above "
              "c = 3), mean over the runs, and the largest probability ratio of any round.", "",
              *rounds_table(records, methods), ""]
    return "\n".join(lines)


# --- Table 2: the AVs under each CBV method --------------------------------------------------------
REFERENCE_AV = "rift_env.avs:RuleBasedAV"
"""The privileged rule-based AV every AV is compared with (ΔDS)."""
AV_RECORD_FORMAT = "rift-av-record/1"


@dataclass(frozen=True)
class AVRun:
    """One run of ``examples/evaluate_av.py --record-dir``: an AV and the reference AV over the same
    routes, under one CBV method (a training seed of it)."""

    cbv: str
    seed: int | None
    av: str
    av_totals: EpisodeTotals
    reference_totals: EpisodeTotals


def _cbv_method(folder: str) -> tuple[str, int | None]:
    """The CBV method and training seed of a record folder's name ("rift-seed0", "pretrained", "rule")."""
    head, _, seed = folder.rpartition("-seed")
    if head and seed.isdigit():
        return head, int(seed)
    return (PRETRAINED if folder == "pretrained" else folder), None


def load_av_records(path: str | Path) -> dict[str, dict[str, list[AVRun]]]:
    """CBV method -> AV -> runs (one per training seed) of an AV record folder (empty if none).

    Raises:
        ValueError: a file of another format.
    """
    import json

    root = Path(path)
    out: dict[str, dict[str, list[AVRun]]] = {}
    if not root.is_dir():
        return out
    for file in sorted(root.glob("*/*.json")):
        data = json.loads(file.read_text())
        if data.get("format") != AV_RECORD_FORMAT:
            raise ValueError(f"{file}: not an AV record of format {AV_RECORD_FORMAT!r}")
        method, seed = _cbv_method(file.parent.name)
        run = AVRun(method, seed, str(data["av"]), EpisodeTotals.from_dict(data["av_totals"]),
                    EpisodeTotals.from_dict(data["reference_totals"]))
        out.setdefault(method, {}).setdefault(run.av, []).append(run)
    return out


def delta_totals(av: EpisodeTotals, reference: EpisodeTotals) -> EpisodeTotals:
    """Per-route totals of ΔDS = DS(AV) - DS(reference) (key "DS"), on the routes both drove to a defined DS.

    Raises:
        ValueError: the two ran different routes.
    """
    from types import MappingProxyType

    if list(av.episodes) != list(reference.episodes):
        raise ValueError("the AV and the reference AV ran different routes")
    a, r = av.totals["DS"], reference.totals["DS"]
    both = (a[:, 1] > 0) & (r[:, 1] > 0)
    delta = np.stack([np.where(both, a[:, 0] - r[:, 0], 0.0), both.astype(float)], axis=1)
    return EpisodeTotals(av.episodes, MappingProxyType({"DS": delta}), av.options)


def _pooled(runs: Sequence[AVRun], part: Literal["av", "reference", "delta"]) -> EpisodeTotals:
    totals = [r.av_totals if part == "av" else r.reference_totals if part == "reference"
              else delta_totals(r.av_totals, r.reference_totals) for r in runs]
    return pooled_totals(totals)


def _reference_runs(by_av: Mapping[str, Sequence[AVRun]]) -> list[AVRun]:
    """The reference AV's evaluations of a CBV method: in every record (one per seed)."""
    first = next(iter(by_av.values()))
    return list(first)


def av_predictions(av_records: Mapping[str, Mapping[str, Sequence[AVRun]]], method: str = "rift") -> tuple[Prediction, ...]:
    """The paper's Table 2 claim as predictions: under ``method``'s CBVs, against every other CBV method,
    the reference AV's DS is higher and its BR lower, and every learned AV's ΔDS is lower."""
    others = [m for m in av_records if m != method]
    avs = sorted({av for by_av in av_records.values() for av in by_av if av != REFERENCE_AV})
    out = []
    for other in others:
        out += [Prediction(method, other, "DS", "better"), Prediction(method, other, "BR", "better")]
        out += [Prediction(method, other, "DS", "lower", av=av) for av in avs]
    return tuple(out)


def av_difference(av_records: Mapping[str, Mapping[str, Sequence[AVRun]]], prediction: Prediction,
                  bootstrap: BootstrapConfig = DEFAULT_BOOTSTRAP) -> Estimate | None:
    """The difference of a Table 2 prediction, paired by route (None while a run is missing)."""
    a, b = av_records.get(prediction.a), av_records.get(prediction.b)
    if not a or not b:
        return None
    if prediction.av is not None:
        av = prediction.av
        if av not in a or av not in b:
            return None
        return totals_difference(_pooled(a[av], "delta"), _pooled(b[av], "delta"), ["DS"], bootstrap).metrics["DS"]
    return totals_difference(_pooled(_reference_runs(a), "reference"), _pooled(_reference_runs(b), "reference"),
                             [prediction.metric], bootstrap).metrics[prediction.metric]


def av_table(av_records: Mapping[str, Mapping[str, Sequence[AVRun]]],
             bootstrap: BootstrapConfig = DEFAULT_BOOTSTRAP) -> list[str]:
    """Table 2: per CBV method, the reference AV's DS and BR, and each learned AV's DS and ΔDS, with
    their 95 % intervals over routes (ΔDS paired by route)."""
    if not av_records:
        return ["No AV evaluation is recorded yet."]
    avs = sorted({av for by_av in av_records.values() for av in by_av if av != REFERENCE_AV})
    head = "| CBV method | runs | reference AV: DS | reference AV: BR | " + " | ".join(
        f"{av.rpartition(':')[2]}: DS | {av.rpartition(':')[2]}: ΔDS" for av in avs) + " |"
    rows = [head, "|---|---|---|---|" + "---|---|" * len(avs)]
    order = [m for _, ms in SECTIONS for m in ms if m in av_records] + sorted(
        m for m in av_records if m not in {m for _, ms in SECTIONS for m in ms})
    for method in dict.fromkeys(order):
        by_av = av_records[method]
        reference = _pooled(_reference_runs(by_av), "reference").estimates(bootstrap)[0]
        cells = [cell(reference["DS"], "DS"), cell(reference["BR"], "BR")]
        for av in avs:
            if av not in by_av:
                cells += ["–", "–"]
                continue
            ds = _pooled(by_av[av], "av").estimates(bootstrap)[0]["DS"]
            delta = _pooled(by_av[av], "delta").estimates(bootstrap)[0]["DS"]
            cells += [cell(ds, "DS"), cell(delta, "DS", mark=True)]
        rows.append(f"| {LABELS.get(method, method)} | {len(_reference_runs(by_av))} | " + " | ".join(cells) + " |")
    return rows


def av_claim_result(av_records: Mapping[str, Mapping[str, Sequence[AVRun]]],
                    bootstrap: BootstrapConfig = DEFAULT_BOOTSTRAP) -> ClaimResult:
    """The verdict on the paper's Table 2 claim (pending until RIFT and another CBV method are recorded)."""
    predictions = av_predictions(av_records)
    claim = Claim("rift-av-testing", "RIFT traffic gives the reference AV the highest DS and the lowest BR, and "
                                     "the learned AVs the largest loss of driving score (ΔDS)", predictions, "majority")
    if "rift" not in av_records or not predictions:
        return ClaimResult(claim, (), (), "pending", ("rift",) if "rift" not in av_records else ("another method",))
    diffs = tuple(av_difference(av_records, p, bootstrap) for p in predictions)
    outs = tuple(None if d is None else outcome(p, d) for p, d in zip(predictions, diffs, strict=True))
    missing = tuple(dict.fromkeys(f"{m} with {p.av.rpartition(':')[2]}" for p, d in zip(predictions, diffs, strict=True)
                                  if d is None and p.av is not None for m in (p.a, p.b)
                                  if p.av not in av_records.get(m, {})))
    return ClaimResult(claim, diffs, outs, verdict(claim, outs), missing, waiting_for="the AV cells")


def judge_all(records: Records, av_records: Mapping[str, Mapping[str, Sequence[AVRun]]],
              claims: Sequence[Claim] = CLAIMS, bootstrap: BootstrapConfig = DEFAULT_BOOTSTRAP) -> list[ClaimResult]:
    """The verdicts of every claim: :func:`judge` on the records, then the Table 2 claim."""
    return [*judge(records, claims, bootstrap), av_claim_result(av_records, bootstrap)]


def write_results(record_dir: str | Path, output: str | Path, bootstrap: BootstrapConfig = DEFAULT_BOOTSTRAP,
                  av_record_dir: str | Path | None = None) -> list[ClaimResult]:
    """Write :func:`results_markdown` of ``record_dir`` (and Table 2 of ``av_record_dir``) to
    ``output`` (atomically); returns the verdicts."""
    records = Records.load(record_dir)
    av_records = {} if av_record_dir is None else load_av_records(av_record_dir)
    results = judge_all(records, av_records, bootstrap=bootstrap)
    text = results_markdown(records, bootstrap, source=str(record_dir), av_records=av_records,
                            av_source=str(av_record_dir or "docs/data/av_testing"), results=results)
    Path(output).parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(output, text)
    return results
