"""Imitation pre-training of the Pluto-style planner on simulator demonstrations (SPEC section 11).

Usage::

    python examples/collect_demos.py --episodes 60 --output outputs/demos.npz
    python examples/pretrain_pluto.py --demos outputs/demos.npz --epochs 12
    tensorboard --logdir runs/pretrain

Target candidate from the realised future (nearest reference line at the 8 s endpoint, longitudinal mode
from the endpoint's progress, in bins spanning 8 s at the top speed of the sample's scenario); loss =
smooth-L1 on that candidate + cross-entropy over the candidates. Writes the checkpoint, a JSON
validation report (top-1 ADE/FDE at 8 s, best-of-G FDE, top-1 accuracy, next to a
constant-velocity-along-the-reference-line baseline; over all validation samples and per scenario) and
TensorBoard logs.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
import tyro
from torch.utils.tensorboard import SummaryWriter
from tqdm import tqdm

from rift_agents import PRESETS, PlutoPolicy
from rift_agents.imitation import (
    imitation_loss,
    load_demos,
    make_targets,
    open_loop_quality,
    summarize_quality,
)
from rift_agents.imitation.demos import split_by_episode
from rift_agents.imitation.pretrain import sample_batches, sample_inputs
from rift_env.io import atomic_write_json


@dataclass(frozen=True)
class Args:
    demos: tuple[str, ...] = ("outputs/demos.npz",)
    """demonstration files written by examples/collect_demos.py (concatenated)"""
    preset: str = "default"
    """planner size: 'default' or 'published'"""
    state_dropout: float | None = None
    """probability of hiding each state component while training (None: the preset's)"""
    decoding: str | None = None
    """trajectory decoding: absolute, anchored, path or kinematic (None: the preset's, or --init's)"""
    init: str | None = None
    """start from this planner checkpoint's weights and config (--preset is then ignored; --decoding and
    --state-dropout still override its config): fine-tuning, e.g. through another decoding"""
    epochs: int = 12
    """passes over the training set"""
    batch_size: int = 64
    """samples per update"""
    lr: float = 1e-3
    """peak learning rate (AdamW, cosine decay after one warm-up epoch)"""
    weight_decay: float = 1e-4
    """AdamW weight decay"""
    validation_fraction: float = 0.15
    """share of episodes held out for validation"""
    seed: int = 0
    """seed of the split, the initialisation and the shuffling"""
    line_weight: float = 0.0
    """weight of the auxiliary loss keeping every candidate on its reference line (0: off)"""
    threads: int = 2
    """torch CPU threads"""
    output: str = "outputs/pluto_pretrained.pt"
    """checkpoint path"""
    report: str = "outputs/pretrain_report.json"
    """validation report path"""
    logdir: str = "runs/pretrain"
    """TensorBoard log folder"""


def evaluate(policy: PlutoPolicy, data: dict[str, np.ndarray], batch_size: int) -> dict[str, dict[str, float]]:
    """Open-loop figures over all samples (``"all"``) and per scenario."""
    return summarize_quality(open_loop_quality(policy, data, batch_size), data["scenario"])


def main(args: Args) -> dict:
    torch.manual_seed(args.seed)
    torch.set_num_threads(args.threads)
    rng = np.random.default_rng(args.seed)
    parts = [load_demos(path) for path in args.demos]
    for n, part in enumerate(parts):  # episodes of different files stay distinct
        part["episode"] = part["episode"] + n * 1_000_000
    data = {k: np.concatenate([part[k] for part in parts]) for k in parts[0]}
    train, val = split_by_episode(data, args.validation_fraction, args.seed)
    print(f"train {len(train['episode'])} samples ({len(np.unique(train['episode']))} episodes), "
          f"validation {len(val['episode'])} ({len(np.unique(val['episode']))} episodes)")
    for name in sorted(np.unique(data["scenario"])):
        print(f"  {name}: train {int((train['scenario'] == name).sum())}, validation "
              f"{int((val['scenario'] == name).sum())} samples")
    start_from = PlutoPolicy.load(args.init) if args.init is not None else None
    config = start_from.config if start_from is not None else PRESETS[args.preset]
    if args.state_dropout is not None:
        config = dataclasses.replace(config, state_dropout=args.state_dropout)
    if args.decoding is not None:
        config = dataclasses.replace(config, decoding=args.decoding)
    policy = PlutoPolicy(config)
    if start_from is not None:  # the decoding and the dropout are not parameters: the weights carry over
        policy.load_state_dict(start_from.state_dict())
    optim = torch.optim.AdamW(policy.parameters(), lr=args.lr, weight_decay=args.weight_decay)
    steps_per_epoch = math.ceil(len(train["episode"]) / args.batch_size)
    total = steps_per_epoch * args.epochs

    def lr_at(step: int) -> float:
        if step < steps_per_epoch:
            return args.lr * (step + 1) / steps_per_epoch
        progress = (step - steps_per_epoch) / max(1, total - steps_per_epoch)
        return args.lr * 0.5 * (1 + math.cos(math.pi * progress))

    writer = SummaryWriter(args.logdir)
    start, step = time.time(), 0
    for epoch in range(args.epochs):
        policy.train()
        bar = tqdm(list(sample_batches(train, args.batch_size, rng)), desc=f"epoch {epoch + 1}/{args.epochs}")
        for idx in bar:
            for group in optim.param_groups:
                group["lr"] = lr_at(step)
            batch, future, top_speed = sample_inputs(train, idx, policy)
            out = policy(batch)
            losses = imitation_loss(out, make_targets(batch, future, policy.config.n_lon, top_speed), future, batch,
                                    args.line_weight)
            optim.zero_grad()
            losses["loss"].backward()
            torch.nn.utils.clip_grad_norm_(policy.parameters(), 1.0)
            optim.step()
            for k, v in losses.items():
                writer.add_scalar(f"losses/{k}", v.item(), step)
            writer.add_scalar("charts/learning_rate", lr_at(step), step)
            bar.set_postfix(loss=f"{losses['loss'].item():.3f}")
            step += 1
        metrics = evaluate(policy, val, 256)
        for k, v in metrics["all"].items():
            if k != "samples":
                writer.add_scalar(f"validation/{k}", v, epoch)
        for name, figures in metrics.items():
            if name != "all":
                writer.add_scalar(f"validation_fde/{name}", figures["fde"], epoch)
        print(f"epoch {epoch + 1}: " + ", ".join(f"{k} {v:.3f}" for k, v in metrics["all"].items() if k != "samples"))
    writer.close()
    elapsed = time.time() - start
    final = evaluate(policy, val, 256)
    report = {"args": asdict(args), "train_samples": int(len(train["episode"])),
              "validation_samples": int(len(val["episode"])), "minutes": elapsed / 60,
              "parameters": sum(p.numel() for p in policy.parameters()), "validation": final["all"],
              "validation_by_scenario": {k: v for k, v in final.items() if k != "all"},
              "train_samples_by_scenario": {str(k): int((train["scenario"] == k).sum())
                                            for k in np.unique(train["scenario"])}}
    Path(args.output).parent.mkdir(parents=True, exist_ok=True)
    policy.save(args.output, extra={"report": report})
    Path(args.report).parent.mkdir(parents=True, exist_ok=True)
    atomic_write_json(args.report, report, indent=2)
    print(json.dumps(report["validation"], indent=2))
    print(f"wrote {args.output} and {args.report} ({elapsed / 60:.1f} min)")
    return report


if __name__ == "__main__":
    main(tyro.cli(Args))
