"""Updates of the planner on one round's transitions, for every method (SPEC section 12).

:func:`prepare_targets` turns a round's :class:`~rift_agents.rollout.Transitions` into what the method's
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

import math
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import cast

import numpy as np
import torch
from torch import nn

from rift_agents.adversarial import FeasibilityValue, adversarial_targets, check_av_context, fit_feasibility
from rift_agents.losses import (
    clip_fractions,
    entropy,
    grpo_loss,
    kl_to_reference,
    ppo_loss,
    reinforce_loss,
    rift_loss,
    rtr_loss,
    sft_loss,
    speed_shaping,
)
from rift_agents.methods import MethodConfig
from rift_agents.planner.model import PlutoPolicy, ScoringHead
from rift_agents.returns import discounted_returns, gae, sparse_reward, successor_index, teacher_labels
from rift_agents.rollout import Transitions, mean_candidate_state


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
    warmup_epochs: int = 3
    """Linear warm-up epochs, then cosine decay."""
    cache_features: bool = True
    """Reuse the decoder states cached at collection when the generator is frozen (False: run the
    frozen generator on the stored observations every minibatch; for benchmarks)."""


def round_lr(config: TrainConfig, round_index: int) -> float:
    """Starting learning rate of round ``round_index`` (0-based): ``lr * lr_decay ** round_index``, at
    least ``min_lr``."""
    return max(config.lr * config.lr_decay ** round_index, config.min_lr)


def schedule(base: float, epoch_progress: float, config: TrainConfig) -> float:
    """Learning rate at a fractional epoch: linear warm-up to ``base``, then cosine from ``base`` to
    ``config.min_lr``; never below ``min_lr`` (the paper's floor of 1e-6, also within a round)."""
    floor = min(config.min_lr, base)
    if epoch_progress < config.warmup_epochs:
        return max(base * (epoch_progress + 1e-3) / config.warmup_epochs, floor)
    rest = (epoch_progress - config.warmup_epochs) / max(config.epochs - config.warmup_epochs, 1e-9)
    return floor + (base - floor) * 0.5 * (1.0 + math.cos(math.pi * min(rest, 1.0)))


class ValueHead(nn.Module):
    """State value from the planner's decoder states (mean over the valid candidates), an MLP."""

    def __init__(self, dim: int, hidden: tuple[int, ...] = (256, 256)) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        for width in hidden:
            layers += [nn.Linear(dim, width), nn.ReLU()]
            dim = width
        self.mlp = nn.Sequential(*layers, nn.Linear(dim, 1))

    def forward(self, hidden: torch.Tensor, candidate_mask: torch.Tensor) -> torch.Tensor:
        """``(B, R, M, D)``, ``(B, R*M)`` -> ``(B,)``."""
        return self.of_state(mean_candidate_state(hidden, candidate_mask))

    def of_state(self, pooled: torch.Tensor) -> torch.Tensor:
        """``(B, D)`` mean decoder states (:func:`~rift_agents.rollout.mean_candidate_state`) -> ``(B,)``."""
        return self.mlp(pooled).squeeze(-1)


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


@dataclass
class RoundTargets:
    """Per-sample targets of one round, computed once before the epochs (``None`` where unused)."""

    logp_old: torch.Tensor
    """``(N, G)`` log-probabilities of the collecting policy."""
    logp_ref: torch.Tensor | None = None
    """``(N, G)`` the pre-trained policy's (GRPO, KL)."""
    action_advantages: torch.Tensor | None = None
    """``(N,)`` GAE advantages of the executed candidate (PPO, RTR)."""
    value_targets: torch.Tensor | None = None
    """``(N,)`` value targets (PPO, RTR)."""
    action_returns: torch.Tensor | None = None
    """``(N,)`` discounted return-to-go of the executed candidate (REINFORCE, RS)."""
    labels: torch.Tensor | None = None
    """``(N,)`` teacher labels (SFT, RTR)."""
    stats: dict[str, float] = field(default_factory=dict)
    """Statistics of the round's targets (the adversarial methods' rewards), logged with the update."""

    def index(self, idx) -> RoundTargets:
        """Rows ``idx`` of every per-sample target (the statistics stay as they are)."""
        return RoundTargets(**{k: v if k == "stats" or v is None else v[idx] for k, v in vars(self).items()})


def _executed_speed(data: Transitions) -> np.ndarray:
    return data.candidate_speed.gather(1, data.executed[:, None]).squeeze(1).numpy()


@torch.no_grad()
def prepare_targets(data: Transitions, method: MethodConfig, value_head: ValueHead | None = None,
                    reference: ScoringHead | None = None, feasibility: FeasibilityValue | None = None) -> RoundTargets:
    """What ``method``'s objective needs from one round's transitions.

    * PPO: GAE (``gamma``, ``gae_lambda``) of the env's dense reward with the value head's estimates
      (a truncated life bootstraps with the value of the state after its last row,
      :attr:`~rift_agents.rollout.Transitions.bootstrap_state`); with an adversarial reward
      (``ppo-adv``, ``fppo-rs``, ``frea``) the advantages of
      :func:`rift_agents.adversarial.adversarial_targets` (``feasibility``: the AV feasibility value
      of FPPO-RS and FREA);
    * RTR: the same on the sparse reward, plus the SFT labels;
    * REINFORCE: discounted return-to-go of the dense reward; RS: of the sparse reward plus the
      speed shaping of the executed candidate;
    * SFT: labels from :func:`~rift_agents.returns.teacher_labels`;
    * GRPO and KL: the reference scoring head's log-probabilities (the generator is frozen, so its
      cached states are the reference's too).
    """
    targets = RoundTargets(logp_old=torch.log_softmax(data.old_logits, dim=1))
    successor = successor_index(data.track.numpy())
    terminated = data.terminated.numpy()
    sparse = sparse_reward(data.collision.numpy(), data.offroad.numpy(), method.collision_penalty,
                           method.offroad_penalty)
    if method.uses_value_head:
        rewards = data.env_reward.numpy() if method.objective == "ppo" else sparse
        values = cast(ValueHead, value_head)(data.hidden, data.candidate_mask).numpy()  # given for PPO and RTR
        next_values = np.full(len(data), np.nan)
        if bool(data.bootstrap.any()):
            next_values[data.bootstrap.numpy()] = cast(ValueHead, value_head).of_state(
                data.bootstrap_state[data.bootstrap]).numpy()
        if method.adversarial is not None:
            adv, value_targets, targets.stats = adversarial_targets(data, method.adversarial, values, next_values,
                                                                    method.gamma, method.gae_lambda, feasibility)
        else:
            adv, value_targets = gae(rewards, values, successor, terminated, method.gamma, method.gae_lambda,
                                     next_values)
        targets.action_advantages = torch.as_tensor(adv, dtype=torch.float32)
        targets.value_targets = torch.as_tensor(value_targets, dtype=torch.float32)
    if method.uses_teacher and not bool(torch.all(torch.isfinite(data.teacher_speed))):
        raise ValueError(f"method with objective {method.objective!r} needs the rule-based teacher's speeds; "
                         "these transitions were collected without them (CollectConfig(record_teacher=False))")
    if method.objective in ("reinforce", "rs"):
        if method.objective == "reinforce":
            rewards = data.env_reward.numpy()
        else:
            shaping = speed_shaping(data.teacher_speed, torch.as_tensor(_executed_speed(data)),
                                    method.rs_shaping_weight).numpy()
            rewards = sparse + shaping
        targets.action_returns = torch.as_tensor(discounted_returns(rewards, successor, method.gamma),
                                                 dtype=torch.float32)
    if method.objective in ("sft", "rtr"):
        m = data.hidden.shape[2]
        labels = teacher_labels(data.old_logits.numpy(), data.candidate_speed.numpy(), data.teacher_speed.numpy(), m)
        targets.labels = torch.as_tensor(labels, dtype=torch.long)
    if method.uses_reference:
        if reference is None:
            raise ValueError(f"method with objective {method.objective!r} and kl_beta {method.kl_beta} needs the "
                             "pre-trained scoring head as reference")
        targets.logp_ref = torch.log_softmax(reference(data.hidden, data.candidate_mask), dim=1)
    return targets


@dataclass(frozen=True)
class LossInputs:
    """What an objective reads on one minibatch: the method, the trainable scores ``logits`` ``(B, G)``
    and their log-softmax ``logp``, the value head's ``values`` ``(B,)`` (None without one), the
    minibatch and its round targets."""

    method: MethodConfig
    logits: torch.Tensor
    logp: torch.Tensor
    values: torch.Tensor | None
    batch: Transitions
    targets: RoundTargets


def _group_kl(x: LossInputs) -> torch.Tensor | None:
    t = x.targets
    return kl_to_reference(x.logp, t.logp_ref, x.batch.candidate_mask) if t.logp_ref is not None else None


def _rift(x: LossInputs) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    m, b, kl = x.method, x.batch, _group_kl(x)
    loss = rift_loss(x.logp, x.targets.logp_old, b.advantages, b.candidate_mask, clip_eps=m.clip_eps,
                     dual_clip=m.dual_clip, weighting=m.weighting)
    if m.kl_beta > 0:
        loss = loss + m.kl_beta * cast(torch.Tensor, kl)  # kl_beta > 0: prepare_targets set logp_ref
    return loss, ({} if kl is None else {"kl_to_pretrained": kl})


def _grpo(x: LossInputs) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    m, b, kl = x.method, x.batch, _group_kl(x)
    loss = grpo_loss(x.logp, x.targets.logp_old, b.advantages, cast(torch.Tensor, x.targets.logp_ref),
                     b.candidate_mask,
                     clip_eps=m.clip_eps, beta=m.kl_beta, weighting=m.weighting)
    return loss, ({} if kl is None else {"kl_to_pretrained": kl})


def _ppo_terms(x: LossInputs) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    m, b, t = x.method, x.batch, x.targets
    # prepare_targets set the advantages and value targets, and update() the values, of PPO and RTR
    assert t.action_advantages is not None and t.value_targets is not None and x.values is not None
    loss = ppo_loss(x.logp, b.behaviour_logp, b.executed, t.action_advantages, x.values, t.value_targets,
                    clip_eps=m.clip_eps, value_coef=m.value_coef, entropy_coef=m.entropy_coef,
                    normalize_advantages=m.normalizes_advantages)
    return loss, {"value_loss": torch.nn.functional.mse_loss(x.values, t.value_targets)}


def _rtr(x: LossInputs) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    ppo, stats = _ppo_terms(x)
    return rtr_loss(ppo, sft_loss(x.logits, cast(torch.Tensor, x.targets.labels)), x.method.rtr_ppo_weight), stats


def _reinforce(x: LossInputs) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    b = x.batch  # importance-weighted by the behaviour log-probability of the executed candidate
    return reinforce_loss(x.logp, b.executed, cast(torch.Tensor, x.targets.action_returns), b.behaviour_logp), {}


def _sft(x: LossInputs) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    return sft_loss(x.logits, cast(torch.Tensor, x.targets.labels)), {}


@dataclass(frozen=True)
class Objective:
    """One entry of :data:`LOSSES`: the loss of a minibatch with its extra statistics, and whether it
    weighs every valid candidate (group-relative) or the executed one."""

    loss: Callable[[LossInputs], tuple[torch.Tensor, dict[str, torch.Tensor]]]
    group: bool


LOSSES: Mapping[str, Objective] = MappingProxyType({
    "rift": Objective(_rift, group=True),
    "grpo": Objective(_grpo, group=True),
    "ppo": Objective(_ppo_terms, group=False),
    "rtr": Objective(_rtr, group=False),
    "reinforce": Objective(_reinforce, group=False),
    "rs": Objective(_reinforce, group=False),
    "sft": Objective(_sft, group=False),
})
"""The objectives of :data:`rift_agents.methods.OBJECTIVES` by name (:attr:`MethodConfig.objective`)."""


def _ratios(x: LossInputs, group: bool) -> tuple[torch.Tensor, torch.Tensor]:
    """The log-ratios new / old of what the objective weighs and the advantages they multiply: every
    valid candidate against the old policy (group objectives), or the executed one against its
    behaviour log-probability."""
    b, t = x.batch, x.targets
    if group:
        mask = b.candidate_mask
        return torch.where(mask, x.logp - t.logp_old, torch.zeros_like(x.logp))[mask], b.advantages[mask]
    log_ratio = x.logp.gather(1, b.executed[:, None]).squeeze(1) - b.behaviour_logp
    if t.action_advantages is not None:  # PPO, RTR: normalised as in ppo_loss
        advantages = t.action_advantages
        if advantages.numel() > 1 and x.method.normalizes_advantages:
            advantages = (advantages - advantages.mean()) / (advantages.std(unbiased=False) + 1e-8)
    elif t.action_returns is not None:  # REINFORCE, RS: the baselined return
        advantages = t.action_returns - t.action_returns.mean()
    else:
        advantages = torch.zeros_like(log_ratio)
    return log_ratio, advantages


def objective(method: MethodConfig, logits: torch.Tensor, values: torch.Tensor | None, batch: Transitions,
              targets: RoundTargets) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """The method's loss on a minibatch (:data:`LOSSES`) and the statistics to log (ratios over the
    candidates that the objective weighs: all valid ones for RIFT/GRPO, the executed one otherwise,
    against its behaviour log-probability): ratio mean and maximum, ``clip_fraction`` and
    ``dual_clip_fraction`` (:func:`~rift_agents.losses.clip_fractions`, with the method's dual clip ``c``
    or, without one, the default ``c = 3``: whether it would bind), approximate KL to the old policy."""
    spec = LOSSES[method.objective]
    x = LossInputs(method, logits, torch.log_softmax(logits, dim=1), values, batch, targets)
    stats: dict[str, torch.Tensor] = {"entropy": entropy(x.logp)}
    loss, extra = spec.loss(x)
    stats.update(extra)
    if not spec.group and targets.labels is not None:
        stats["teacher_accuracy"] = (logits.argmax(dim=1) == targets.labels).float().mean()
    log_ratio, ratio_advantages = _ratios(x, spec.group)
    ratio = log_ratio.exp()
    stats["ratio_mean"] = ratio.mean()
    stats["ratio_max"] = ratio.max()
    stats["clip_fraction"], stats["dual_clip_fraction"] = clip_fractions(ratio, ratio_advantages, method.clip_eps,
                                                                         method.dual_clip)
    stats["approx_kl_old"] = ((ratio - 1.0) - log_ratio).mean()
    return loss, stats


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

