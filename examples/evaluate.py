"""Evaluate a CBV policy: the metrics of SPEC section 13 over seeded episodes of one or more scenarios.

Episode ``i`` of each scenario (``--scenario``: a name, a comma-separated list, or ``mixed`` for the
five built-in ones) runs ``rift_env.parallel_env(scenario=...)`` from seed ``seed_offset + i`` (by
default from 1_000_000, disjoint from training seeds, which start at 0) with every CBV driven by the
chosen policy and the rule-based AV as the system under test. A :class:`rift_env.metrics.MetricsRecorder` is
attached to the env's simulation, so it records every simulation step, also those the env advances
on its own.

Every run goes through :func:`rift_agents.evaluation.evaluator.evaluate`: the table gives each metric of
:data:`rift_env.metrics.METRICS` (the paper's conventions by default, ``--conventions cbv-pairs`` for
the variants) with its 95 % bootstrap interval over the episodes (the resampling unit is one
scenario instance; see docs/metrics.md).

Policies (``--policy``):

* ``follow``: :class:`rift_env.ReferenceLineFollower` (IDM speed along the first reference line) at the
  scenario's ``cruise_speed`` (10 m/s on the Intersection, the follower's default);
* ``rule``: the CBVs' rule-based driver. The env hands every CBV to the agent and its actions
  (there is no option to leave a CBV to its IDM/MOBIL driver and the junction's yielding), so this
  is :class:`rift_env.ReferenceLineFollower` as well until the env offers it;
* ``module:attr``: any importable callable from a CBV's observation to its action (a class is
  instantiated without arguments), e.g. ``rift_env.policies:ReferenceLineFollower``.

With ``--demos`` (demonstrations of :mod:`rift_agents.imitation.demos`, e.g. held-out episodes) and a planner
policy (an object with a ``policy`` attribute holding a :class:`rift_agents.PlutoPolicy`, such as
:class:`rift_agents.agent.PlannerAgent`), the open-loop figures of the planner on those samples are
added per scenario (top-1 ADE/FDE, best-of-G FDE, and the constant-velocity-along-reference-line-0
baseline). ``--summary`` writes the per-scenario figures as one small JSON file.

Usage::

    python examples/evaluate.py --episodes 10 --policy follow
    python examples/evaluate.py --policy mypkg.policies:MyPolicy --max-cbvs 3 --output outputs/eval.json
    python examples/evaluate.py --episodes 200 --policy rift_agents.agent:PlannerAgent \
        --backend ray --ray-address auto --workers 32   # on a Ray cluster (docs/ray.md)
    python examples/evaluate.py --scenario mixed --episodes 20 --policy rift_agents.agent:PlannerAgent \
        --demos outputs/demos_scenarios_test.npz --summary docs/data/planner_scenarios.json
"""

from __future__ import annotations

import dataclasses
import importlib
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import tyro

import rift_env
from rift_env.config import EVALUATION_MAX_CBVS
from rift_env.io import atomic_write_json
from rift_env.metrics import CONVENTIONS, METRIC_KEYS, METRICS, metric_description

BUILTIN_POLICIES = ("rule", "follow")


