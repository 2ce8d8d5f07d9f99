"""How long a pool of env worker processes takes to start: ``spawn`` against the ``forkserver`` default.

Usage::

    python benchmarks/bench_worker_start.py                 # 2 workers, 3 pools per start method
    python benchmarks/bench_worker_start.py --workers 4 --pools 5

Each pool is a :class:`rift_agents.collection.RunnerPool` of ``--workers`` processes, timed from its
construction until every worker has answered a ``configure`` (so it holds its runners), then closed.
The pools of one start method run one after another in this process: with ``forkserver`` the first
one also starts the server that imports the env once (:func:`rift_agents.collection.runners.worker_context`),
the later ones fork from it. The script prints the machine's load and one line per pool.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from typing import Literal

import tyro

from rift_agents.collection import RunnerConfig, RunnerPool


@dataclass(frozen=True)
class Args:
    """How long a pool of env worker processes takes to start."""

    workers: int = 2
    """worker processes per pool"""
    pools: int = 3
    """pools started one after another per start method"""
    methods: tuple[Literal["spawn", "forkserver"], ...] = ("spawn", "forkserver")
    """the start methods, in this order"""


def parse_args(argv: list[str] | None = None) -> Args:
    """Command-line arguments from the fields of :class:`Args` (their docstrings are the help)."""
    return tyro.cli(Args, args=argv)


def start_seconds(workers: int, method: str) -> float:
    """Seconds from constructing a pool until all its workers hold their runners."""
    config = RunnerConfig()
    seeds = [[w] for w in range(workers)]
    start = time.perf_counter()
    pool = RunnerPool(config, seeds, workers=workers, start_method=method)
    try:
        pool.configure(config, seeds)
        return time.perf_counter() - start
    finally:
        pool.close()


def main(args: Args) -> dict[str, list[float]]:
    print(f"load average at start: {os.getloadavg()[0]:.2f}, {os.cpu_count()} CPUs")
    results = {}
    for method in args.methods:
        results[method] = [start_seconds(args.workers, method) for _ in range(args.pools)]
        print(f"{method:>10}: " + ", ".join(f"{s:.2f} s" for s in results[method]), flush=True)
    print(f"load average at end: {os.getloadavg()[0]:.2f}")
    return results


if __name__ == "__main__":
    main(parse_args())
