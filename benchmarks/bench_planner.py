"""Planner inference latency on CPU: one CBV and a batch of 32, with 1 and 2 threads, and its size.

Usage::

    python benchmarks/bench_planner.py            # default size (and the published one with --published)
    python benchmarks/bench_planner.py --batch-sizes 1 2 4 8 16 32 64   # cost per CBV by batch size

Observations are real ones from ``rift_env.parallel_env()`` (seeded); each figure is the median of
``--calls`` timed forward passes after 5 warm-up passes, without gradients, in eval mode. Collation
(numpy -> tensors) is timed separately. Target (issue): one CBV under 10 ms on one core at the
default size.
"""

from __future__ import annotations

import statistics
import time
from dataclasses import dataclass

import torch
import tyro

import rift_env
from rift_agents import PRESETS, PlutoPolicy, collate


@dataclass(frozen=True)
class Args:
    """Planner inference latency on CPU: one CBV and a batch of 32, with 1 and 2 threads, and its size."""

    calls: int = 50
    """timed forward passes per figure (the batch of 32: a fifth of them, at least 5)"""
    seed: int = 0
    """seed of the env episodes the observations come from"""
    published: bool = False
    """also time the published size"""
    batch_sizes: tuple[int, ...] | None = None
    """instead: the bundled planner's time per call and per CBV at these batch sizes"""


def parse_args(argv: list[str] | None = None) -> Args:
    """Command-line arguments from the fields of :class:`Args` (their docstrings are the help)."""
    return tyro.cli(Args, args=argv)


def observations(n: int, seed: int) -> list[dict]:
    env = rift_env.parallel_env()
    out, episode = [], 0
    policy = rift_env.ReferenceLineFollower()
    while len(out) < n:
        obs, _ = env.reset(seed=seed + episode)
        while env.agents and len(out) < n:
            out += [obs[a] for a in env.agents]
            obs, *_ = env.step({a: policy(obs[a]) for a in env.agents})
        episode += 1
    return out[:n]


def median_ms(fn, calls: int) -> float:
    for _ in range(5):
        fn()
    times = []
    for _ in range(calls):
        start = time.perf_counter()
        fn()
        times.append((time.perf_counter() - start) * 1000)
    return statistics.median(times)


def main(args: Args) -> None:
    if args.batch_sizes is not None and not args.batch_sizes:
        raise ValueError("--batch-sizes needs at least one batch size")
    if args.batch_sizes:
        by_batch_size(args)
        return
    obs = observations(32, args.seed)
    presets = ["default"] + (["published"] if args.published else [])
    print("| size | parameters | threads | 1 CBV [ms] | batch of 32 [ms] | per CBV in the batch [ms] | collate 1 [ms] |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    for name in presets:
        torch.manual_seed(0)
        policy = PlutoPolicy(PRESETS[name]).eval()
        params = sum(p.numel() for p in policy.parameters())
        one, batch = collate(obs[0], policy.config), collate(obs, policy.config)
        for threads in (1, 2):
            torch.set_num_threads(threads)
            with torch.no_grad():
                t1 = median_ms(lambda p=policy, b=one: p(b), args.calls)
                t32 = median_ms(lambda p=policy, b=batch: p(b), max(5, args.calls // 5))
            tc = median_ms(lambda c=policy.config: collate(obs[0], c), args.calls)
            print(f"| {name} | {params:,} | {threads} | {t1:.2f} | {t32:.1f} | {t32 / 32:.2f} | {tc:.2f} |")


def by_batch_size(args: Args) -> None:
    """The bundled planner at each batch size, 1 and 2 threads (what a collection or an evaluation with
    several scenarios at once gains: its batches hold about 1.5 CBVs per scenario)."""
    policy = PlutoPolicy.from_pretrained().eval()
    obs = observations(max(args.batch_sizes), args.seed)
    print("| threads | batch | per call [ms] | per CBV [ms] |")
    print("|---:|---:|---:|---:|")
    for threads in (1, 2):
        torch.set_num_threads(threads)
        for size in args.batch_sizes:
            batch = collate(obs[:size], policy.config)
            with torch.inference_mode():
                ms = median_ms(lambda b=batch: policy(b), max(5, args.calls // max(1, size // 8)))
            print(f"| {threads} | {size} | {ms:.2f} | {ms / size:.2f} |")


if __name__ == "__main__":
    main(parse_args())
