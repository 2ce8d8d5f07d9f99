"""Fine-tuning throughput: collection with 1 and 2 env workers and with several scenarios at once, and
update rounds with and without the frozen-feature cache.

Usage::

    python benchmarks/bench_finetune.py                  # 1024 collection steps per setting
    python benchmarks/bench_finetune.py --steps 256      # quicker

Collection (the bundled planner drives the CBVs; every CBV step forward-simulates all 48 candidates
for 40 steps and steps the env) is timed on the same training seeds with ``workers=1`` (in this
process) and ``workers=2`` (two env worker processes, one batched planner call per step in this
process), each on a pool of runners that is already running, as in a fine-tuning run; with one
scenario per worker (``concurrent_scenarios=None``, the previous implementation) and then with
``--concurrency`` scenarios at once (the default: one planner call for the CBVs of all of them). Updates are 16 epochs of minibatches of 256 with the RIFT loss on the collected steps:
with the cache (the scoring head reads the decoder states stored at collection) and without it
(the frozen generator runs on the stored observations every minibatch). A round of ``--round-steps``
CBV steps is then estimated from the measured rates (both scale linearly with the steps). Every
figure comes from this run; ratios compare settings measured in the same run.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Literal

import torch
import tyro

from rift_agents import PlutoPolicy
from rift_agents.collection import DEFAULT_CONCURRENT_SCENARIOS, CollectConfig, RunnerPool, collect
from rift_agents.finetune import training_seeds
from rift_agents.methods import MethodConfig
from rift_agents.planner.model import DEFAULT_PRETRAINED
from rift_agents.update import TrainConfig, trainable_parameters, update


@dataclass(frozen=True)
class Args:
    """Fine-tuning throughput: collection with 1 and 2 env workers and with several scenarios at once, and
    update rounds with and without the frozen-feature cache."""

    steps: int = 1024
    """CBV steps collected per setting"""
    round_steps: int = 4096
    """CBV steps of the estimated round"""
    epochs: int = 16
    """epochs of each timed update"""
    threads: int = 2
    """torch threads"""
    pretrained: str = DEFAULT_PRETRAINED
    """the bundled planner ('scenarios' or 'intersection')"""
    concurrency: int = DEFAULT_CONCURRENT_SCENARIOS
    """scenarios at once of the last collection rows"""
    traffic_backend: Literal["python", "compiled"] = "python"
    """how the envs step the rule-based traffic"""


def parse_args(argv: list[str] | None = None) -> Args:
    """Command-line arguments from the fields of :class:`Args` (their docstrings are the help)."""
    return tyro.cli(Args, args=argv)


def collection_rate(policy: PlutoPolicy, steps: int, workers: int, store: bool = False,
                    config: CollectConfig | None = None):
    """CBV steps/s on a pool that is already running (as in a fine-tuning run), and the pool's start time."""
    config = config or CollectConfig()
    start = time.perf_counter()
    pool = RunnerPool(config.runner_config(False), workers=workers)
    collect(policy, 16, training_seeds(9, 1), config, workers=workers, pool=pool)  # warm-up: imports, kernels
    started = time.perf_counter() - start
    try:
        start = time.perf_counter()
        data, _ = collect(policy, steps, training_seeds(9, 0), config, workers=workers, store_observations=store,
                          pool=pool)
        seconds = time.perf_counter() - start
    finally:
        pool.close()
    return steps / seconds, data, started


def update_seconds(policy: PlutoPolicy, data, cache: bool, epochs: int) -> float:
    fresh = PlutoPolicy(policy.config)
    fresh.load_state_dict(policy.state_dict())
    method = MethodConfig()
    optimizer = torch.optim.AdamW(trainable_parameters(fresh, method, None), lr=1e-4)
    cfg = TrainConfig(epochs=epochs, cache_features=cache)
    start = time.perf_counter()
    update(fresh, data, optimizer, cfg, method, 0, torch.Generator().manual_seed(0))
    return time.perf_counter() - start


def main(args: Args) -> None:
    torch.set_num_threads(args.threads)
    policy = PlutoPolicy.from_pretrained(args.pretrained)
    env = {"traffic_backend": args.traffic_backend}
    previous = CollectConfig(concurrent_scenarios=None, env_overrides=env)
    rate_1, data, _ = collection_rate(policy, args.steps, 1, store=True, config=previous)
    rate_2, _, started = collection_rate(policy, args.steps, 2, config=previous)
    batched = CollectConfig(concurrent_scenarios=args.concurrency, env_overrides=env)
    rate_c1, _, _ = collection_rate(policy, args.steps, 1, config=batched)
    rate_c2, _, _ = collection_rate(policy, args.steps, 2, config=batched)
    print(f"collection, {args.steps} CBV steps (inference + forward simulation of 48 candidates + env; "
          f"{args.traffic_backend} traffic):")
    print(f"  1 worker (in process), 1 scenario at once:  {rate_1:7.1f} CBV steps/s")
    print(f"  2 worker processes, 1 scenario each:        {rate_2:7.1f} CBV steps/s   ratio 2/1 workers {rate_2 / rate_1:.2f}x")
    print(f"  1 worker, {args.concurrency} scenarios at once:          {rate_c1:7.1f} CBV steps/s   "
          f"ratio to 1 at once {rate_c1 / rate_1:.2f}x")
    print(f"  2 worker processes, {args.concurrency} scenarios at once: {rate_c2:7.1f} CBV steps/s   "
          f"ratio to 1 scenario per worker {rate_c2 / rate_2:.2f}x")
    print(f"  (starting the 2 worker processes, once per run: {started:.1f} s)")

    cached = update_seconds(policy, data, True, args.epochs)
    uncached = update_seconds(policy, data, False, args.epochs)
    scale = args.round_steps / args.steps
    print(f"update, {args.epochs} epochs of batch 256 on {args.steps} steps:")
    print(f"  with the frozen-feature cache:    {cached:7.2f} s")
    print(f"  without (generator every batch):  {uncached:7.2f} s   ratio without/with {uncached / cached:.1f}x")
    collect_round = args.round_steps / rate_c2  # the default: several scenarios at once
    print(f"estimated round of {args.round_steps} CBV steps with 2 workers, {args.concurrency} scenarios at once "
          "and the cache: "
          f"{collect_round:.0f} s collection + {cached * scale:.0f} s updates = {collect_round + cached * scale:.0f} s "
          f"(without the cache: {collect_round + uncached * scale:.0f} s)")


if __name__ == "__main__":
    main(parse_args())
