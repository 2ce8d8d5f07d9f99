"""Objectives on the executed candidate only: PPO, REINFORCE, SFT and their RTR / RS combinations.

Inputs are per state (``(B,)``) unless stated; ``logp_all`` are ``(B, G)`` log-probabilities over the
candidate set (masked candidates at ``-inf``), ``action`` the executed candidate's index.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from rift_agents.objectives.group import clipped_surrogate


def entropy(logp_all: torch.Tensor) -> torch.Tensor:
    """Mean entropy of the candidate distributions (masked entries ignored)."""
    finite = torch.isfinite(logp_all)
    safe = torch.where(finite, logp_all, torch.zeros_like(logp_all))  # no 0 * -inf in the backward pass
    return -(torch.where(finite, safe.exp() * safe, torch.zeros_like(safe))).sum(dim=1).mean()


def ppo_loss(logp_all: torch.Tensor, logp_old: torch.Tensor, action: torch.Tensor, advantages: torch.Tensor,
             values: torch.Tensor, returns: torch.Tensor, clip_eps: float = 0.2, value_coef: float = 0.5,
             entropy_coef: float = 0.01, normalize_advantages: bool = True) -> torch.Tensor:
    """PPO-clip on the executed candidate + value loss - entropy bonus.

    Args:
        logp_all: ``(B, G)`` current log-probabilities.
        logp_old: ``(B,)`` the executed candidate's under the collecting policy.
        action: ``(B,)`` the executed candidate's index.
        advantages: ``(B,)`` advantages (GAE).
        values: ``(B,)`` current value estimates.
        returns: ``(B,)`` value targets.
        clip_eps: PPO clip range of the probability ratio.
        value_coef: weight of the value loss.
        entropy_coef: weight of the entropy bonus.
        normalize_advantages: standardise the advantages over the batch (with more than one sample).
    """
    logp = logp_all.gather(1, action[:, None]).squeeze(1)
    adv = advantages.detach()
    if normalize_advantages and adv.numel() > 1:
        adv = (adv - adv.mean()) / (adv.std(unbiased=False) + 1e-8)
    policy = -clipped_surrogate(torch.exp(logp - logp_old.detach()), adv, clip_eps, None).mean()
    value = F.mse_loss(values, returns.detach())
    return policy + value_coef * value - entropy_coef * entropy(logp_all)


def reinforce_loss(logp_all: torch.Tensor, action: torch.Tensor, returns: torch.Tensor,
                   logp_behaviour: torch.Tensor | None = None) -> torch.Tensor:
    """REINFORCE on the executed candidate with the batch-mean return as baseline.

    Without ``logp_behaviour``: ``-mean((G_t - mean(G)) log pi(a_t | s_t))``, the on-policy estimator.
    With the log-probabilities ``(B,)`` the candidates were drawn with, the importance-weighted one,
    ``-mean((G_t - mean(G)) pi(a_t | s_t) / b(a_t | s_t))``: its gradient is the policy gradient of the
    current policy from samples of the behaviour policy ``b``, and equals the on-policy gradient while
    ``pi = b`` (the first minibatch of a round). Later epochs over the same round need it.
    """
    logp = logp_all.gather(1, action[:, None]).squeeze(1)
    advantage = returns.detach() - returns.detach().mean()
    if logp_behaviour is None:
        return -(advantage * logp).mean()
    return -(advantage * torch.exp(logp - logp_behaviour.detach())).mean()


def sft_loss(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Cross-entropy of the candidate scores against teacher labels ``(B,)``."""
    return F.cross_entropy(logits, target)


def rtr_loss(ppo: torch.Tensor, sft: torch.Tensor, ppo_weight: float = 5.0) -> torch.Tensor:
    """RTR: ``ppo_weight x PPO loss (sparse reward) + SFT loss``."""
    return ppo_weight * ppo + sft