@dataclass(frozen=True)
class Args:
    episodes: int = 10
    """number of evaluation episodes (of each scenario)"""
    scenario: str = "intersection"
    """scenario(s): a name, a comma-separated list, or 'mixed' (intersection, roundabout, merge, highway, town)"""
    seed_offset: int = 1_000_000
    """episode ``i`` runs from seed ``seed_offset + i`` (keep it disjoint from the training seeds)"""
    policy: str = "follow"
    """CBV policy: "rule", "follow", or an importable callable "module:attr" (observation -> action)"""
    max_cbvs: int = EVALUATION_MAX_CBVS
    """at most this many CBVs at a time (2 for evaluation in the paper)"""
    style: str = "normal"
    """reward style of the env, "normal" or "aggressive" (it changes the CBVs' rewards, not the metrics)"""
    metrics_seed: int = 0
    """seed of the subsamples of S-SW, S-WD and A-SW and of the bootstrap"""
    conventions: str = "paper"
    """metric conventions: "paper" (2D-TTC/ACT per-frame minimum within 60 m, >= 5 s dropped; A-SW on |a|)
    or "cbv-pairs" (one value per step and CBV, capped at 5 s; A-SW on the signed acceleration)"""
    resamples: int = 2000
    """bootstrap resamples of the 95 % intervals (0: none)"""
    workers: int = 1
    """env workers (local: worker processes; Ray: actors or tasks); the results do not depend on it"""
    backend: Literal["local", "ray"] = "local"
    """where the env workers run: "local" or "ray" (pip install -e '.[ray]'; docs/ray.md); same results"""
    ray_address: str | None = None
    """Ray backend: the cluster to join ("auto": the one started with `ray start --head`); None: a local Ray"""
    traffic_backend: Literal["python", "compiled"] = "python"
    """how the envs step the rule-based traffic: "python" (highway-env's objects, the recorded results) or
    "compiled" (the array core: the same episodes to rounding, faster; docs/performance.md)"""
    concurrent_scenarios: int | None = 16
    """planner policies: scenarios run at once, their CBVs planned in one call (None: one planner call per
    scenario, the evaluations recorded before this option, bit for bit; docs/metrics.md "Determinism")"""
    pipeline_groups: int = 1
    """planner policies: groups of the concurrent scenarios that take turns, one group's envs stepping while
    the next is planned (2: faster on 2 cores; the metrics then differ to rounding; docs/performance.md)"""
    output: str | None = None
    """optional JSON path for the metrics (mean, 95 % interval, count) and the per-episode results (with
    several scenarios: one such entry per scenario under "scenarios", and the report of all under "report")"""
    report: str | None = None
    """optional JSON path for the report of all episodes with its per-episode records
    (:meth:`rift_agents.evaluation.reports.EvaluationReport.save`), for paired comparisons
    (:func:`rift_agents.evaluation.paired.paired_difference`) of two policies on the same seeds"""
    demos: str | None = None
    """optional demonstrations (.npz) for the open-loop figures of a planner policy, per scenario"""
    summary: str | None = None
    """optional JSON path for a compact per-scenario table (closed-loop metrics, CBV outcomes, open-loop figures)"""
    threads: int | None = None
    """torch CPU threads for a torch policy (None: torch's default; torch is imported only when set)"""
    quiet: bool = False
    """do not print the per-episode lines and the table"""


def parse_args(argv: list[str] | None = None) -> Args:
    """Command-line arguments from the fields of :class:`Args` (their docstrings are the help)."""
    return tyro.cli(Args, args=argv)


def load_policy(name: str, cruise_speed: float | None = None) -> Callable[[dict], Any]:
    """The CBV policy named by ``--policy`` (see the module docstring); the built-in ones drive at
    ``cruise_speed`` [m/s] (None: the follower's default, 10 m/s)."""
    if name in BUILTIN_POLICIES:
        if cruise_speed is None:
            return rift_env.ReferenceLineFollower()
        return rift_env.ReferenceLineFollower(target_speed=float(cruise_speed))
    module_name, sep, attr = name.partition(":")
    if not sep or not module_name or not attr:
        raise ValueError(f"--policy must be one of {list(BUILTIN_POLICIES)} or 'module:attr', got {name!r}")
    try:
        target = importlib.import_module(module_name)
    except ImportError as exc:
        raise ValueError(f"--policy {name!r}: cannot import module {module_name!r}: {exc}") from None
    for part in attr.split("."):
        if not hasattr(target, part):
            raise ValueError(f"--policy {name!r}: {module_name!r} has no attribute {attr!r}")
        target = getattr(target, part)
    policy = target() if isinstance(target, type) else target
    if not callable(policy):
        raise ValueError(f"--policy {name!r} is not callable")
    return policy


def _fmt(x: float) -> str:
    return "nan" if not math.isfinite(x) else f"{x:.4g}" if abs(x) < 1e4 else f"{x:.0f}"


def format_table(estimates, options=None) -> str:
    """The metrics as a plain-text table: metric, mean, 95 % interval, samples, unit, description.

    Args:
        estimates: key -> :class:`rift_agents.evaluation.reports.Estimate` (``report.metrics`` or one scenario's).
        options: the :class:`rift_env.metrics.MetricOptions` the descriptions name (default: the paper's).
    """
    options = options if options is not None else CONVENTIONS["paper"]
    rows = [("metric", "mean", "ci_low", "ci_high", "n", "unit", "definition")]
    for key in METRIC_KEYS:
        e = estimates[key]
        rows.append((key, _fmt(e.mean), _fmt(e.ci_low), _fmt(e.ci_high), str(e.samples), METRICS[key].unit or "-",
                     metric_description(key, options)))
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(cell.rjust(w) if 0 < i < 5 else cell.ljust(w) for i, (cell, w) in
                       enumerate(zip(row, widths, strict=True))).rstrip() for row in rows]
    lines.insert(1, "-" * max(len(line) for line in lines))
    return "\n".join(lines)


def _json_floats(values: dict[str, float]) -> dict[str, float | None]:
    return {k: (v if math.isfinite(v) else None) for k, v in values.items()}


