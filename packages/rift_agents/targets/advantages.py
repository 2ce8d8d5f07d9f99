"""Group-relative advantages over the candidate set of each state (paper eq. 3), the advantages of
RIFT and GRPO, computed at collection from the forward-simulated returns.
"""

from __future__ import annotations

import torch


def valid_mask(x: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
    """``mask`` as bool, or all True (``x``'s shape) without one."""
    return torch.ones_like(x, dtype=torch.bool) if mask is None else mask.to(torch.bool)


def group_advantages(returns: torch.Tensor, mask: torch.Tensor | None = None, eps: float = 1e-8) -> torch.Tensor:
    """Group-relative advantages (paper eq. 3): ``(R - mean(R)) / sqrt(var(R) + eps)`` over the valid
    candidates of each row, population variance; 0 where masked.

    Args:
        returns: ``(B, G)`` discounted returns of the candidates' rollouts.
        mask: ``(B, G)`` bool, True for valid candidates.
        eps: added to the variance.

    Returns:
        ``(B, G)`` advantages.
    """
    m = valid_mask(returns, mask)
    count = m.sum(dim=1, keepdim=True).clamp(min=1)
    r = torch.where(m, returns, torch.zeros_like(returns))
    mean = r.sum(dim=1, keepdim=True) / count
    var = (torch.where(m, returns - mean, torch.zeros_like(returns)) ** 2).sum(dim=1, keepdim=True) / count
    adv = (returns - mean) / torch.sqrt(var + eps)
    return torch.where(m, adv, torch.zeros_like(adv))
