"""What the Ray backend costs next to the local process pool (docs/ray.md).

Measures, on this machine, in one run:

* the fixed costs: starting a local Ray instance (``ray.init``), starting ``W`` runner actors
  (first call answered: process start and ``import rift_env``) next to starting ``W`` local
  ``spawn`` worker processes, and one lock-step round trip to every runner (a call that does no
  work), the per-step overhead of each backend;
* with ``--episodes N`` (default 20): :func:`rift_agents.evaluation.evaluator.evaluate` of ``N`` Intersection
  scenarios with the bundled planner driving the CBVs (greedy, metrics recorded), ``W`` workers, on
  the local pool and on the local Ray instance, alternating, ``--repeats`` times; the reports must be
  identical.

Usage::

    OMP_NUM_THREADS=1 python benchmarks/bench_backends.py                   # about 4 minutes on 2 cores
    OMP_NUM_THREADS=1 python benchmarks/bench_backends.py --episodes 0      # fixed costs only
    python benchmarks/bench_backends.py --address auto                      # Ray: a running cluster

Prints the load average before and after, and a markdown table. Needs Ray (``pip install -e '.[ray]'``).
"""

from __future__ import annotations

import os
import statistics
import time
from dataclasses import dataclass

import tyro


@dataclass(frozen=True)
class Args:
    episodes: int = 20
    """evaluation scenarios per backend and repeat (0: the fixed costs only)"""
    workers: int = 2
    """env workers of each backend"""
    repeats: int = 1
    """evaluations per backend, alternating local and Ray"""
    round_trips: int = 200
    """lock-step round trips timed per backend"""
    address: str | None = None
    """Ray cluster to join ("auto"); None: a local Ray instance with ``workers`` CPUs"""
    threads: int = 1
    """torch threads of the planner"""
    pretrained: str = "default"
    """the bundled planner that drives the CBVs ("default", "scenarios" or "intersection")"""


def _round_trip(pool, workers: int, count: int) -> float:
    """Mean seconds of one call to every runner that does no work (``episode_records`` of no episode)."""
    payloads = {w: () for w in range(workers)}
    pool.call("episode_records", payloads)
    start = time.perf_counter()
    for _ in range(count):
        pool.call("episode_records", payloads)
    return (time.perf_counter() - start) / count


def main(args: Args) -> list[tuple[str, str, float]]:
    import ray
    import torch

    from rift_agents import PlutoPolicy
    from rift_agents.agent import PlannerAgent
    from rift_agents.collection import BackendConfig, RunnerConfig, make_executor
    from rift_agents.evaluation import BootstrapConfig, evaluate, evaluation_seeds

    torch.set_num_threads(args.threads)
    print(f"load average at start {os.getloadavg()}, {os.cpu_count()} CPUs")
    rows: list[tuple[str, str, float]] = []
    local = BackendConfig("local", workers=args.workers)
    remote = BackendConfig("ray", workers=args.workers, address=args.address,
                           num_cpus=None if args.address else args.workers)
    start = time.perf_counter()
    ray_executor = make_executor(remote)
    rows.append(("Ray: ray.init (start or join)", "s", time.perf_counter() - start))
    try:
        for name, executor in (("local pool", make_executor(local)), ("Ray", ray_executor)):
            start = time.perf_counter()
            pool = executor.runner_pool(RunnerConfig())
            pool.call("episode_records", {w: () for w in range(args.workers)})  # every runner is up
            rows.append((f"{name}: start {args.workers} runners", "s", time.perf_counter() - start))
            rows.append((f"{name}: lock-step round trip to {args.workers} runners", "ms",
                         1e3 * _round_trip(pool, args.workers, args.round_trips)))
            pool.close()
        if args.episodes > 0:
            planner = PlannerAgent(PlutoPolicy.from_pretrained(args.pretrained))
            seeds = evaluation_seeds(args.episodes)
            walls: dict[str, list[float]] = {"local pool": [], "Ray": []}
            reports = {}
            for _ in range(args.repeats):
                for name, config in (("local pool", local), ("Ray", remote)):
                    start = time.perf_counter()
                    reports[name] = evaluate(planner, "intersection", seeds, backend=config,
                                             bootstrap=BootstrapConfig(resamples=0))
                    walls[name].append(time.perf_counter() - start)
                    print(f"{name}: {walls[name][-1]:.1f} s ({reports[name].cbv_steps} CBV steps)")
            if reports["local pool"].to_dict() != reports["Ray"].to_dict():
                raise SystemExit("the local pool and Ray gave different reports")
            steps = reports["Ray"].cbv_steps
            for name, values in walls.items():
                rows.append((f"{name}: evaluate {args.episodes} scenarios, planner, {args.workers} workers "
                             f"({steps} CBV steps; median of {len(values)})", "s", statistics.median(values)))
    finally:
        ray_executor.close()
    print(f"load average at end {os.getloadavg()}; Ray {ray.__version__}")
    print("\n| what | unit | value |\n|---|---|---|")
    for what, unit, value in rows:
        print(f"| {what} | {unit} | {value:.3g} |")
    return rows


if __name__ == "__main__":
    main(tyro.cli(Args))
