"""Feature extractors of a PPO AV's policy (Stable-Baselines3 ``features_extractor_class``).

The default of Stable-Baselines3's ``MultiInputPolicy`` flattens every observation entry into one
vector: each of the ``max_agents - 1`` neighbour rows gets its own weights, so what the policy learns
about a crossing vehicle in row 3 does not carry over to row 5. :class:`AgentSetEncoder` reads the
neighbours as a set instead (Deep Sets, Zaheer et al. 2017): one MLP, shared by every row, encodes each
neighbour together with the AV's own context (its state, its history row and every non-agent entry
such as the reference lines), and a max over the rows pools them, so the features do not depend on the
rows' order and a neighbour teaches the same weights wherever it is listed.

Encoders are named (:data:`ENCODERS`) so that a PPO AV bundle records its encoder as a string and
numbers, and is rebuilt without pickle (:mod:`rift_agents.avs`).
"""

from __future__ import annotations

from typing import cast

import gymnasium as gym
import torch
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn

AGENT_ENTRIES = ("agent_history", "agent_history_mask", "agent_mask", "agent_category")
"""Flat-layout entries with one row per agent (row 0 is the AV itself)."""


class AgentSetEncoder(BaseFeaturesExtractor):
    """Deep Sets over the neighbours, conditioned on the AV's context (see the module docstring).

    Features: the context code ``(hidden,)`` and the max over neighbours of the shared row code
    ``(hidden,)``, concatenated.

    Args:
        observation_space: the flat-layout ``Dict`` space; it must hold ``agent_history`` and
            ``agent_mask`` (the other entries of :data:`AGENT_ENTRIES` are used where present).
        max_agents: rows of the agent entries (the env's ``max_agents``).
        hidden: width of the context and row MLPs (two layers each, ReLU).

    Raises:
        ValueError: the space lacks ``agent_history`` or ``agent_mask``, or an agent entry's size is not
            a multiple of ``max_agents``.
    """

    def __init__(self, observation_space: gym.spaces.Dict, max_agents: int, hidden: int = 64) -> None:
        super().__init__(observation_space, features_dim=2 * hidden)
        spaces = observation_space.spaces
        missing = [k for k in ("agent_history", "agent_mask") if k not in spaces]
        if missing:
            raise ValueError(f"AgentSetEncoder needs the observation entries {missing}")
        self.max_agents = max_agents
        self.agent_keys = [k for k in AGENT_ENTRIES if k in spaces]
        self.context_keys = sorted(k for k in spaces if k not in AGENT_ENTRIES)
        row = 0
        for k in self.agent_keys:
            size = int(cast(tuple, spaces[k].shape)[0])
            if size % max_agents:
                raise ValueError(f"entry {k!r} has {size} values, not a multiple of max_agents={max_agents}")
            row += size // max_agents
        context = row + sum(int(cast(tuple, spaces[k].shape)[0]) for k in self.context_keys)
        self.context = nn.Sequential(nn.Linear(context, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU())
        self.rows = nn.Sequential(nn.Linear(row + hidden, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU())

    def forward(self, observations: dict[str, torch.Tensor]) -> torch.Tensor:
        """Features ``(B, 2 * hidden)`` of a batch of flat-layout observations."""
        batch = observations["agent_history"].shape[0]
        rows = torch.cat([observations[k].reshape(batch, self.max_agents, -1) for k in self.agent_keys], dim=-1)
        context = self.context(torch.cat([rows[:, 0]] + [observations[k].reshape(batch, -1)
                                                         for k in self.context_keys], dim=-1))
        neighbours = rows[:, 1:]
        codes = self.rows(torch.cat([neighbours, context[:, None].expand(-1, neighbours.shape[1], -1)], dim=-1))
        return torch.cat([context, codes.max(dim=1).values], dim=-1)


ENCODERS = {"agent_set": AgentSetEncoder}
"""Encoders by the name a bundle records (``"mlp"``, Stable-Baselines3's own flattening, is not listed)."""


def policy_kwargs(encoder: str, net_arch: list[int] | tuple[int, ...], env_fields: dict) -> dict:
    """``policy_kwargs`` of a ``MultiInputPolicy`` with ``encoder`` (``"mlp"`` or a key of :data:`ENCODERS`)
    for an env of ``env_fields`` (its ``max_agents`` sizes the agent rows).

    Raises:
        ValueError: for an unknown encoder name.
    """
    kwargs: dict = {"net_arch": list(net_arch)}
    if encoder == "mlp":
        return kwargs
    if encoder not in ENCODERS:
        raise ValueError(f"unknown encoder {encoder!r}; choose 'mlp' or one of {sorted(ENCODERS)}")
    return {**kwargs, "features_extractor_class": ENCODERS[encoder],
            "features_extractor_kwargs": {"max_agents": int(env_fields["max_agents"])}}


__all__ = ["AGENT_ENTRIES", "ENCODERS", "AgentSetEncoder", "policy_kwargs"]
