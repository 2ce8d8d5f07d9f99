"""Test an AV on the frozen route benchmark: DS, route completion, infractions, BR and ΔDS with 95 % intervals.

The AV under test (``--av MODULE:ATTR``, any ``av_policy``: a callable from the AV's observation to its
action, a class there is instantiated without arguments) drives every route of
:data:`rift_env.benchmark.ROUTES_V1` (scenario, seed, AV route, traffic density, time limit) among
rule-based background vehicles and CBVs driven by ``--cbv-method``:

* ``pretrained``: a bundled planner (:meth:`rift_agents.PlutoPolicy.from_pretrained`; ``--cbv-checkpoint``,
  default the five-scenario planner), greedy;
* ``rule``: rule-based CBVs (:class:`rift_env.benchmark.RuleBasedCBVs`: the reference-line follower
  at the scenario's cruise speed).

Every run goes through the one evaluator (:func:`rift_agents.evaluation.evaluator.evaluate_routes`). By default
the episodes go on after the AV's collisions (``end_on_av_collision=False``), as on the CARLA
leaderboard, so the driving score counts every collision (``--end-on-av-collision`` restores the
variant that ends at the first). The table gives DS, route completion (RC), the infraction penalty
(IP), BR (share of routes on which a CBV blocked the AV), every infraction type (total count and mean
per route) and ΔDS = DS(AV) - DS(reference) of the rule-based privileged reference AV
(:class:`rift_env.avs.RuleBasedAV`) on the same routes, CBV method and settings, paired by route, each
with its 95 % percentile-bootstrap interval over routes (stratified by scenario; docs/metrics.md).

The reference run is kept in ``--reference-dir`` (keyed by the CBV method and checkpoint, the routes'
digest and the settings) and reused by later runs; ``--rerun-reference`` runs it again.

Usage::

    python examples/evaluate_av.py --av rift_env.avs:IDMOnlyAV --cbv-method pretrained
    python examples/evaluate_av.py --av rift_env.avs:RuleBasedAV --cbv-method rule --output outputs/av_rule.json
    python examples/evaluate_av.py --av mypkg.drivers:MyAV --cbv-method rule --scenarios intersection,merge \\
        --routes-per-scenario 4 --workers 1            # a quick look at a few routes
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import re
import resource
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import tyro

from rift_env.config import EVALUATION_MAX_CBVS
from rift_env.io import atomic_write_json

CBV_METHODS = ("pretrained", "rule")
REFERENCE_AV = "rift_env.avs:RuleBasedAV"
AV_KEYS = ("DS", "RC", "IP", "BR")
INFRACTION_KEYS = ("Collisions", "Off-road", "Right-of-way", "Blocked", "Timeouts")


@dataclass(frozen=True)
class Args:
    av: str = REFERENCE_AV
    """the AV under test: an importable av_policy "module:attr" (a class is instantiated without arguments)"""
    cbv_method: str = "pretrained"
    """who drives the CBVs: "pretrained" (a bundled planner, ``cbv_checkpoint``) or "rule" (rule-based CBVs)"""
    cbv_checkpoint: str = "scenarios"
    """the planner of ``--cbv-method pretrained``: a bundled one, "scenarios" (the default, all five
    scenarios) or "intersection" (the Intersection-only planner, with which the tables of
    docs/av_testing.md were measured), or the path of a planner checkpoint (``*.pt``, e.g. a fine-tuned
    one: ``outputs/protocol/rift/seed0/rift.pt``, or a recorded run's
    ``docs/data/protocol/rift/seed0.planner.pt``; checked against its checksum)"""
    cbv_name: str | None = None
    """the CBV method's name in ``--record-dir`` (default: "rule", the bundled planner's "pretrained", or
    "<method>-seed<k>" for a checkpoint ``<method>/seed<k>/<method>.pt`` or ``<method>/seed<k>.planner.pt``)"""
    record_dir: str | None = None
    """where to record the run's small result file for Table 2 (``<record_dir>/<cbv name>/<AV>.json``:
    the summary and the per-route totals of the AV and of the reference AV, no records;
    :func:`rift_agents.evaluation.comparison_report.av_table` reads the folder)"""
    scenarios: str | None = None
    """only the routes of these scenarios (comma-separated; default: all of ROUTES_V1)"""
    routes_per_scenario: int | None = None
    """only the first N routes of each scenario (default: all)"""
    end_on_av_collision: bool = False
    """end an episode at the AV's first collision (the env's default) instead of driving on (the leaderboard's)"""
    max_cbvs: int = EVALUATION_MAX_CBVS
    """CBVs at a time (2 in the paper's evaluation)"""
    workers: int = 2
    """env worker processes (the results do not depend on it)"""
    threads: int = 1
    """torch CPU threads"""
    resamples: int = 2000
    """bootstrap resamples of the 95 % intervals"""
    reference_dir: str = "outputs/evaluate_av"
    """where the reference AV's reports are kept and reused"""
    rerun_reference: bool = False
    """run the reference AV again even if a kept report matches"""
    traffic_backend: Literal["python", "compiled"] = "python"
    """how the envs step the rule-based traffic: "python" (highway-env's objects, the recorded results) or
    "compiled" (the array core: the same episodes to rounding, faster; docs/performance.md)"""
    output: str | None = None
    """optional JSON path: the summary and both reports (with the per-route records)"""
    quiet: bool = False
    """do not print the table"""


def parse_args(argv: list[str] | None = None) -> Args:
    """Command-line arguments from the fields of :class:`Args` (their docstrings are the help)."""
    return tyro.cli(Args, args=argv)


def select_routes(args: Args):
    """The routes of ROUTES_V1 that ``args`` selects."""
    from rift_env.benchmark import ROUTES_V1, RouteSet

    names = ROUTES_V1.scenarios if args.scenarios is None else tuple(s.strip() for s in args.scenarios.split(","))
    unknown = sorted(set(names) - set(ROUTES_V1.scenarios))
    if unknown:
        raise ValueError(f"--scenarios: no routes of {unknown} in ROUTES_V1 (it has {list(ROUTES_V1.scenarios)})")
    if args.routes_per_scenario is not None and args.routes_per_scenario < 1:
        raise ValueError(f"--routes-per-scenario must be >= 1, got {args.routes_per_scenario}")
    if args.scenarios is None and args.routes_per_scenario is None:
        return ROUTES_V1
    chosen = [r for name in names for r in ROUTES_V1.of(name)[:args.routes_per_scenario]]
    return RouteSet(f"ROUTES_V1[{len(chosen)} routes]", tuple(chosen), ROUTES_V1.description)


def load_av(path: str):
    """The AV policy of ``--av`` (an import path)."""
    from rift_env.config import resolve_callable

    return resolve_callable("--av", path)


def is_checkpoint_path(checkpoint: str) -> bool:
    """Whether ``--cbv-checkpoint`` names a checkpoint file rather than a bundled planner."""
    return checkpoint.endswith(".pt")


def cbv_policy(method: str, checkpoint: str = "scenarios"):
    """The CBV policy of ``--cbv-method`` (``checkpoint``: the planner of "pretrained", bundled or a file)."""
    if method == "pretrained":
        from rift_agents import PlutoPolicy

        if is_checkpoint_path(checkpoint):
            if not Path(checkpoint).is_file():
                raise FileNotFoundError(f"--cbv-checkpoint: no checkpoint file {checkpoint}")
            return PlutoPolicy.load(checkpoint)
        return PlutoPolicy.from_pretrained(checkpoint)
    if method == "rule":
        from rift_env.benchmark import RuleBasedCBVs

        return RuleBasedCBVs()
    raise ValueError(f"--cbv-method must be one of {list(CBV_METHODS)}, got {method!r}")


def cbv_label(args: Args) -> str:
    """``--cbv-method``, with the planner's name for "pretrained"."""
    return f"pretrained ({args.cbv_checkpoint})" if args.cbv_method == "pretrained" else args.cbv_method


def cbv_name(args: Args) -> str:
    """The CBV method's name in the record folder (``--cbv-name``, or one derived from the method)."""
    if args.cbv_name is not None:
        return args.cbv_name
    if args.cbv_method == "pretrained" and is_checkpoint_path(args.cbv_checkpoint):
        path = Path(args.cbv_checkpoint).resolve()
        recorded = re.fullmatch(r"(seed\d+)\.planner\.pt", path.name)
        if recorded:  # a recorded run's planner: <record_dir>/<method>/seed<k>.planner.pt -> method-seedk
            return f"{path.parent.name}-{recorded.group(1)}"
        return f"{path.parent.parent.name}-{path.parent.name}"  # <method>/seed<k>/<method>.pt -> method-seedk
    return args.cbv_method


def av_name(av: str) -> str:
    """A file name for the AV's import path (``rift_env.avs:IDMOnlyAV`` -> ``rift_env.avs.IDMOnlyAV``)."""
    return av.replace(":", ".").replace("/", ".")


def _children_cpu() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def run(args: Args, av: str, routes, policy):
    """One evaluation of the AV ``av`` (an import path) over ``routes``; (report, wall seconds). The
    report's ``meta["cpu_s"]`` holds the CPU seconds of this process (``main``: the planner of the
    CBVs, the bootstrap) and of the worker processes (``workers``: the envs and per-observation policies)."""
    from rift_agents.evaluation import BootstrapConfig, evaluate_routes

    start, cpu, children = time.time(), time.process_time(), _children_cpu()
    report = evaluate_routes(policy, routes, av_policy=load_av(av), workers=args.workers, max_cbvs=args.max_cbvs,
                             env_overrides={"end_on_av_collision": args.end_on_av_collision,
                                            "traffic_backend": args.traffic_backend},
                             bootstrap=BootstrapConfig(resamples=args.resamples), name=args.cbv_method,
                             meta={"av": av, "cbv_method": args.cbv_method, "cbv_checkpoint": args.cbv_checkpoint
                                   if args.cbv_method == "pretrained" else None})
    cpu_s = {"main": time.process_time() - cpu, "workers": _children_cpu() - children}
    return dataclasses.replace(report, meta={**dict(report.meta), "cpu_s": cpu_s}), time.time() - start


def reference_key(args: Args, routes) -> str:
    """What a kept reference report must match: CBV method (and its checkpoint), routes, settings."""
    settings = {"cbv_method": args.cbv_method, "routes": routes.digest(), "max_cbvs": args.max_cbvs,
                "end_on_av_collision": args.end_on_av_collision, "resamples": args.resamples}
    if args.cbv_method == "pretrained":  # (references kept before the option existed drove another planner)
        settings["cbv_checkpoint"] = args.cbv_checkpoint
        if is_checkpoint_path(args.cbv_checkpoint):  # a file: its content, not its name
            settings["cbv_checkpoint"] = hashlib.sha256(Path(args.cbv_checkpoint).read_bytes()).hexdigest()
    if args.traffic_backend != "python":  # (keys of references kept before the option existed stay valid)
        settings["traffic_backend"] = args.traffic_backend
    return hashlib.sha256(json.dumps(settings, sort_keys=True).encode()).hexdigest()[:16]


def reference_report(args: Args, routes, policy):
    """The reference AV's report (kept or run now); (report, wall seconds or None when kept)."""
    from rift_agents.evaluation import EvaluationReport

    key = reference_key(args, routes)
    path = Path(args.reference_dir) / f"reference-{args.cbv_method}-{key}.json"
    if path.exists() and not args.rerun_reference:
        report = EvaluationReport.load(path)
        if report.meta.get("reference_key") == key and report.records:
            return report, None, path
    report, wall = run(args, REFERENCE_AV, routes, policy)
    report = dataclasses.replace(report, meta={**dict(report.meta), "reference_key": key})
    report.save(path, records=True)
    return report, wall, path


def _fmt(x: float, digits: int = 2) -> str:
    return "nan" if not math.isfinite(x) else f"{x:.{digits}f}"


def _interval(e, digits: int = 2) -> str:
    return f"{_fmt(e.mean, digits)} [{_fmt(e.ci_low, digits)}, {_fmt(e.ci_high, digits)}]"


def format_table(report, reference, delta) -> str:
    """DS, RC, IP, BR, infractions and ΔDS, overall and per scenario, as plain text."""
    from rift_env.metrics import METRICS

    lines = [f"{'metric':14s} {'AV: mean [95 % CI]':>28s} {'reference AV':>28s}  unit  definition"]
    for key in AV_KEYS:
        lines.append(f"{key:14s} {_interval(report.metrics[key]):>28s} {_interval(reference.metrics[key]):>28s}  "
                     f"{METRICS[key].unit or '-':4s}  {METRICS[key].description}")
    lines.append(f"{'dDS':14s} {_interval(delta.metrics['DS']):>28s} {'':>28s}  %     DS(AV) - DS(reference), "
                 "paired by route")
    lines.append("")
    lines.append(f"{'infraction':14s} {'AV: total':>9s} {'per route [95 % CI]':>24s} {'ref: total':>10s} "
                 f"{'per route [95 % CI]':>24s}")
    for key in INFRACTION_KEYS:
        a, b = report.metrics[key], reference.metrics[key]
        lines.append(f"{key:14s} {a.samples:9d} {_interval(a, 3):>24s} {b.samples:10d} {_interval(b, 3):>24s}")
    lines.append("")
    lines.append(f"{'scenario':14s} {'routes':>6s} {'AV: DS':>22s} {'reference: DS':>22s} {'dDS':>24s} "
                 f"{'AV: BR':>8s} {'ref: BR':>8s}")
    for name, metrics in report.per_scenario.items():
        ref, d = reference.per_scenario[name], delta.per_scenario[name]
        lines.append(f"{name:14s} {metrics['DS'].episodes:6d} {_interval(metrics['DS'], 1):>22s} "
                     f"{_interval(ref['DS'], 1):>22s} {_interval(d['DS'], 1):>24s} {_fmt(metrics['BR'].mean, 1):>8s} "
                     f"{_fmt(ref['BR'].mean, 1):>8s}")
    return "\n".join(lines)


def summary_of(report, reference, delta) -> dict[str, Any]:
    """The figures of the table as JSON values (mean, ci_low, ci_high; totals of the infractions)."""
    def est(e):
        return {"mean": e.mean, "ci_low": e.ci_low, "ci_high": e.ci_high}

    def side(r):
        return {**{k: est(r.metrics[k]) for k in AV_KEYS},
                "infractions": {k: {"total": r.metrics[k].samples, "per_route": est(r.metrics[k])}
                                for k in INFRACTION_KEYS},
                "per_scenario": {n: {k: est(m[k]) for k in (*AV_KEYS, *INFRACTION_KEYS)}
                                 for n, m in r.per_scenario.items()}}

    return {"av": side(report), "reference": side(reference), "dDS": est(delta.metrics["DS"]),
            "dDS_per_scenario": {n: est(m["DS"]) for n, m in delta.per_scenario.items()}}


def _json(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _json(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_json(v) for v in value]
    return value


def current_commit() -> str | None:
    """The git commit of this checkout (None outside git)."""
    import subprocess

    try:
        return subprocess.run(["git", "rev-parse", "HEAD"], cwd=Path(__file__).resolve().parent, text=True,
                              capture_output=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return None


def record(args: Args, routes, report, reference, summary: dict[str, Any], commit: str | None = None) -> Path:
    """Write the run's small result file for Table 2 into ``--record-dir`` (atomically); its path.
    ``commit``: the code that ran (taken when the run started; default: the checkout's commit now)."""
    from rift_agents.evaluation import EpisodeTotals

    commit = current_commit() if commit is None else commit
    path = Path(args.record_dir) / cbv_name(args) / f"{av_name(args.av)}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_json(path, _json({
        "format": "rift-av-record/1", "cbv": cbv_name(args), "av": args.av, "args": dataclasses.asdict(args),
        "route_set_sha256": routes.digest(), "summary": summary,
        "av_totals": EpisodeTotals.of(report).to_dict(), "reference_totals": EpisodeTotals.of(reference).to_dict(),
        "recorded_with": {"commit": commit}}), indent=1, allow_nan=False)
    return path


