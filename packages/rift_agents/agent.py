"""The planner as a policy callable for rift_env: CBVs (``env.step``) or the AV (``av_policy=``)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
import torch

from rift_agents.planner.batch import collate, to_actions
from rift_agents.planner.model import PlutoPolicy


class PlannerAgent:
    """Observation(s) -> trajectory action(s) of the highest-scoring (or a sampled) candidate.

    Args:
        policy: the planner (used in eval mode, without gradients).
        channels: 2 (x, y) or 6 (x, y, cos, sin, vx, vy) per trajectory point.
        deterministic: greedy candidate when True, sampled from the scores otherwise.
        seed: seed of the sampling.
    """

    def __init__(self, policy: PlutoPolicy | None = None, channels: int = 2, deterministic: bool = True,
                 seed: int = 0) -> None:
        self.policy = (policy if policy is not None else PlutoPolicy.from_pretrained()).eval()
        self.channels = channels
        self.deterministic = deterministic
        self.generator = torch.Generator().manual_seed(seed)

    @torch.no_grad()
    def act_batch(self, observations: Sequence[Mapping[str, np.ndarray]]) -> np.ndarray:
        """Actions ``(B, T, channels)`` for a list of nested observations (one planner call)."""
        out = self.policy(collate(list(observations), self.policy.config))
        index = PlutoPolicy.select(out, self.deterministic, self.generator)
        return to_actions(PlutoPolicy.gather(out, index), self.channels)

    def __call__(self, observation: Mapping[str, np.ndarray]) -> np.ndarray:
        """The action ``(T, channels)`` for one nested observation."""
        return self.act_batch([observation])[0]


def pretrained_agent() -> PlannerAgent:
    """The bundled default planner (:data:`~rift_agents.planner.model.DEFAULT_PRETRAINED`), greedy."""
    return PlannerAgent()


class BundledAgent(PlannerAgent):
    """A bundled planner by name, greedy; the subclasses name one so that it can be given as a class
    (``examples/evaluate.py --policy rift_agents.agent:IntersectionAgent``)."""

    checkpoint = "default"

    def __init__(self, channels: int = 2, deterministic: bool = True, seed: int = 0) -> None:
        super().__init__(PlutoPolicy.from_pretrained(self.checkpoint), channels, deterministic, seed)


class ScenariosAgent(BundledAgent):
    """The bundled five-scenario planner (``PlutoPolicy.from_pretrained("scenarios")``, anchored decoding;
    the default), greedy."""

    checkpoint = "scenarios"


class IntersectionAgent(BundledAgent):
    """The bundled Intersection-only planner (``PlutoPolicy.from_pretrained("intersection")``, absolute
    decoding; the default before the five-scenario planner), greedy."""

    checkpoint = "intersection"
