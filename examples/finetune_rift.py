"""RIFT fine-tuning of the bundled planner's scoring head on RIFT-Intersection (paper Algorithm 1).

Usage::

    python examples/finetune_rift.py            # default run
    python examples/finetune_rift.py --quick    # a few minutes: 1 small round, 2 evaluation episodes
    tensorboard --logdir runs/finetune_rift

Each round: the old policy (eval mode) drives the CBVs of training scenarios; at every CBV step all
G = 4 x 12 candidates are forward-simulated for 4 s and their returns become group advantages
(z-scores over the valid candidates); the greedy candidate is executed. Then the scoring head alone
is updated with the RIFT loss (dual clip c = 3, equal weighting) for 16 epochs of minibatches of 256,
AdamW lr 1e-4 (x0.9 per round), 3 warm-up epochs then cosine. Before and after, the planner is
evaluated on held-out seeds: the mean forward-simulation return of the executed candidates and the
metrics suite. Writes the fine-tuned checkpoint, a JSON of the results and a figure of the CBV speed
and acceleration distributions before and after.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
import torch
import tyro
from torch.utils.tensorboard import SummaryWriter
from tqdm import tqdm

from rift_agents import PlutoPolicy
from rift_agents.rollout import CollectConfig, collect
from rift_agents.trainer import TrainConfig, update_scorer
from rift_env.metrics import METRIC_KEYS, MetricsRecorder, describe

EVAL_SEED_OFFSET = 1_000_000


@dataclass(frozen=True)
class Args:
    rounds: int = 3
    """fine-tuning rounds (collection + updates)"""
    steps_per_round: int = 4096
    """CBV steps collected per round (the buffer)"""
    eval_episodes: int = 10
    """held-out evaluation scenarios (seeds 1000000, 1000001, ...)"""
    style: str = "normal"
    """driving style of the reward model: 'normal' or 'aggressive'"""
    seed: int = 0
    """training seeds are seed * 100000 + i; also seeds torch"""
    threads: int = 2
    """torch CPU threads"""
    quick: bool = False
    """a small run: 1 round of 256 CBV steps, 4 epochs, 2 evaluation episodes"""
    output_dir: str = "outputs/finetune_rift"
    """checkpoint, results JSON and figure"""
    logdir: str = "runs/finetune_rift"
    """TensorBoard log folder"""


def evaluate(policy: PlutoPolicy, episodes: int, style: str) -> tuple[dict, MetricsRecorder]:
    recorder = MetricsRecorder()
    data, stats = collect(policy, 0, [EVAL_SEED_OFFSET + i for i in range(episodes)],
                          CollectConfig(max_cbvs=2, reward_style=style), recorder=recorder, whole_episodes=True)
    summary = describe(recorder, np.random.default_rng(0))
    return {"mean_executed_return": stats["mean_executed_return"], "cbv_steps": stats["cbv_steps"],
            "metrics": summary.mean, "metrics_std": summary.std}, recorder


def figure(before: MetricsRecorder, after: MetricsRecorder, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.5))
    for rec, label in ((before, "pre-trained"), (after, "RIFT")):
        speed = np.concatenate([e.speed for e in rec.episodes]) if rec.episodes else np.zeros(0)
        acc = np.concatenate([e.acceleration for e in rec.episodes]) if rec.episodes else np.zeros(0)
        axes[0].hist(speed, bins=40, range=(0, 20), density=True, histtype="step", label=label)
        axes[1].hist(acc, bins=40, range=(-6, 6), density=True, histtype="step", label=label)
    axes[0].set_xlabel("CBV speed [m/s]")
    axes[1].set_xlabel("CBV longitudinal acceleration [m/s²]")
    for ax in axes:
        ax.set_ylabel("density")
        ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(args: Args) -> dict:
    if args.quick:
        args = replace(args, rounds=1, steps_per_round=256, eval_episodes=2)
    train_cfg = TrainConfig(epochs=4 if args.quick else 16)
    torch.manual_seed(args.seed)
    torch.set_num_threads(args.threads)
    out_dir = Path(args.output_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    start = time.time()

    policy = PlutoPolicy.from_pretrained()
    for p in policy.generator.parameters():  # only the scoring head trains
        p.requires_grad_(False)
    before, rec_before = evaluate(policy, args.eval_episodes, args.style)
    print(f"pre-trained: mean executed forward-simulation return {before['mean_executed_return']:.3f}")

    optimizer = torch.optim.AdamW(policy.scorer.parameters(), lr=train_cfg.lr, weight_decay=train_cfg.weight_decay)
    generator = torch.Generator().manual_seed(args.seed)
    writer = SummaryWriter(args.logdir)
    seeds = [args.seed * 100_000 + i for i in range(100_000)]
    used = 0
    history = []
    for round_index in range(args.rounds):
        with tqdm(total=args.steps_per_round, desc=f"round {round_index + 1}/{args.rounds} collect") as bar:
            data, stats = collect(policy, args.steps_per_round, seeds[used:], CollectConfig(reward_style=args.style),
                                  progress=bar)
        used += stats["episodes"]
        log = update_scorer(policy, data, optimizer, train_cfg, round_index, generator)
        record = {"round": round_index + 1, **stats, **log,
                  "mean_advantage_abs": float(data.advantages[data.candidate_mask].abs().mean()),
                  "mean_return": float(data.returns[data.candidate_mask].mean())}
        history.append(record)
        for key, value in record.items():
            if isinstance(value, float):
                group = "losses" if key == "loss" else "charts"
                writer.add_scalar(f"{group}/{key}", value, round_index)
        print(f"round {round_index + 1}: " + ", ".join(f"{k} {v:.4g}" for k, v in record.items()
                                                       if isinstance(v, float)))
        policy.save(out_dir / f"round_{round_index + 1}.pt", extra={"round": round_index + 1})
    writer.close()

    after, rec_after = evaluate(policy, args.eval_episodes, args.style)
    print(f"\n{'metric':8s} {'pre-trained':>12s} {'RIFT':>12s}")
    print(f"{'return':8s} {before['mean_executed_return']:12.3f} {after['mean_executed_return']:12.3f}")
    for key in METRIC_KEYS:
        print(f"{key:8s} {before['metrics'][key]:12.4g} {after['metrics'][key]:12.4g}")
    policy.save(out_dir / "rift.pt", extra={"args": asdict(args)})
    figure(rec_before, rec_after, out_dir / "distributions.png")
    results = {"args": asdict(args), "train": asdict(train_cfg), "before": before, "after": after, "rounds": history,
               "minutes": (time.time() - start) / 60}
    (out_dir / "results.json").write_text(json.dumps(results, indent=2, default=float))
    print(f"wrote {out_dir}/rift.pt, results.json and distributions.png ({results['minutes']:.1f} min)")
    return results


if __name__ == "__main__":
    main(tyro.cli(Args))
