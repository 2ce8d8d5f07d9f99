"""Updates of the scoring head on collected transitions (SPEC section 12).

Only the scoring head trains (the generator's states are cached in the transitions), with AdamW,
gradient-norm clipping, minibatches that visit every sample once per epoch, warm-up epochs then a
cosine schedule, and a round's starting learning rate decayed by ``lr_decay`` per round.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from rift_agents.losses import rift_loss
from rift_agents.planner.model import PlutoPolicy
from rift_agents.rollout import Transitions


@dataclass(frozen=True)
class TrainConfig:
    """Constants of the fine-tuning updates (SPEC section 12 defaults)."""

    epochs: int = 16
    """Passes over a round's buffer."""
    batch_size: int = 256
    """Minibatch size."""
    lr: float = 1e-4
    """Starting learning rate of the first round."""
    lr_decay: float = 0.9
    """Factor on the starting learning rate per round."""
    min_lr: float = 1e-6
    """Floor of a round's starting learning rate."""
    weight_decay: float = 1e-5
    """AdamW weight decay."""
    max_grad_norm: float = 0.5
    """Gradient-norm clip."""
    warmup_epochs: int = 3
    """Linear warm-up epochs, then cosine decay."""
    clip_eps: float = 0.2
    """PPO clip range."""
    dual_clip: float | None = 3.0
    """Dual-clip constant ``c`` (None: PPO clipping only)."""
    weighting: str = "equal"
    """"equal" or "old" weighting of the candidates."""


def round_lr(config: TrainConfig, round_index: int) -> float:
    return max(config.lr * config.lr_decay ** round_index, config.min_lr)


def schedule(base: float, epoch_progress: float, config: TrainConfig) -> float:
    """Learning rate at a fractional epoch: linear warm-up, then cosine to 0."""
    if epoch_progress < config.warmup_epochs:
        return base * (epoch_progress + 1e-3) / config.warmup_epochs
    rest = (epoch_progress - config.warmup_epochs) / max(config.epochs - config.warmup_epochs, 1e-9)
    return base * 0.5 * (1.0 + math.cos(math.pi * min(rest, 1.0)))


def update_scorer(policy: PlutoPolicy, data: Transitions, optimizer: torch.optim.Optimizer, config: TrainConfig,
                  round_index: int, generator: torch.Generator) -> dict[str, float]:
    """RIFT updates of ``policy.scorer`` on one round's transitions.

    Returns:
        Means over the round: loss, clip fraction, ratio mean/max, learning rate.
    """
    policy.eval()  # the frozen parts run in eval mode; the scoring head has no dropout
    base = round_lr(config, round_index)
    logp_old = torch.log_softmax(data.old_logits, dim=1)
    n = len(data)
    steps_per_epoch = math.ceil(n / config.batch_size)
    log = {"loss": [], "clip_fraction": [], "ratio_mean": [], "ratio_max": [], "lr": []}
    for epoch in range(config.epochs):
        order = torch.randperm(n, generator=generator)
        for k in range(steps_per_epoch):
            idx = order[k * config.batch_size:(k + 1) * config.batch_size]
            lr = schedule(base, epoch + k / steps_per_epoch, config)
            for group in optimizer.param_groups:
                group["lr"] = lr
            batch = data.index(idx)
            logp = torch.log_softmax(policy.score(batch.hidden, batch.candidate_mask), dim=1)
            loss = rift_loss(logp, logp_old[idx], batch.advantages, batch.candidate_mask, clip_eps=config.clip_eps,
                             dual_clip=config.dual_clip, weighting=config.weighting)
            optimizer.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(policy.scorer.parameters(), config.max_grad_norm)
            optimizer.step()
            with torch.no_grad():
                ratio = torch.exp(torch.where(batch.candidate_mask, logp - logp_old[idx], torch.zeros_like(logp)))
                valid = batch.candidate_mask
                clipped = ((ratio - 1.0).abs() > config.clip_eps) & valid
                log["loss"].append(float(loss))
                log["clip_fraction"].append(float(clipped.sum() / valid.sum()))
                log["ratio_mean"].append(float(ratio[valid].mean()))
                log["ratio_max"].append(float(ratio[valid].max()))
                log["lr"].append(lr)
    return {k: (max(v) if k == "ratio_max" else sum(v) / len(v)) for k, v in log.items()}