def _options(args: Args):
    from rift_agents.evaluation import BootstrapConfig

    if args.conventions not in CONVENTIONS:
        raise ValueError(f"--conventions must be one of {list(CONVENTIONS)}, got {args.conventions!r}")
    options = dataclasses.replace(CONVENTIONS[args.conventions], subsample_seed=args.metrics_seed)
    return options, BootstrapConfig(resamples=args.resamples, seed=args.metrics_seed)


def _backend(args: Args):
    from rift_agents.collection import BackendConfig

    return BackendConfig(kind=args.backend, workers=args.workers, address=args.ray_address)


def run_scenario(args: Args, scenario: str, policy: Callable[[dict], Any] | None = None):
    """Run ``args.episodes`` episodes of ``scenario`` through :func:`rift_agents.evaluation.evaluator.evaluate`;
    returns its :class:`~rift_agents.evaluation.reports.EvaluationReport` and the wall time [s]. ``policy``
    None loads ``args.policy`` for this scenario (the built-in ones at its cruise speed)."""
    from rift_agents.evaluation import evaluate
    from rift_env.scenario import build_scenario, default_config

    if policy is None:
        policy = load_policy(args.policy, build_scenario(scenario, default_config(scenario)).cruise_speed)
    options, bootstrap = _options(args)
    start = time.time()
    seeds = range(args.seed_offset, args.seed_offset + args.episodes)
    report = evaluate(policy, scenario, seeds, backend=_backend(args), max_cbvs=args.max_cbvs,
                      reward_style=args.style, options=options, bootstrap=bootstrap, name=args.policy,
                      env_overrides={"traffic_backend": args.traffic_backend},
                      concurrent_scenarios=args.concurrent_scenarios, pipeline_groups=args.pipeline_groups)
    if report.skipped:
        raise RuntimeError(f"{scenario}: seeds {[e.seed for e in report.skipped]} selected no CBV")
    return report, time.time() - start


def _episode_rows(report) -> list[dict[str, Any]]:
    return [{"scenario": e.scenario, "seed": e.seed, "end_reason": r.end_reason,
             "cbvs": int(len(set(r.cbv_id.tolist()))), "cbv_samples": r.num_samples,
             "cbv_collisions": r.cbv_collisions, "route_completion": r.route_completion,
             "driving_score": r.driving_score, "blocked": r.blocked}
            for e, r in zip(report.episodes, report.records, strict=True)]


def open_loop(policy: Any, demos: str) -> dict[str, dict[str, float]]:
    """Open-loop figures of a planner policy on the demonstrations ``demos``, overall and per scenario
    (:func:`rift_agents.imitation.pretrain.summarize_quality`).

    Raises:
        ValueError: the policy holds no planner.
    """
    import torch

    from rift_agents import PlutoPolicy
    from rift_agents.imitation import load_demos, open_loop_quality, summarize_quality

    planner = getattr(policy, "policy", None)
    if not isinstance(planner, PlutoPolicy):
        raise ValueError("--demos needs a planner policy (an object whose .policy is a rift_agents.PlutoPolicy, "
                         "e.g. rift_agents.agent:PlannerAgent)")
    samples = load_demos(demos)
    with torch.no_grad():
        return summarize_quality(open_loop_quality(planner, samples), samples["scenario"])


def _scenario_row(estimates, report, wall_s: float) -> dict[str, Any]:
    releases = report.releases
    total = sum(releases.values())
    return {"episodes": len(report.episodes), "cbvs": total,
            **{key: estimates[key].mean for key in METRIC_KEYS},
            "ci": {key: [estimates[key].ci_low, estimates[key].ci_high] for key in METRIC_KEYS},
            "cbv_collisions": estimates["CPK"].samples, "cbv_samples": estimates["ORR"].samples,
            "release_shares": {k: v / max(total, 1) for k, v in sorted(releases.items())}, "wall_s": wall_s}


def _single_output(args: Args, estimates, report) -> dict[str, Any]:
    return {"args": dataclasses.asdict(args), "mean": _json_floats({k: e.mean for k, e in estimates.items()}),
            "ci_low": _json_floats({k: e.ci_low for k, e in estimates.items()}),
            "ci_high": _json_floats({k: e.ci_high for k, e in estimates.items()}),
            "count": {k: e.samples for k, e in estimates.items()}, "cbv_releases": dict(report.releases),
            "episodes": _episode_rows(report)}


