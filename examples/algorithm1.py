"""The paper's Algorithm 1, spelled out: RIFT fine-tuning of the planner's scoring head in one loop.

``examples/finetune_rift.py`` runs the same method through :func:`rift_agents.finetune.finetune`
(resume, logging, evaluation reports, every baseline). This script shows the three stages of each
round with the library's pieces and nothing else:

1. **Closed-loop collection.** The old policy drives every CBV; at each CBV step all ``G`` candidate
   trajectories are forward-simulated for 4 s with the state-wise reward model
   (:func:`rift_agents.collection.collector.collect`).
2. **Group-relative advantages.** Per state, the candidates' returns standardised over the state's
   valid candidates (:func:`rift_agents.targets.advantages.group_advantages`, stored by the collection as
   ``data.advantages``).
3. **Dual-clipped surrogate updates** of the scoring head only (the generator is frozen, so its decoder
   states from the collection are reused: ``policy.score(data.hidden, ...)``), every candidate weighed
   equally (:func:`rift_agents.objectives.group.rift_loss`).

Usage::

    python examples/algorithm1.py                      # 3 rounds of 1024 CBV steps on the Intersection
    python examples/algorithm1.py --rounds 1 --steps 64 --epochs 1 --eval-episodes 2   # a quick look
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import tyro

from rift_agents import PlutoPolicy
from rift_agents.collection import CollectConfig, collect
from rift_agents.evaluation import evaluate
from rift_agents.finetune import evaluation_seeds, training_seeds
from rift_agents.objectives import rift_loss
from rift_agents.targets import group_advantages


@dataclass(frozen=True)
class Args:
    scenario: str = "intersection"
    """the scenario of training and evaluation"""
    rounds: int = 3
    """rounds of collection and updates"""
    steps: int = 1024
    """CBV steps collected per round"""
    epochs: int = 8
    """passes over each round's steps"""
    batch_size: int = 256
    lr: float = 1e-4
    clip_eps: float = 0.2
    """the PPO clip range of the ratio"""
    dual_clip: float = 3.0
    """the dual clip: a negative advantage's term is bounded by ``dual_clip * A``"""
    eval_episodes: int = 10
    """held-out scenarios evaluated before and after (0: none)"""
    workers: int = 2
    concurrent_scenarios: int = 16
    """scenarios run at once in each collection"""
    seed: int = 0


def main(args: Args) -> tuple[PlutoPolicy, dict[str, tuple[float, float]]]:
    """Fine-tune the bundled planner; returns it and, with an evaluation, each main metric before and after."""
    torch.manual_seed(args.seed)
    policy = PlutoPolicy.from_pretrained()
    optimizer = torch.optim.AdamW(policy.scorer.parameters(), lr=args.lr)  # the scoring head only
    config = CollectConfig(scenarios=(args.scenario,), concurrent_scenarios=args.concurrent_scenarios)
    before = evaluate(policy, args.scenario, evaluation_seeds(args.eval_episodes)) if args.eval_episodes else None
    for round_index in range(args.rounds):
        # 1. closed-loop collection with the old policy; every candidate forward-simulated
        data, stats = collect(policy, args.steps, training_seeds(args.seed, round_index), config, workers=args.workers)
        # 2. group-relative advantages over each state's valid candidates (collect stores the same)
        advantages = group_advantages(data.returns, data.candidate_mask)
        logp_old = torch.log_softmax(data.old_logits, dim=1)
        # 3. dual-clipped surrogate updates of the scoring head on the frozen generator's states
        policy.train()
        for _ in range(args.epochs):
            for idx in torch.randperm(len(data)).split(args.batch_size):
                mask = data.candidate_mask[idx]
                logp = torch.log_softmax(policy.score(data.hidden[idx], mask), dim=1)
                loss = rift_loss(logp, logp_old[idx], advantages[idx], mask, clip_eps=args.clip_eps,
                                 dual_clip=args.dual_clip)
                optimizer.zero_grad()
                loss.backward()
                optimizer.step()
        policy.eval()
        print(f"round {round_index + 1}: {stats['cbv_steps']} CBV steps, mean executed return "
              f"{stats['mean_executed_return']:.3f}, last loss {float(loss):.4f}")
    out = {}
    if before is not None:
        after = evaluate(policy, args.scenario, evaluation_seeds(args.eval_episodes))
        for key in ("CPK", "ORR", "HA", "S-WD", "RP"):
            out[key] = (before.metrics[key].mean, after.metrics[key].mean)
            print(f"{key}: {out[key][0]:.3g} -> {out[key][1]:.3g}")
    return policy, out


if __name__ == "__main__":
    main(tyro.cli(Args))
