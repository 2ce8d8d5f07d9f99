"""The state-value head of PPO and RTR, on the planner's decoder states."""

from __future__ import annotations

import torch
from torch import nn


def mean_candidate_state(hidden: torch.Tensor, candidate_mask: torch.Tensor) -> torch.Tensor:
    """``(B, R, M, D)`` decoder states, ``(B, R*M)`` mask -> ``(B, D)``: the mean over the valid candidates
    (over all of them in a row without any), what the value head reads."""
    flat = hidden.flatten(1, 2)
    w = candidate_mask.to(flat.dtype)
    w = torch.where(candidate_mask.any(dim=1, keepdim=True), w, torch.ones_like(w))
    return (flat * w[..., None]).sum(1) / w.sum(1, keepdim=True)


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
        """``(B, D)`` mean decoder states (:func:`~rift_agents.planner.value.mean_candidate_state`) -> ``(B,)``."""
        return self.mlp(pooled).squeeze(-1)