def main(args: Args) -> dict[str, Any]:
    """Evaluate the AV and its reference; print the table; returns :func:`summary_of` with the wall times."""
    import torch

    from rift_agents.evaluation import paired_difference

    torch.set_num_threads(args.threads)
    commit = current_commit()  # the code imported now, whatever the checkout holds when the run ends
    routes = select_routes(args)
    policy = cbv_policy(args.cbv_method, args.cbv_checkpoint)
    report, wall = run(args, args.av, routes, policy)
    if args.av == REFERENCE_AV:
        reference, reference_wall, kept = report, 0.0, None
    else:
        reference, reference_wall, kept = reference_report(args, routes, policy)
    delta = paired_difference(report, reference, keys=("DS", "RC", "BR"))
    summary = {**summary_of(report, reference, delta), "av_wall_s": wall, "reference_wall_s": reference_wall,
               "av_cpu_s": report.meta["cpu_s"], "reference_cpu_s": reference.meta.get("cpu_s"),
               "routes": len(routes), "route_set": report.meta["route_set"].get("name"),
               "route_set_sha256": routes.digest(), "skipped": [[e.scenario, e.seed] for e in report.skipped],
               "route_mismatches": {"av": report.meta["route_mismatches"],
                                    "reference": reference.meta.get("route_mismatches", [])}}
    if not args.quiet:
        ending = ("ends at the AV's first collision" if args.end_on_av_collision
                  else "goes on after the AV's collisions (CARLA leaderboard)")
        print(f"AV {args.av} on {summary['route_set']} ({len(routes)} routes, sha256 {routes.digest()[:12]}), "
              f"CBVs: {cbv_label(args)}, {args.max_cbvs} at a time; each episode {ending}; "
              f"95 % bootstrap intervals over routes")
        print(format_table(report, reference, delta))
        ref_time = ("the AV itself" if args.av == REFERENCE_AV else
                    f"kept run {kept}" if reference_wall is None else f"{reference_wall:.0f} s")
        print(f"\nwall time: AV {wall:.0f} s ({args.workers} workers); reference AV: {ref_time}")
        cpu = report.meta["cpu_s"]
        print(f"CPU time of the AV run: this process {cpu['main']:.0f} s, workers {cpu['workers']:.0f} s "
              f"(on {args.workers} cores of its own {(cpu['main'] + cpu['workers']) / args.workers:.0f} to "
              f"{cpu['main'] + cpu['workers'] / args.workers:.0f} s: spread, or this process and the workers "
              "alternating)")
        for who, bad in summary["route_mismatches"].items():
            if bad:
                print(f"WARNING: the {who} did not drive routes {bad} (reset rebuilt from a derived seed)")
        if report.skipped:
            print(f"WARNING: routes without any CBV step: {summary['skipped']}")
    if args.record_dir is not None:
        record(args, routes, report, reference, summary, commit)
    if args.output is not None:
        path = Path(args.output)
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_json(path, _json({"args": dataclasses.asdict(args), "summary": summary,
                                       "report": report.to_dict(records=True),
                                       "reference": reference.to_dict(records=True)}), indent=1, allow_nan=False)
    return summary


if __name__ == "__main__":
    main(parse_args())
