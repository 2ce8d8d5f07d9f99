"""Group-relative objectives over the candidate set of a state: RIFT and GRPO (paper section 4).

Every function takes ``(B, G)`` tensors (one row per state, one column per candidate) and an optional
``(B, G)`` validity mask; rows without any valid candidate contribute nothing, and all results stay
finite (no NaN from empty rows, equal returns or a single candidate).
"""

from __future__ import annotations

import torch

from rift_agents.targets.advantages import valid_mask

WEIGHTINGS = ("equal", "old")
DEFAULT_DUAL_CLIP = 3.0
"""RIFT's dual-clip constant ``c`` (paper Table 6)."""


def clipped_surrogate(ratio: torch.Tensor, advantages: torch.Tensor, clip_eps: float,
                      dual_clip: float | None) -> torch.Tensor:
    """``psi(rho, A)``: PPO's ``min(rho A, clip(rho, 1-eps, 1+eps) A)``; with ``dual_clip = c`` the
    negative-advantage branch is lower-bounded by ``c A`` (Dual-Clip PPO, paper eq. 6)."""
    surrogate = torch.min(ratio * advantages, ratio.clamp(1.0 - clip_eps, 1.0 + clip_eps) * advantages)
    if dual_clip is None:
        return surrogate
    return torch.where(advantages < 0, torch.max(surrogate, dual_clip * advantages), surrogate)


def _weighted_mean(psi: torch.Tensor, logp_old: torch.Tensor, mask: torch.Tensor, weighting: str) -> torch.Tensor:
    """Per-row aggregation, then the mean over rows with at least one valid candidate."""
    if weighting not in WEIGHTINGS:
        raise ValueError(f"weighting must be one of {list(WEIGHTINGS)}, got {weighting!r}")
    psi = torch.where(mask, psi, torch.zeros_like(psi))
    valid_rows = mask.any(dim=1)
    if weighting == "equal":
        per_row = psi.sum(dim=1) / mask.sum(dim=1).clamp(min=1)
    else:
        old = torch.where(mask, logp_old, torch.full_like(logp_old, float("-inf")))
        weights = torch.softmax(old.masked_fill(~valid_rows[:, None], 0.0), dim=1)  # pi_old over valid ones
        per_row = (weights.detach() * psi).sum(dim=1)
    if not bool(valid_rows.any()):
        return psi.sum() * 0.0
    return per_row[valid_rows].mean()


def rift_loss(logp: torch.Tensor, logp_old: torch.Tensor, advantages: torch.Tensor,
              mask: torch.Tensor | None = None, clip_eps: float = 0.2, dual_clip: float | None = 3.0,
              weighting: str = "equal") -> torch.Tensor:
    """The RIFT loss ``-J`` (paper eq. 6, SPEC section 9).

    ``J`` = mean over rows of ``(1/G_b) sum_i psi(rho_i, A_i)`` (``weighting="equal"``, ``G_b`` the
    row's valid candidates) or ``sum_i pi_old(i) psi(rho_i, A_i)`` (``"old"``), with
    ``rho_i = exp(logp_i - logp_old_i)`` and the dual-clipped kernel of :func:`clipped_surrogate`.

    Args:
        logp: ``(B, G)`` log-probabilities of each candidate under the current policy.
        logp_old: ``(B, G)`` the same under the policy that collected the data (no gradient).
        advantages: ``(B, G)`` group advantages.
        mask: ``(B, G)`` valid candidates.
        clip_eps: PPO clip range ``epsilon``.
        dual_clip: ``c`` of the dual clip (``None`` for PPO clipping only).
        weighting: "equal" or "old".

    Returns:
        The scalar loss.
    """
    m = valid_mask(logp, mask)
    log_ratio = torch.where(m, logp - logp_old.detach(), torch.zeros_like(logp))
    psi = clipped_surrogate(torch.exp(log_ratio), advantages.detach(), clip_eps, dual_clip)
    return -_weighted_mean(psi, logp_old.detach(), m, weighting)


def kl_to_reference(logp: torch.Tensor, logp_ref: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
    """``KL(pi_theta || pi_ref)`` over the candidate set, mean over rows with a valid candidate."""
    m = valid_mask(logp, mask)
    p = torch.where(m, logp.exp(), torch.zeros_like(logp))
    per_row = (p * torch.where(m, logp - logp_ref.detach(), torch.zeros_like(logp))).sum(dim=1)
    rows = m.any(dim=1)
    return per_row[rows].mean() if bool(rows.any()) else per_row.sum() * 0.0


def grpo_loss(logp: torch.Tensor, logp_old: torch.Tensor, advantages: torch.Tensor, logp_ref: torch.Tensor,
              mask: torch.Tensor | None = None, clip_eps: float = 0.2, beta: float = 0.2,
              weighting: str = "equal") -> torch.Tensor:
    """GRPO: the PPO-clipped group surrogate, no dual clip, plus ``beta * KL(pi_theta || pi_ref)`` to the
    pre-trained policy. Returns ``-J + beta KL``.

    ``weighting="equal"`` (default) is GRPO as its official formulation defines it (Shao et al. 2024):
    every output of a group weighs ``1/G`` (the paper's eq. 5 with the KL term); over our enumerated
    candidate set that is the mean of ``psi`` over the valid candidates, so GRPO differs from RIFT only
    by the missing dual clip and the KL term. ``"old"`` is the enumerated old-policy expectation
    ``sum_i pi_old(i) psi_i`` (the paper's eq. 4), kept as the method ``grpo-old-weighting``.
    """
    surrogate = rift_loss(logp, logp_old, advantages, mask, clip_eps=clip_eps, dual_clip=None, weighting=weighting)
    return surrogate + beta * kl_to_reference(logp, logp_ref, mask)


def clip_fractions(ratio: torch.Tensor, advantages: torch.Tensor, clip_eps: float,
                   dual_clip: float | None) -> tuple[torch.Tensor, torch.Tensor]:
    """How often the clips of :func:`clipped_surrogate` act, over 1-D tensors of ratios and advantages.

    Returns:
        ``clip_fraction``: the share of ratios outside ``[1 - eps, 1 + eps]`` (PPO's usual statistic);
        ``dual_clip_fraction``: the share of terms with a negative advantage and a ratio above ``c``,
        where the dual clip replaces ``psi`` by ``c A`` (``dual_clip`` None: the share where a dual clip
        of :data:`DEFAULT_DUAL_CLIP` would, to tell whether it would bind). Both 0 for no terms.
    """
    if ratio.numel() == 0:
        zero = ratio.new_zeros(())
        return zero, zero
    c = DEFAULT_DUAL_CLIP if dual_clip is None else dual_clip
    clipped = ((ratio - 1.0).abs() > clip_eps).float().mean()
    dual = ((advantages < 0) & (ratio > c)).float().mean()
    return clipped, dual
