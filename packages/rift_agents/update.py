"""Updates of the planner on one round's transitions, for every method (SPEC section 12).

:func:`prepare_targets` turns a round's :class:`~rift_agents.collection.transitions.Transitions` into what the method's
objective needs (old log-probabilities, the pre-trained policy's log-probabilities, GAE advantages
and value targets, returns-to-go, teacher labels); :func:`update` then runs ``epochs`` passes of
shuffled minibatches with AdamW, gradient-norm clipping, warm-up epochs then a cosine schedule down to
``min_lr`` (never below it within a round), and a round's starting learning rate decayed by ``lr_decay``
per round.

Only the scoring head trains unless the method trains the generator too: then the planner runs on
the stored observations each minibatch; otherwise the cached decoder states are reused for all
epochs. The frozen parts always run in eval mode, so the ratios start at exactly 1.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Iterator
from dataclasses import dataclass
from typing import cast

import torch
from torch import nn

from rift_agents.adversarial import FeasibilityValue, check_av_context, fit_feasibility
from rift_agents.collection.transitions import Transitions
from rift_agents.methods import MethodConfig
from rift_agents.objectives.registry import objective
from rift_agents.planner.model import PlutoPolicy, ScoringHead
from rift_agents.planner.value import ValueHead
from rift_agents.targets.round_targets import prepare_targets
from rift_env.validation import check_int, check_range, store_field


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
    """Floor of the learning rate: of a round's starting one and of every step's within the round (the
    paper's minimum LR)."""
    weight_decay: float = 1e-5
    """AdamW weight decay."""
    max_grad_norm: float = 0.5
    """Gradient-norm clip."""
    warmup_epochs: int | None = None
    """Linear warm-up epochs, then cosine decay; None: ``min(3, epochs - 1)`` (3 of the default 16, and
    at least one epoch of cosine decay in a shorter run)."""
    cache_features: bool = True
    """Reuse the decoder states cached at collection when the generator is frozen (False: run the
    frozen generator on the stored observations every minibatch; for benchmarks)."""

    def __post_init__(self) -> None:
        set_ = functools.partial(store_field, self)
        set_("epochs", check_int("epochs", self.epochs, 1))
        set_("batch_size", check_int("batch_size", self.batch_size, 1))
        set_("lr", check_range("lr", self.lr, 0.0, low_open=True))
        set_("lr_decay", check_range("lr_decay", self.lr_decay, 0.0, 1.0, low_open=True))
        set_("min_lr", check_range("min_lr", self.min_lr, 0.0))
        set_("weight_decay", check_range("weight_decay", self.weight_decay, 0.0))
        set_("max_grad_norm", check_range("max_grad_norm", self.max_grad_norm, 0.0, low_open=True))
        if self.warmup_epochs is not None:
            set_("warmup_epochs", check_int("warmup_epochs", self.warmup_epochs, 0, self.epochs))

    @property
    def warmup(self) -> int:
        """The warm-up epochs in effect: ``warmup_epochs``, or ``min(3, epochs - 1)`` when it is None."""
        return min(3, self.epochs - 1) if self.warmup_epochs is None else self.warmup_epochs


def round_lr(config: TrainConfig, round_index: int) -> float:
    """Starting learning rate of round ``round_index`` (0-based): ``lr * lr_decay ** round_index``, at
    least ``min_lr``."""
    return max(config.lr * config.lr_decay ** round_index, config.min_lr)


def schedule(base: float, epoch_progress: float, config: TrainConfig) -> float:
    """Learning rate at a fractional epoch: linear warm-up to ``base``, then cosine from ``base`` to
    ``config.min_lr``; never below ``min_lr`` (the paper's floor of 1e-6, also within a round)."""
    floor = min(config.min_lr, base)
    warmup = config.warmup
    if epoch_progress < warmup:
        return max(base * (epoch_progress + 1e-3) / warmup, floor)
    rest = (epoch_progress - warmup) / max(config.epochs - warmup, 1e-9)
    return floor + (base - floor) * 0.5 * (1.0 + math.cos(math.pi * min(rest, 1.0)))


def trainable_parameters(policy: PlutoPolicy, method: MethodConfig, value_head: ValueHead | None) -> list[nn.Parameter]:
    """The parameters a method trains; the others are frozen (``requires_grad`` False)."""
    for p in policy.generator.parameters():
        p.requires_grad_(method.train_generator)
    params = list(policy.scorer.parameters()) + (list(policy.generator.parameters()) if method.train_generator else [])
    if method.uses_value_head:
        if value_head is None:
            raise ValueError(f"objective {method.objective!r} needs a value head")
        params += list(value_head.parameters())
    return params


def _minibatches(n: int, config: TrainConfig, generator: torch.Generator) -> Iterator[tuple[int, int, torch.Tensor]]:
    steps = math.ceil(n / config.batch_size)
    for epoch in range(config.epochs):
        order = torch.randperm(n, generator=generator)
        for k in range(steps):
            yield epoch, k, order[k * config.batch_size:(k + 1) * config.batch_size]


def update(policy: PlutoPolicy, data: Transitions, optimizer: torch.optim.Optimizer, config: TrainConfig,
           method: MethodConfig, round_index: int, generator: torch.Generator, value_head: ValueHead | None = None,
           reference: ScoringHead | None = None, progress=None,
           feasibility: FeasibilityValue | None = None) -> dict[str, float]:
    """``config.epochs`` passes of ``method``'s objective over one round's transitions.

    Args:
        policy: the planner being fine-tuned.
        data: the round's transitions.
        optimizer: over :func:`trainable_parameters` (its learning rate is set here each step).
        config: the update constants.
        method: the fine-tuning method (its objective and options).
        round_index: the round (0-based; sets the round's starting learning rate, :func:`round_lr`).
        generator: the torch generator of the minibatch order.
        value_head: for PPO and RTR.
        reference: the pre-trained scoring head (GRPO, KL).
        progress: an optional tqdm bar, advanced per minibatch.
        feasibility: the AV feasibility value of FPPO-RS and FREA; None fits one on ``data``
            (:func:`rift_agents.adversarial.fit_feasibility`, its statistics join the log).

    Returns:
        Means over the round of the loss and the statistics of :func:`objective` (``ratio_max``: the
        maximum), the learning rate and the gradient norm; ``clip_fraction_max`` and
        ``dual_clip_fraction_max``: the largest of those fractions in any minibatch.
    """
    if (method.train_generator or not config.cache_features) and data.observations is None:
        raise ValueError("training the generator, or updates without the feature cache, need transitions "
                         "collected with store_observations=True")
    policy.eval()  # the frozen parts run in eval mode; the scoring head has no dropout
    fit_stats: dict[str, float] = {}
    if method.adversarial is not None:
        check_av_context(data)
    if method.uses_feasibility and feasibility is None:
        assert method.adversarial is not None  # uses_feasibility implies it
        assert data.av_features is not None and data.av_next_features is not None and data.av_gap is not None
        feasibility, fit_stats = fit_feasibility(data.av_features, data.av_next_features, data.av_gap, data.done,
                                                 method.adversarial.feasibility)
    targets = prepare_targets(data, method, value_head, reference, feasibility)
    params = [p for group in optimizer.param_groups for p in group["params"]]
    base = round_lr(config, round_index)
    steps_per_epoch = math.ceil(len(data) / config.batch_size)
    sums: dict[str, float] = {}
    ratio_max, count = 0.0, 0
    maxima = {"clip_fraction": 0.0, "dual_clip_fraction": 0.0}
    for epoch, k, idx in _minibatches(len(data), config, generator):
        lr = schedule(base, epoch + k / steps_per_epoch, config)
        for group in optimizer.param_groups:
            group["lr"] = lr
        batch, batch_targets = data.index(idx), targets.index(idx)
        if method.train_generator:
            out = policy(batch.observations)
            logits, hidden = out.logits, out.hidden
        elif not config.cache_features:
            with torch.no_grad():
                hidden = policy.generator(batch.observations)[0]
            logits = policy.score(hidden, batch.candidate_mask)
        else:
            logits, hidden = policy.score(batch.hidden, batch.candidate_mask), batch.hidden
        values = cast(ValueHead, value_head)(hidden.detach(), batch.candidate_mask) if method.uses_value_head else None
        loss, stats = objective(method, logits, values, batch, batch_targets)
        optimizer.zero_grad()
        loss.backward()
        grad_norm = torch.nn.utils.clip_grad_norm_(params, config.max_grad_norm)
        optimizer.step()
        stats = {"loss": loss.detach(), "grad_norm": grad_norm, **{k: v.detach() for k, v in stats.items()}}
        for key, value in stats.items():
            if key != "ratio_max":
                sums[key] = sums.get(key, 0.0) + float(value)
        ratio_max = max(ratio_max, float(stats["ratio_max"]))
        for key in maxima:
            maxima[key] = max(maxima[key], float(stats[key]))
        sums["lr"] = sums.get("lr", 0.0) + lr
        count += 1
        if progress is not None:
            progress.update(1)
    log = {key: value / max(count, 1) for key, value in sums.items()}
    log["ratio_max"] = ratio_max
    log.update({f"{key}_max": value for key, value in maxima.items()})
    log.update({**fit_stats, **targets.stats})
    return log