def _none_for_nan(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _none_for_nan(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_none_for_nan(v) for v in value]
    return value


def _print_scenario(args: Args, scenario: str, report, wall: float, options) -> None:
    for row in _episode_rows(report):
        print(f"{scenario} seed {row['seed']}: end {row['end_reason']}, {row['cbvs']} CBVs "
              f"({row['cbv_samples']} samples, {row['cbv_collisions']} collisions), "
              f"route {row['route_completion']:.1f} %, DS {row['driving_score']:.1f}")
    print(f"\n{scenario}: {args.episodes} episodes, policy {args.policy!r}, max_cbvs {args.max_cbvs}, "
          f"seeds {args.seed_offset}..{args.seed_offset + args.episodes - 1} ({wall:.1f} s wall), "
          f"{args.conventions} conventions, 95 % bootstrap intervals over episodes")
    print(format_table(report.metrics, options))
    releases = report.releases
    total = sum(releases.values())
    print(f"CBVs: {total}; " + ", ".join(f"{k} {v} ({100 * v / max(total, 1):.1f} %)"
                                         for k, v in sorted(releases.items())))


def main(args: Args) -> dict[str, float] | dict[str, dict[str, float]]:
    """Run the evaluation; returns the metric means (the keys of :data:`rift_env.metrics.METRIC_KEYS`), or,
    with several scenarios, those means per scenario."""
    from rift_agents.evaluation import report_of
    from rift_agents.scenarios import parse_scenarios

    if args.episodes < 1:
        raise ValueError(f"--episodes must be >= 1, got {args.episodes}")
    scenarios = parse_scenarios(args.scenario)
    options, bootstrap = _options(args)
    if args.threads is not None:
        import torch

        torch.set_num_threads(args.threads)
    builtin = args.policy in BUILTIN_POLICIES
    shared = None if builtin else load_policy(args.policy)
    start = time.time()
    reports, walls = {}, {}
    from rift_agents.collection import make_executor

    with make_executor(_backend(args)):  # Ray: started (or joined) once for every scenario
        for scenario in scenarios:
            reports[scenario], walls[scenario] = run_scenario(args, scenario, shared)
            if not args.quiet:
                _print_scenario(args, scenario, reports[scenario], walls[scenario], options)
    combined = report_of([r for rep in reports.values() for r in rep.records],
                         [e for rep in reports.values() for e in rep.episodes], options, bootstrap,
                         policy=args.policy, releases={k: sum(rep.releases.get(k, 0) for rep in reports.values())
                                                       for k in sorted({k for rep in reports.values()
                                                                        for k in rep.releases})})
    if len(scenarios) > 1 and not args.quiet:
        print(f"\nall {len(scenarios)} scenarios ({len(combined.episodes)} episodes, stratified by scenario):")
        print(format_table(combined.metrics, options))
    quality = open_loop(shared, args.demos) if args.demos is not None else {}
    if quality and not args.quiet:
        print("\nopen loop on " + args.demos + " (top-1 / best-of-G FDE at 8 s, constant-velocity baseline) [m]:")
        for name, q in quality.items():
            print(f"  {name}: {q['samples']} samples, ADE {q['ade']:.2f}, FDE {q['fde']:.2f}, "
                  f"best FDE {q['best_fde']:.2f}, CV ADE {q['cv_ade']:.2f}, CV FDE {q['cv_fde']:.2f}")
    if args.output is not None:
        path = Path(args.output)
        path.parent.mkdir(parents=True, exist_ok=True)
        if len(scenarios) == 1:
            payload = _single_output(args, reports[scenarios[0]].metrics, reports[scenarios[0]])
        else:
            payload = {"args": dataclasses.asdict(args),
                       "scenarios": {name: _single_output(args, r.metrics, r) for name, r in reports.items()}}
        payload["report"] = combined.to_dict(records=False)
        atomic_write_json(path, _none_for_nan(payload), indent=2, allow_nan=False)
    if args.report is not None:
        combined.save(args.report, records=True)
    if args.summary is not None:
        path = Path(args.summary)
        path.parent.mkdir(parents=True, exist_ok=True)
        rows = {name: {**_scenario_row(r.metrics, r, walls[name]),
                       **({"open_loop": quality[name]} if name in quality else {})}
                for name, r in reports.items()}
        atomic_write_json(path, _none_for_nan({
            "policy": args.policy, "episodes_per_scenario": args.episodes, "max_cbvs": args.max_cbvs,
            "conventions": args.conventions, "seeds": [args.seed_offset, args.seed_offset + args.episodes - 1],
            "demos": args.demos, "open_loop_all": quality.get("all"), "scenarios": rows,
            "all": {key: combined.metrics[key].mean for key in METRIC_KEYS}, "wall_s": time.time() - start}),
            indent=2, allow_nan=False)
    if len(scenarios) == 1:
        return reports[scenarios[0]].means
    return {name: r.means for name, r in reports.items()}


if __name__ == "__main__":
    main(parse_args())
