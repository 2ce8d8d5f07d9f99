"""Fine-tuning collection of this tree against an earlier checkout, alternating, in subprocesses.

Usage::

    git worktree add /tmp/before <commit>
    python benchmarks/bench_collection.py --baseline-tree /tmp/before            # 2 repeats of 2048 CBV steps
    python benchmarks/bench_collection.py --baseline-tree /tmp/before --pipeline-groups 2

Each repeat runs, for the baseline tree and then this one, a subprocess with that tree's packages on
``PYTHONPATH`` that measures :func:`bench_finetune.collection_rate` of the bundled planner (five-scenario
checkpoint): ``--steps`` CBV steps with ``--workers`` env workers, ``--concurrency`` scenarios at once,
compiled traffic, torch ``--threads`` threads, on a pool that is already running and warmed up (imports,
compiled kernels). Prints each rate and, per tree, the rates of all repeats and their median.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import tyro


@dataclass(frozen=True)
class Args:
    """Fine-tuning collection of this tree against an earlier checkout, alternating, in subprocesses."""

    baseline_tree: str
    """a checkout (e.g. a ``git worktree`` of an earlier commit) whose packages/ are the baseline"""
    steps: int = 2048
    """CBV steps collected per measurement"""
    repeats: int = 2
    """measurements of each tree, alternating"""
    workers: int = 2
    """env worker processes"""
    concurrency: int = 16
    """scenarios at once"""
    threads: int = 2
    """torch threads of the planner"""
    pipeline_groups: int = 1
    """this tree's CollectConfig.pipeline_groups (2: one half of the scenarios steps in the workers while
    the other half is planned); the baseline tree always runs its default"""


def parse_args(argv: list[str] | None = None) -> Args:
    """Command-line arguments from the fields of :class:`Args` (their docstrings are the help)."""
    return tyro.cli(Args, args=argv)


_MEASURE = r"""
import json, sys, torch
sys.path.insert(0, sys.argv[1] + "/benchmarks")
from bench_finetune import collection_rate
from rift_agents import PlutoPolicy
from rift_agents.collection import CollectConfig
steps, workers, concurrency, threads, groups = map(int, sys.argv[2:7])
torch.set_num_threads(threads)
extra = {"pipeline_groups": groups} if groups > 1 else {}
config = CollectConfig(concurrent_scenarios=concurrency, env_overrides={"traffic_backend": "compiled"}, **extra)
rate, _, _ = collection_rate(PlutoPolicy.from_pretrained("scenarios"), steps, workers, config=config)
print(json.dumps({"rate": rate}))
"""


def measure(tree: Path, args: Args, groups: int = 1) -> float:
    """CBV steps/s of one collection with the packages of ``tree`` (``groups``: its pipeline groups)."""
    env = {**os.environ, "PYTHONPATH": str(tree / "packages")}
    out = subprocess.run([sys.executable, "-c", _MEASURE, str(tree), str(args.steps), str(args.workers),
                          str(args.concurrency), str(args.threads), str(groups)], env=env, capture_output=True,
                         text=True, check=True)
    return float(json.loads(out.stdout.strip().splitlines()[-1])["rate"])


def main(args: Args) -> None:
    trees = {"baseline": Path(args.baseline_tree).resolve(), "this": Path(__file__).resolve().parent.parent}
    rates: dict[str, list[float]] = {name: [] for name in trees}
    print(f"{args.steps} CBV steps, {args.workers} workers, {args.concurrency} scenarios at once, "
          f"{args.threads} torch threads, this tree in {args.pipeline_groups} pipeline group(s); "
          f"load average at the start {os.getloadavg()[0]:.2f}")
    for _ in range(args.repeats):
        for name, tree in trees.items():
            rates[name].append(measure(tree, args, args.pipeline_groups if name == "this" else 1))
            print(f"  {name}: {rates[name][-1]:.1f} CBV steps/s", flush=True)
    for name, values in rates.items():
        print(f"{name}: {', '.join(f'{v:.1f}' for v in values)} (median {np.median(values):.1f}) CBV steps/s")
    print(f"this / baseline (medians): {np.median(rates['this']) / np.median(rates['baseline']):.2f}")


if __name__ == "__main__":
    main(parse_args())
