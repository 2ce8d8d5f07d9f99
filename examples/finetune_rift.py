"""Fine-tune the bundled planner's scoring head on every scenario (paper Algorithm 1): the main job.

It starts from the bundled five-scenario planner (``--pretrained intersection``: the Intersection-only
one; ``--checkpoint PATH``: any planner checkpoint).

Usage::

    python examples/finetune_rift.py                       # RIFT, default run on all five scenarios
    python examples/finetune_rift.py --scenario merge      # one scenario (or a list: merge,town)
    python examples/finetune_rift.py --quick               # a small run (smoke test)
    python examples/finetune_rift.py --method grpo --seed 1 --workers 2
    python examples/finetune_rift.py --style aggressive    # RIFT towards the aggressive style
    python examples/finetune_rift.py --resume              # continue after the last finished round
    python examples/finetune_rift.py --backend ray --ray-address auto --workers 32  # on a Ray cluster (docs/ray.md)
    tensorboard --logdir runs/finetune_rift

``--scenario mixed`` (the default) cycles the five built-in scenarios (intersection, roundabout, merge,
highway, town) over the seeds: seed ``k`` runs the ``k % 5``-th, in training and evaluation alike, so
a run is the same for a given seed and worker count. Each round: the old policy (eval mode) drives the
CBVs of training scenarios; at every CBV step all
G = 4 x 12 candidates are forward-simulated for 4 s and their returns become group advantages; the
greedy candidate is executed (PPO, REINFORCE, RTR and RS: one drawn from the policy's softmax, seeded
from ``--seed``). Then the method's objective updates the planner (RIFT: the scoring head alone, dual
clip c = 3, equal weighting) for 16 epochs of minibatches of 256, AdamW lr 1e-4 (x0.9 per round), 3
warm-up epochs then cosine down to 1e-6. Before and after, the planner is evaluated on held-out seeds:
the mean forward-simulation return of the executed candidates, the same return of the fine-tuned
planner's choice on the pre-trained planner's evaluation states (a paired comparison), and the
metrics suite. Writes the fine-tuned checkpoint, ``results.json`` and a figure of the CBV speed and
acceleration distributions before and after.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path
from typing import Literal

import torch
import tyro

from rift_agents.evaluation import comparison_table, paired_difference, verdict_sentence
from rift_agents.finetune import FinetuneConfig, finetune, load_evaluations
from rift_agents.methods import METHODS
from rift_agents.planner.model import DEFAULT_PRETRAINED
from rift_agents.plots import distribution_figure
from rift_agents.rollout import CollectConfig
from rift_agents.scenarios import parse_scenarios
from rift_agents.trainer import TrainConfig
from rift_env.io import atomic_path
from rift_env.metrics import METRIC_KEYS


@dataclass(frozen=True)
class Args:
    method: str = "rift"
    """fine-tuning method: one of rift, grpo, ppo, reinforce, sft, rs, rtr, or a RIFT ablation
    (rift-old-weighting, rift-all-heads, rift-kl, rift-ppo-clip, rift-aggressive), or an adversarial CBV baseline
    (ppo-adv, fppo-rs, frea; docs/adversarial.md)"""
    scenario: str = "mixed"
    """scenario(s) of training and evaluation: a name (intersection, roundabout, merge, highway, town,
    highway-env:ENV_ID), a comma-separated list, or 'mixed' (the five built-in ones, cycled over the seeds)"""
    pretrained: str = DEFAULT_PRETRAINED
    """the bundled planner to fine-tune: "scenarios" (trained on all five scenarios) or "intersection"
    (trained on the Intersection alone)"""
    checkpoint: str | None = None
    """a planner checkpoint file to fine-tune instead of the bundled one"""
    style: str | None = None
    """driving style of the reward model, 'normal' or 'aggressive' (default: the method's)"""
    rounds: int = 6
    """fine-tuning rounds (collection + updates)"""
    steps_per_round: int = 4096
    """CBV steps collected per round (the buffer)"""
    epochs: int = 16
    """update epochs per round"""
    eval_episodes: int = 10
    """held-out evaluation scenarios (seeds 1000000, 1000001, ...)"""
    seed: int = 0
    """training seed (0-9): scenario seeds, torch seed, minibatch order"""
    workers: int = 2
    """env workers of the collection and evaluation (local: worker processes, 1: all in this process; Ray: actors)"""
    backend: Literal["local", "ray"] = "local"
    """where the env workers run: "local" or "ray" (pip install -e '.[ray]'; docs/ray.md); same results"""
    ray_address: str | None = None
    """Ray backend: the cluster to join ("auto": the one started with `ray start --head`); None: a local Ray"""
    traffic_backend: Literal["python", "compiled"] = "python"
    """how the envs step the rule-based traffic: "python" (highway-env's objects, the recorded results) or
    "compiled" (the array core: the same episodes to rounding, faster; docs/performance.md)"""
    threads: int = 2
    """torch CPU threads"""
    concurrent_scenarios: int = 16
    """scenarios run at once in collection and evaluation, their CBVs planned in one call (the results
    depend on it, not on the workers)"""
    quick: bool = False
    """a small run: 1 round of 256 CBV steps, 2 epochs, 2 evaluation episodes"""
    resume: bool = False
    """continue after the last finished round in output_dir"""
    output_dir: str = "outputs/finetune_rift"
    """checkpoints, results JSON and figure"""
    logdir: str = "runs/finetune_rift"
    """TensorBoard log folder"""


def config_of(args: Args) -> FinetuneConfig:
    if args.method not in METHODS:
        raise SystemExit(f"unknown method {args.method!r}; known: {', '.join(METHODS)}")
    try:
        scenarios = parse_scenarios(args.scenario)
    except ValueError as err:
        raise SystemExit(str(err)) from None
    if args.quick:
        args = replace(args, rounds=1, steps_per_round=256, epochs=2, eval_episodes=2, concurrent_scenarios=4)
    collect = CollectConfig(scenarios=scenarios, concurrent_scenarios=args.concurrent_scenarios)
    return FinetuneConfig(method=args.method, style=args.style, rounds=args.rounds, collect=collect,
                          steps_per_round=args.steps_per_round, eval_episodes=args.eval_episodes, seed=args.seed,
                          workers=args.workers, backend=args.backend, ray_address=args.ray_address,
                          traffic_backend=args.traffic_backend, train=TrainConfig(epochs=args.epochs, warmup_epochs=min(3, args.epochs - 1)),
                          output_dir=args.output_dir, logdir=args.logdir, resume=args.resume,
                          pretrained=args.pretrained, checkpoint=args.checkpoint)


def print_comparison(results: dict, evaluations: dict, method: str) -> None:
    """Print the closed-loop metrics before and after with 95 % intervals, the paired difference on the
    same held-out scenarios (the figures of ``results["comparison"]``, recomputed from the reports with
    the same bootstrap seed), and in words which metrics the method changed significantly."""
    before, after = results["before"], results["after"]
    a, b = evaluations["after"].report, evaluations["before"].report
    keys = [k for k in METRIC_KEYS if k in a.metrics and k in b.metrics]
    diff = paired_difference(a, b, keys)
    print(f"\nheld-out evaluation: {len(diff.episodes)} scenarios, the same before and after; 95 % bootstrap "
          "intervals, paired by scenario (* where the difference's interval excludes 0)\n")
    print("\n".join(comparison_table(a, b, diff, (method, "pre-trained"), keys)))
    print("\n" + verdict_sentence(diff, method))
    print(f"\nforward-simulation return (a diagnostic, the training objective): executed "
          f"{before['mean_executed_return']:.3f} -> {after['mean_executed_return']:.3f}"
          + (f", paired {after['paired_return']['before']:.3f} -> {after['paired_return']['after']:.3f}"
             if "paired_return" in after else ""))


def main(args: Args) -> dict:
    torch.set_num_threads(args.threads)
    cfg = config_of(args)
    results = finetune(cfg)
    out = Path(cfg.output_dir)
    if "before" in results and "after" in results:
        evaluations = load_evaluations(out)
        print_comparison(results, evaluations, args.method)
        with atomic_path(out / "distributions.png") as temporary:
            distribution_figure({"pre-trained": evaluations["before"].records,
                                 args.method: evaluations["after"].records}, temporary)
    print(f"wrote {out}/{cfg.method}.pt, results.json and distributions.png ({results['minutes']:.1f} min)")
    return results


if __name__ == "__main__":
    main(tyro.cli(Args))
