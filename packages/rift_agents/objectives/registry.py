"""One signature for every fine-tuning objective, and the registry :data:`LOSSES` by name.

``LOSSES[name](inputs, method) -> LossOutput``: ``inputs`` (:class:`LossInputs`) holds a minibatch's
trainable scores, the value head's estimates, the minibatch and its round targets; ``method`` the
method's constants (:class:`~rift_agents.methods.MethodConfig`). :func:`objective` adds the statistics
logged with every update (ratios, clip fractions, approximate KL).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import cast

import torch

from rift_agents.collection.transitions import Transitions
from rift_agents.methods import MethodConfig
from rift_agents.objectives.group import clip_fractions, grpo_loss, kl_to_reference, rift_loss
from rift_agents.objectives.single import entropy, ppo_loss, reinforce_loss, rtr_loss, sft_loss
from rift_agents.targets.round_targets import RoundTargets


@dataclass(frozen=True)
class LossInputs:
    """What an objective reads on one minibatch.

    Attributes:
        logits: ``(B, G)`` the trainable scores of the candidates.
        logp: ``(B, G)`` their log-softmax.
        values: ``(B,)`` the value head's estimates (None for methods without one).
        batch: the minibatch of transitions.
        targets: its rows of the round's targets (:func:`~rift_agents.targets.round_targets.prepare_targets`).
    """

    logits: torch.Tensor
    logp: torch.Tensor
    values: torch.Tensor | None
    batch: Transitions
    targets: RoundTargets


@dataclass(frozen=True)
class LossOutput:
    """An objective's value on a minibatch.

    Attributes:
        loss: the scalar to minimise.
        stats: further scalars to log (e.g. ``kl_to_pretrained``, ``value_loss``).
        group: True when the objective weighs every valid candidate of a state (group-relative: RIFT,
            GRPO), False when it weighs the executed candidate (its ratio statistics follow that).
    """

    loss: torch.Tensor
    stats: Mapping[str, torch.Tensor]
    group: bool


Loss = Callable[[LossInputs, MethodConfig], LossOutput]
"""The one signature of every entry of :data:`LOSSES`."""


def _group_kl(x: LossInputs) -> torch.Tensor | None:
    t = x.targets
    return kl_to_reference(x.logp, t.logp_ref, x.batch.candidate_mask) if t.logp_ref is not None else None


def rift(x: LossInputs, m: MethodConfig) -> LossOutput:
    """RIFT: the dual-clipped group surrogate (:func:`~rift_agents.objectives.group.rift_loss`), plus
    ``kl_beta`` times the KL to the pre-trained scores where the method sets it."""
    b, kl = x.batch, _group_kl(x)
    loss = rift_loss(x.logp, x.targets.logp_old, b.advantages, b.candidate_mask, clip_eps=m.clip_eps,
                     dual_clip=m.dual_clip, weighting=m.weighting)
    if m.kl_beta > 0:
        loss = loss + m.kl_beta * cast(torch.Tensor, kl)  # kl_beta > 0: prepare_targets set logp_ref
    return LossOutput(loss, {} if kl is None else {"kl_to_pretrained": kl}, group=True)


def grpo(x: LossInputs, m: MethodConfig) -> LossOutput:
    """GRPO: the clipped group surrogate with its KL penalty (:func:`~rift_agents.objectives.group.grpo_loss`)."""
    b, kl = x.batch, _group_kl(x)
    loss = grpo_loss(x.logp, x.targets.logp_old, b.advantages, cast(torch.Tensor, x.targets.logp_ref),
                     b.candidate_mask, clip_eps=m.clip_eps, beta=m.kl_beta, weighting=m.weighting)
    return LossOutput(loss, {} if kl is None else {"kl_to_pretrained": kl}, group=True)


def ppo(x: LossInputs, m: MethodConfig) -> LossOutput:
    """PPO on the executed candidate with the value head (:func:`~rift_agents.objectives.single.ppo_loss`)."""
    b, t = x.batch, x.targets
    # prepare_targets set the advantages and value targets, and update() the values, of PPO and RTR
    assert t.action_advantages is not None and t.value_targets is not None and x.values is not None
    loss = ppo_loss(x.logp, b.behaviour_logp, b.executed, t.action_advantages, x.values, t.value_targets,
                    clip_eps=m.clip_eps, value_coef=m.value_coef, entropy_coef=m.entropy_coef,
                    normalize_advantages=m.normalizes_advantages)
    return LossOutput(loss, {"value_loss": torch.nn.functional.mse_loss(x.values, t.value_targets)}, group=False)


def rtr(x: LossInputs, m: MethodConfig) -> LossOutput:
    """RTR: PPO on the sparse reward mixed with the SFT loss (:func:`~rift_agents.objectives.single.rtr_loss`)."""
    out = ppo(x, m)
    loss = rtr_loss(out.loss, sft_loss(x.logits, cast(torch.Tensor, x.targets.labels)), m.rtr_ppo_weight)
    return LossOutput(loss, out.stats, group=False)


def reinforce(x: LossInputs, m: MethodConfig) -> LossOutput:
    """REINFORCE (and RS, on its shaped sparse reward): the baselined return of the executed candidate,
    importance-weighted by its behaviour log-probability (:func:`~rift_agents.objectives.single.reinforce_loss`)."""
    b = x.batch
    loss = reinforce_loss(x.logp, b.executed, cast(torch.Tensor, x.targets.action_returns), b.behaviour_logp)
    return LossOutput(loss, {}, group=False)


def sft(x: LossInputs, m: MethodConfig) -> LossOutput:
    """SFT: cross-entropy to the rule-based teacher's labels (:func:`~rift_agents.objectives.single.sft_loss`)."""
    return LossOutput(sft_loss(x.logits, cast(torch.Tensor, x.targets.labels)), {}, group=False)


