"""Evaluate a CBV policy: the metrics of SPEC section 13 over seeded episodes of one or more scenarios.

Episode ``i`` of each scenario (``--scenario``: a name, a comma-separated list, or ``mixed`` for the
five built-in ones) runs ``rift_env.parallel_env(scenario=...)`` from seed ``seed_offset + i`` (by
default from 1_000_000, disjoint from training seeds, which start at 0) with every CBV driven by the
chosen policy and the rule-based AV as the system under test. A :class:`rift_env.metrics.MetricsRecorder` is
attached to the env's simulation, so it records every simulation step, also those the env advances
on its own; the table gives the mean and, where it makes sense, the standard deviation of each metric.

Policies (``--policy``):

* ``follow``: :class:`rift_env.ReferenceLineFollower` (IDM speed along the first reference line) at the
  scenario's ``cruise_speed`` (10 m/s on the Intersection, the follower's default);
* ``rule``: the CBVs' rule-based driver. The env hands every CBV to the agent and its actions
  (there is no option to leave a CBV to its IDM/MOBIL driver and the junction's yielding), so this
  is :class:`rift_env.ReferenceLineFollower` as well until the env offers it;
* ``module:attr``: any importable callable from a CBV's observation to its action (a class is
  instantiated without arguments), e.g. ``rift_env.policies:ReferenceLineFollower``.

With ``--demos`` (demonstrations of :mod:`rift_agents.demos`, e.g. held-out episodes) and a planner
policy (an object with a ``policy`` attribute holding a :class:`rift_agents.PlutoPolicy`, such as
:class:`rift_agents.agent.PlannerAgent`), the open-loop figures of the planner on those samples are
added per scenario (top-1 ADE/FDE, best-of-G FDE, and the constant-velocity-along-reference-line-0
baseline). ``--summary`` writes the per-scenario figures as one small JSON file.

Usage::

    python examples/evaluate.py --episodes 10 --policy follow
    python examples/evaluate.py --policy mypkg.policies:MyPolicy --max-cbvs 3 --output outputs/eval.json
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
from typing import Any

import numpy as np
import tyro

import rift_env
from rift_env.io import atomic_write_json
from rift_env.metrics import (
    METRIC_DESCRIPTIONS,
    METRIC_KEYS,
    METRIC_UNITS,
    MetricsRecorder,
    Summary,
    describe,
)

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
    max_cbvs: int = 2
    """at most this many CBVs at a time (2 for evaluation in the paper)"""
    style: str = "normal"
    """reward style of the env, "normal" or "aggressive" (it changes the CBVs' rewards, not the metrics)"""
    metrics_seed: int = 0
    """seed of the subsamples of S-SW, S-WD and A-SW"""
    output: str | None = None
    """optional JSON path for the metrics (mean, std, count) and the per-episode results (with several
    scenarios: one such entry per scenario under "scenarios")"""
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


def format_table(summary: Summary) -> str:
    """The metrics as a plain-text table: metric, mean, std, samples, unit, description."""
    rows = [("metric", "mean", "std", "n", "unit", "definition")]
    for key in METRIC_KEYS:
        std = summary.std[key]
        rows.append((key, _fmt(summary.mean[key]), _fmt(std) if math.isfinite(std) else "-",
                     str(summary.count[key]), METRIC_UNITS[key] or "-", METRIC_DESCRIPTIONS[key]))
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(cell.rjust(w) if 0 < i < 4 else cell.ljust(w) for i, (cell, w) in
                       enumerate(zip(row, widths, strict=True))).rstrip() for row in rows]
    lines.insert(1, "-" * max(len(line) for line in lines))
    return "\n".join(lines)


def _json_floats(values: dict[str, float]) -> dict[str, float | None]:
    return {k: (v if math.isfinite(v) else None) for k, v in values.items()}


def run_scenario(args: Args, scenario: str, policy: Callable[[dict], Any] | None = None) -> dict[str, Any]:
    """Run ``args.episodes`` episodes of ``scenario``; returns the summary (a
    :class:`rift_env.metrics.Summary`), the CBV releases by reason, the per-episode results and the wall
    time [s]. ``policy`` None loads ``args.policy`` for this scenario."""
    env = rift_env.parallel_env(scenario=scenario, max_cbvs=args.max_cbvs, reward_style=args.style)
    if policy is None:
        policy = load_policy(args.policy, env.sim.scenario.cruise_speed)
    recorder = MetricsRecorder()
    detach = recorder.attach(env.sim)
    start = time.time()
    episodes = []
    releases: dict[str, int] = {}  # how CBVs left: route_end (completed), collision, lost, truncated
    try:
        for i in range(args.episodes):
            seed = args.seed_offset + i
            obs, _ = env.reset(seed=seed)
            steps = 0
            while env.agents:
                obs, _, terms, truncs, infos = env.step({agent: policy(obs[agent]) for agent in env.agents})
                steps += 1
                for agent in terms:
                    if terms[agent] or truncs[agent]:
                        reason = infos[agent].get("release_reason", "truncated")
                        releases[reason] = releases.get(reason, 0) + 1
            record = recorder.episodes[-1]
            episode = {"seed": seed, "env_steps": steps, "sim_steps": env.sim.world.step_count,
                       "end_reason": record.end_reason, "cbvs": len(env.sim.world.ever_cbv),
                       "cbv_samples": record.num_samples, "cbv_collisions": record.cbv_collisions,
                       "route_completion": record.route_completion, "driving_score": record.driving_score,
                       "blocked": record.blocked}
            episodes.append(episode)
            if not args.quiet:
                print(f"{scenario} seed {seed}: {episode['sim_steps']} steps, end {record.end_reason}, "
                      f"{episode['cbvs']} CBVs ({record.num_samples} samples, {record.cbv_collisions} collisions), "
                      f"route {record.route_completion:.1f} %, DS {record.driving_score:.1f}")
    finally:
        detach()
        env.close()
    if len(recorder.episodes) != args.episodes:
        raise RuntimeError(f"recorded {len(recorder.episodes)} episodes for {args.episodes} run")
    return {"summary": describe(recorder, np.random.default_rng(args.metrics_seed)), "releases": releases,
            "episodes": episodes, "wall_s": time.time() - start}


