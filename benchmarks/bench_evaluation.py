"""Evaluation throughput: the planner driving the CBVs of whole held-out scenarios, metrics recorded.

Usage::

    python benchmarks/bench_evaluation.py                      # 40 episodes over every scenario, 2 workers
    python benchmarks/bench_evaluation.py --episodes 200       # the protocol's 200 episodes (about 15 min)
    python benchmarks/bench_evaluation.py --concurrency 8 16 32
    python benchmarks/bench_evaluation.py --episodes 200 --no-per-scenario-row   # 16 at once, 1 and 2 groups
    python benchmarks/bench_evaluation.py --horizon 40 --baseline-tree /tmp/before   # against an earlier checkout

Each row is one :func:`rift_agents.evaluation.evaluator.evaluate` of the bundled planner over the same episodes
(seeds 1,000,000 + i cycling through the scenarios, the held-out protocol), with the same workers and
torch threads; only how many scenarios run at once (``concurrent_scenarios``) differs. The baseline
row, ``per scenario``, is the previous implementation: one runner per worker and one planner call per
scenario and step (``concurrent_scenarios=None``, which reproduces the earlier evaluations bit for
bit). The rows run one after another in this process and its workers, in the order given, after one
untimed warm-up episode (imports, compiled kernels); the time includes starting the worker processes
and computing the report's bootstrap intervals. The script prints the machine's load, a markdown table
with the time of each row, its ratio to the baseline and the time that 200 episodes would take at the
same rate, and the main metrics of each row (the rows drive the same episodes, but the planner's
floats depend on its batch, so the rows agree within the intervals, not bit for bit).

With ``--baseline-tree PATH`` each concurrency runs twice, in subprocesses: with the packages of
``PATH`` (e.g. a ``git worktree`` of an earlier commit) and with this tree's, alternating, each after
its own untimed warm-up episode; the table gives both and this tree's speed-up. ``--horizon 40``
forward-simulates every candidate at every CBV step, as the method comparison's evaluations do.
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import torch
import tyro

from rift_agents import PlutoPolicy
from rift_agents.evaluation import BootstrapConfig, evaluate
from rift_agents.planner.model import DEFAULT_PRETRAINED
from rift_env.scenario import SCENARIOS

KEYS = ("CPK", "ORR", "HA", "S-WD", "RP")


@dataclass(frozen=True)
class Args:
    """Evaluation throughput: the planner driving the CBVs of whole held-out scenarios, metrics recorded."""

    episodes: int = 40
    """episodes of each row (seeds 1,000,000 + i cycling through the scenarios)"""
    scenarios: tuple[str, ...] = tuple(sorted(SCENARIOS))
    """the scenarios the episodes cycle through"""
    workers: int = 2
    """env worker processes"""
    threads: int = 2
    """torch threads of the planner (main process)"""
    concurrency: tuple[int, ...] = (16,)
    """concurrent_scenarios of the rows after the baseline"""
    pipeline_groups: tuple[int, ...] = (1, 2)
    """pipeline_groups of the rows after the baseline, each with every concurrency (2: one half of the
    scenarios steps in the workers while the other half is planned)"""
    per_scenario_row: bool = True
    """start with the per-scenario row (the previous implementation) as the baseline; without it
    (--no-per-scenario-row) the first of the other rows is the baseline"""
    traffic_backend: Literal["python", "compiled"] = "compiled"
    """how the envs step the rule-based traffic"""
    resamples: int = 2000
    """bootstrap resamples of each report"""
    pretrained: str = DEFAULT_PRETRAINED
    """the bundled planner ('scenarios' or 'intersection')"""
    horizon: int = 0
    """forward-simulation steps of every candidate at every CBV step (0: metrics only; 40: the method
    comparison's evaluations, which also give the executed return and the transitions)"""
    baseline_tree: str | None = None
    """a checkout (e.g. a ``git worktree`` of an earlier commit) whose packages/ give a baseline row of
    each concurrency, run in a subprocess like this tree's rows"""
    internal_row: int | None = None
    """internal: run one row (this concurrency; 0: per scenario) in this process and print one JSON line"""


def parse_args(argv: list[str] | None = None) -> Args:
    """Command-line arguments from the fields of :class:`Args` (their docstrings are the help)."""
    return tyro.cli(Args, args=argv)


def run(policy: PlutoPolicy, scenarios: list[str], episodes: int, concurrency: int | None,
        args: Args, groups: int = 1) -> tuple[float, object]:
    seeds = range(1_000_000, 1_000_000 + episodes)
    start = time.perf_counter()
    report = evaluate(policy, scenarios, seeds, pairing="cycle", workers=args.workers,
                      env_overrides={"traffic_backend": args.traffic_backend}, concurrent_scenarios=concurrency,
                      bootstrap=BootstrapConfig(resamples=args.resamples), horizon=args.horizon,
                      pipeline_groups=groups)
    return time.perf_counter() - start, report


def run_in_tree(tree: str, concurrency: int | None, argv: list[str]) -> tuple[float, dict]:
    """One row in a subprocess with the packages of ``tree``: (seconds, {"cbv_steps", metric means})."""
    env = {**os.environ, "PYTHONPATH": str(Path(tree).resolve() / "packages")}
    out = subprocess.run([sys.executable, __file__, *argv, "--internal-row", str(concurrency or 0)], env=env,
                         capture_output=True, text=True, check=True)
    line = json.loads(out.stdout.strip().splitlines()[-1])
    return line["seconds"], line


def row_summary(seconds: float, report) -> dict:
    return {"seconds": seconds, "cbv_steps": report.cbv_steps,
            **{k: [report.metrics[k].mean, report.metrics[k].ci_low, report.metrics[k].ci_high] for k in KEYS}}


def compare_trees(args: Args, argv: list[str]) -> None:
    """This tree's rows against ``--baseline-tree``'s, each in a subprocess, alternating."""
    here = str(Path(__file__).resolve().parent.parent)
    print(f"this tree {here} against {args.baseline_tree}; {args.episodes} episodes, {args.workers} workers, "
          f"{args.threads} torch threads, horizon {args.horizon}; load average at the start {os.getloadavg()[0]:.2f}")
    print("\n| scenarios at once | tree | wall [s] | CBV steps | CBV steps/s | this tree / baseline | "
          + " | ".join(KEYS) + " |")
    print("|---|---|---:|---:|---:|---:|" + "---|" * len(KEYS))
    for concurrency in args.concurrency:
        base_s, base = run_in_tree(args.baseline_tree, concurrency, argv)
        this_s, this = run_in_tree(here, concurrency, argv)
        for name, seconds, row in (("baseline", base_s, base), ("this", this_s, this)):
            cells = [f"{row[k][0]:.3g} [{row[k][1]:.3g}, {row[k][2]:.3g}]" for k in KEYS]
            ratio = f"{base_s / this_s:.2f}" if name == "this" else ""
            print(f"| {concurrency} | {name} | {seconds:.1f} | {row['cbv_steps']} | {row['cbv_steps'] / seconds:.1f} | "
                  f"{ratio} | " + " | ".join(cells) + " |", flush=True)
    print(f"\nload average at the end {os.getloadavg()[0]:.2f}")


def main(args: Args, argv: list[str] | None = None) -> None:
    if not args.scenarios:
        raise ValueError("--scenarios needs at least one scenario")
    if args.baseline_tree is not None:
        rest = list(sys.argv[1:] if argv is None else argv)
        for i, a in enumerate(rest):  # the rows' own arguments: all but --baseline-tree PATH
            if a == "--baseline-tree" or a.startswith("--baseline-tree="):
                del rest[i:i + (2 if a == "--baseline-tree" else 1)]
                break
        compare_trees(args, rest)
        return
    torch.set_num_threads(args.threads)
    policy = PlutoPolicy.from_pretrained(args.pretrained)
    if args.internal_row is not None:
        evaluate(policy, list(args.scenarios)[:1], [5], env_overrides={"traffic_backend": args.traffic_backend},
                 bootstrap=BootstrapConfig(resamples=0), horizon=args.horizon)  # warm-up, untimed
        seconds, report = run(policy, list(args.scenarios), args.episodes, args.internal_row or None, args)
        print(json.dumps(row_summary(seconds, report)))
        return
    print(f"machine: {platform.machine()}, {os.cpu_count()} CPU cores, Python {platform.python_version()}, "
          f"torch {torch.__version__}; load average at the start {os.getloadavg()[0]:.2f}")
    print(f"{args.episodes} episodes over {', '.join(args.scenarios)}; {args.workers} workers, {args.threads} torch "
          f"threads, {args.traffic_backend} traffic, planner {args.pretrained!r}")
    scenarios = list(args.scenarios)
    evaluate(policy, scenarios[:1], [5], env_overrides={"traffic_backend": args.traffic_backend},
             bootstrap=BootstrapConfig(resamples=0))  # warm-up, untimed
    rows = [("per scenario (previous)", None, 1)] if args.per_scenario_row else []
    rows += [(f"{c} at once" + (f", {g} groups in turn" if g > 1 else ""), c, g)
             for c in args.concurrency for g in args.pipeline_groups]
    results = []
    for label, concurrency, groups in rows:
        seconds, report = run(policy, scenarios, args.episodes, concurrency, args, groups)
        results.append((label, seconds, report))
        print(f"  {label}: {seconds:.1f} s, {report.cbv_steps} CBV steps", flush=True)
    base = results[0][1]
    print()
    print("| scenarios at once | wall [s] | CBV steps | CBV steps/s | speed-up | 200 episodes at this rate [min] | "
          + " | ".join(KEYS) + " |")
    print("|---|---:|---:|---:|---:|---:|" + "---|" * len(KEYS))
    for label, seconds, report in results:
        cells = [f"{report.metrics[k].mean:.3g} [{report.metrics[k].ci_low:.3g}, {report.metrics[k].ci_high:.3g}]"
                 for k in KEYS]
        print(f"| {label} | {seconds:.1f} | {report.cbv_steps} | {report.cbv_steps / seconds:.1f} | "
              f"{base / seconds:.2f} | {seconds * 200 / args.episodes / 60:.1f} | " + " | ".join(cells) + " |")
    print(f"\nload average at the end {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main(parse_args())