LOSSES: Mapping[str, Loss] = MappingProxyType({
    "rift": rift,
    "grpo": grpo,
    "ppo": ppo,
    "rtr": rtr,
    "reinforce": reinforce,
    "rs": reinforce,
    "sft": sft,
})
"""The objectives of :data:`rift_agents.methods.OBJECTIVES` by name (:attr:`MethodConfig.objective`)."""


def _ratios(x: LossInputs, method: MethodConfig, group: bool) -> tuple[torch.Tensor, torch.Tensor]:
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
        if advantages.numel() > 1 and method.normalizes_advantages:
            advantages = (advantages - advantages.mean()) / (advantages.std(unbiased=False) + 1e-8)
    elif t.action_returns is not None:  # REINFORCE, RS: the baselined return
        advantages = t.action_returns - t.action_returns.mean()
    else:
        advantages = torch.zeros_like(log_ratio)
    return log_ratio, advantages


def objective(method: MethodConfig, logits: torch.Tensor, values: torch.Tensor | None, batch: Transitions,
              targets: RoundTargets) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """The method's loss on a minibatch (:data:`LOSSES`) and the statistics to log.

    The statistics: the entropy of the scores, the loss's own (:attr:`LossOutput.stats`), the teacher
    accuracy where there are labels, and the ratios over the candidates that the objective weighs (all
    valid ones for RIFT/GRPO, the executed one otherwise, against its behaviour log-probability): ratio
    mean and maximum, ``clip_fraction`` and ``dual_clip_fraction``
    (:func:`~rift_agents.objectives.group.clip_fractions`, with the method's dual clip ``c`` or, without
    one, the default ``c = 3``: whether it would bind), approximate KL to the old policy.
    """
    x = LossInputs(logits, torch.log_softmax(logits, dim=1), values, batch, targets)
    stats: dict[str, torch.Tensor] = {"entropy": entropy(x.logp)}
    out = LOSSES[method.objective](x, method)
    stats.update(out.stats)
    if not out.group and targets.labels is not None:
        stats["teacher_accuracy"] = (logits.argmax(dim=1) == targets.labels).float().mean()
    log_ratio, ratio_advantages = _ratios(x, method, out.group)
    ratio = log_ratio.exp()
    stats["ratio_mean"] = ratio.mean()
    stats["ratio_max"] = ratio.max()
    stats["clip_fraction"], stats["dual_clip_fraction"] = clip_fractions(ratio, ratio_advantages, method.clip_eps,
                                                                         method.dual_clip)
    stats["approx_kl_old"] = ((ratio - 1.0) - log_ratio).mean()
    return out.loss, stats