def open_loop(policy: Any, demos: str) -> dict[str, dict[str, float]]:
    """Open-loop figures of a planner policy on the demonstrations ``demos``, overall and per scenario
    (:func:`rift_agents.imitation.summarize_quality`).

    Raises:
        ValueError: the policy holds no planner.
    """
    import torch

    from rift_agents import PlutoPolicy
    from rift_agents.demos import load
    from rift_agents.imitation import open_loop_quality, summarize_quality

    planner = getattr(policy, "policy", None)
    if not isinstance(planner, PlutoPolicy):
        raise ValueError("--demos needs a planner policy (an object whose .policy is a rift_agents.PlutoPolicy, "
                         "e.g. rift_agents.agent:PlannerAgent)")
    samples = load(demos)
    with torch.no_grad():
        return summarize_quality(open_loop_quality(planner, samples), samples["scenario"])


def _scenario_row(result: dict[str, Any]) -> dict[str, Any]:
    summary, releases = result["summary"], result["releases"]
    total = sum(releases.values())
    return {"episodes": len(result["episodes"]), "cbvs": total,
            **{key: summary.mean[key] for key in METRIC_KEYS},
            "cbv_collisions": summary.count["CPK"], "cbv_samples": summary.count["ORR"],
            "release_shares": {k: v / max(total, 1) for k, v in sorted(releases.items())},
            "wall_s": result["wall_s"]}


def _single_output(args: Args, result: dict[str, Any]) -> dict[str, Any]:
    summary = result["summary"]
    return {"args": dataclasses.asdict(args), "mean": _json_floats(summary.mean), "std": _json_floats(summary.std),
            "count": summary.count, "cbv_releases": result["releases"], "episodes": result["episodes"]}


def _none_for_nan(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _none_for_nan(v) for k, v in value.items()}
    return value


def main(args: Args) -> dict[str, float] | dict[str, dict[str, float]]:
    """Run the evaluation; returns the metrics (the keys of :data:`rift_env.metrics.METRIC_KEYS`), or,
    with several scenarios, those metrics per scenario."""
    from rift_agents.scenarios import parse_scenarios

    if args.episodes < 1:
        raise ValueError(f"--episodes must be >= 1, got {args.episodes}")
    scenarios = parse_scenarios(args.scenario)
    if args.threads is not None:
        import torch

        torch.set_num_threads(args.threads)
    builtin = args.policy in BUILTIN_POLICIES
    shared = None if builtin else load_policy(args.policy)
    start = time.time()
    results = {}
    for scenario in scenarios:
        result = run_scenario(args, scenario, shared)
        results[scenario] = result
        if not args.quiet:
            print(f"\n{scenario}: {args.episodes} episodes, policy {args.policy!r}, max_cbvs {args.max_cbvs}, "
                  f"seeds {args.seed_offset}..{args.seed_offset + args.episodes - 1} ({result['wall_s']:.1f} s wall)")
            print(format_table(result["summary"]))
            releases = result["releases"]
            total = sum(releases.values())
            print(f"CBVs: {total}; " + ", ".join(f"{k} {v} ({100 * v / max(total, 1):.1f} %)"
                                                 for k, v in sorted(releases.items())))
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
            payload = _single_output(args, results[scenarios[0]])
        else:
            payload = {"args": dataclasses.asdict(args),
                       "scenarios": {name: _single_output(args, r) for name, r in results.items()}}
        atomic_write_json(path, payload, indent=2)
    if args.summary is not None:
        path = Path(args.summary)
        path.parent.mkdir(parents=True, exist_ok=True)
        rows = {name: {**_scenario_row(r), **({"open_loop": quality[name]} if name in quality else {})}
                for name, r in results.items()}
        atomic_write_json(path, _none_for_nan({
            "policy": args.policy, "episodes_per_scenario": args.episodes, "max_cbvs": args.max_cbvs,
            "seeds": [args.seed_offset, args.seed_offset + args.episodes - 1], "demos": args.demos,
            "open_loop_all": quality.get("all"), "scenarios": rows, "wall_s": time.time() - start}),
            indent=2, allow_nan=False)
    if len(scenarios) == 1:
        return results[scenarios[0]]["summary"].mean
    return {name: r["summary"].mean for name, r in results.items()}


if __name__ == "__main__":
    main(parse_args())
