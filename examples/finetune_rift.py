"""Fine-tune the bundled planner's scoring head on every scenario (paper Algorithm 1): the main job.

It starts from the bundled five-scenario planner (``--pretrained intersection``: the Intersection-only
one; ``--checkpoint PATH``: any planner checkpoint). Its options are the fields of
:class:`rift_agents.finetune.FinetuneConfig` (nested: ``--train.*`` the updates, ``--collect.*`` the
collection), with the main job's values as defaults (:data:`MAIN_JOB`), plus ``--threads`` and
``--quick``.

Usage::

    python examples/finetune_rift.py                       # RIFT, default run on all five scenarios
    python examples/finetune_rift.py --collect.scenarios merge        # one scenario (or several: merge town)
    python examples/finetune_rift.py --quick               # a small run (smoke test)
    python examples/finetune_rift.py --method grpo --seed 1 --workers 2
    python examples/finetune_rift.py --style aggressive    # RIFT towards the aggressive style
    python examples/finetune_rift.py --resume              # continue after the last finished round
    python examples/finetune_rift.py --train.epochs 8 --rounds 3
    python examples/finetune_rift.py --backend ray --ray-address auto --workers 32  # on a Ray cluster (docs/ray.md)
    tensorboard --logdir runs/finetune_rift

``--collect.scenarios mixed`` (the default) cycles the five built-in scenarios (intersection,
roundabout, merge, highway, town) over the seeds: seed ``k`` runs the ``k % 5``-th, in training and
evaluation alike, so a run is the same for a given seed and worker count. Each round: the old policy
(eval mode) drives the CBVs of training scenarios; at every CBV step all G = 4 x 12 candidates are
forward-simulated for 4 s and their returns become group advantages; the greedy candidate is executed
(PPO, REINFORCE, RTR and RS: one drawn from the policy's softmax, seeded from ``--seed``). Then the
method's objective updates the planner (RIFT: the scoring head alone, dual clip c = 3, equal
weighting) for 16 epochs of minibatches of 256, AdamW lr 1e-4 (x0.9 per round), 3 warm-up epochs then
cosine down to 1e-6. Before and after, the planner is evaluated on held-out seeds: the mean
forward-simulation return of the executed candidates, the same return of the fine-tuned planner's
choice on the pre-trained planner's evaluation states (a paired comparison), and the metrics suite.
Writes the fine-tuned checkpoint, ``results.json`` and a figure of the CBV speed and acceleration
distributions before and after. ``examples/algorithm1.py`` spells the same method out with the bare
pieces (collection, group advantages, dual-clipped surrogate).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path
from typing import Annotated

import torch
import tyro

from rift_agents.collection import CollectConfig
from rift_agents.evaluation import comparison_table, paired_difference, verdict_sentence
from rift_agents.evaluation.plots import distribution_figure
from rift_agents.finetune import FinetuneConfig, FinetuneRun, load_evaluations, run_pool
from rift_agents.scenarios import MIXED
from rift_agents.update import TrainConfig
from rift_env.io import atomic_path
from rift_env.metrics import METRIC_KEYS

MAIN_JOB = FinetuneConfig(rounds=6, steps_per_round=4096, eval_episodes=10, workers=2,
                          collect=CollectConfig(scenarios=(MIXED,), concurrent_scenarios=16))
"""The main job: RIFT, 6 rounds of 4096 CBV steps on the five scenarios, 10 held-out evaluation
scenarios, 2 env workers, 16 scenarios at once."""
QUICK = replace(MAIN_JOB, rounds=1, steps_per_round=256, eval_episodes=2, train=TrainConfig(epochs=2),
                collect=replace(MAIN_JOB.collect, concurrent_scenarios=4))
"""``--quick``: 1 round of 256 CBV steps, 2 epochs, 2 evaluation episodes."""


@dataclass(frozen=True)
class Args:
    run: Annotated[FinetuneConfig, tyro.conf.arg(name="")] = MAIN_JOB
    """the fine-tuning run (defaults: the main job)"""
    threads: int = 2
    """torch CPU threads"""
    quick: bool = False
    """a small run: 1 round of 256 CBV steps, 2 epochs, 2 evaluation episodes (the other options as given)"""


def parse_args(argv: list[str] | None = None) -> Args:
    """The options of ``argv`` (None: the command line); with ``--quick`` the defaults are :data:`QUICK`."""
    import sys

    argv = sys.argv[1:] if argv is None else list(argv)
    quick = "--quick" in argv
    return tyro.cli(Args, args=argv, default=Args(run=QUICK, quick=True) if quick else None)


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
    cfg = args.run
    with run_pool(cfg) as pool:  # env workers that serve the whole run (Ray); None: each stage starts its own
        run = FinetuneRun(cfg, pool=pool)  # the planner (or the state to resume), the evaluation before
        for round_index in run.rounds_left:
            data, stats = run.collect(round_index)  # Algorithm 1, lines 3-8: closed loop, G candidates simulated
            log = run.update(round_index, data)  # lines 9-12: targets, then the method's objective, 16 epochs
            run.end_round(round_index, data, stats, log)  # history, round_N.pt, the run state to resume from
        results = run.finish()  # the evaluation after, <method>.pt, results.json
    out = Path(cfg.output_dir)
    if "before" in results and "after" in results:
        evaluations = load_evaluations(out)
        print_comparison(results, evaluations, cfg.method)
        with atomic_path(out / "distributions.png") as temporary:
            distribution_figure({"pre-trained": evaluations["before"].records,
                                 cfg.method: evaluations["after"].records}, temporary)
    print(f"wrote {out}/{cfg.method}.pt, results.json and distributions.png ({results['minutes']:.1f} min)")
    return results


if __name__ == "__main__":
    main(parse_args())
