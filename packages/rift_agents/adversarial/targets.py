"""From one round's transitions to the PPO targets of the adversarial methods."""

from __future__ import annotations

import numpy as np
import torch

from rift_agents.adversarial.config import AdversarialConfig
from rift_agents.adversarial.feasibility import FeasibilityValue
from rift_agents.adversarial.rewards import (
    adversarial_reward,
    constraint,
    feasibility_advantages,
    feasibility_shaping,
    frea_advantages,
    standardize,
)
from rift_agents.collection.transitions import Transitions
from rift_agents.targets.returns import gae, successor_index


def check_av_context(data: Transitions) -> None:
    """Raise a ``ValueError`` for transitions without the AV context the adversarial rewards read."""
    if not data.has_av_context:
        raise ValueError("the adversarial methods need transitions with an AV context (av_features etc., recorded "
                         "by rift_agents.collection.collector.collect with CollectConfig(record_av_context=True)); these were "
                         "collected or stored without one")


def step_rewards(data: Transitions, config: AdversarialConfig,
                 feasibility: FeasibilityValue | None = None) -> tuple[np.ndarray, dict[str, float]]:
    """The reward PPO's GAE runs on: the adversarial reward (``pure``, ``frea``), plus FPPO-RS's
    feasibility shaping of the state after the step (``shaped``); and statistics of the round."""
    check_av_context(data)
    assert data.av_distance is not None and data.av_next_distance is not None and data.av_collision is not None
    assert data.av_next_features is not None  # the av_* fields: filled in by Transitions.__post_init__
    reward = adversarial_reward(data.av_distance.numpy(), data.av_next_distance.numpy(), data.av_collision.numpy(),
                                data.collision.numpy(), data.offroad.numpy(), config)
    stats = {"adversarial_reward": float(reward.mean()), "av_collision_rate": float(data.av_collision.float().mean())}
    if config.mode == "shaped":
        if feasibility is None:
            raise ValueError("FPPO-RS needs the AV feasibility value")
        shaping = feasibility_shaping(feasibility.values(data.av_next_features), config)
        stats["feasibility_shaping"] = float(shaping.mean())
        reward = reward + shaping
    return reward, stats


def adversarial_targets(data: Transitions, config: AdversarialConfig, values: np.ndarray, next_values: np.ndarray,
                        gamma: float, lam: float, feasibility: FeasibilityValue | None = None
                        ) -> tuple[torch.Tensor, torch.Tensor, dict[str, float]]:
    """Advantages and value targets of the executed candidates (PPO's), and statistics.

    ``pure`` and ``shaped``: GAE of :func:`step_rewards` with the value head's ``values`` (``next_values``:
    ``V(s_{t+1})`` of truncated lives, see :func:`rift_agents.targets.returns.gae`). ``frea``: that GAE of the
    adversarial reward and the feasibility advantage
    (:func:`~rift_agents.adversarial.rewards.feasibility_advantages`), each standardised, combined by
    :func:`~rift_agents.adversarial.rewards.frea_advantages`. The value targets are always those of the
    reward's GAE.

    Raises:
        ValueError: without an AV context, or without ``feasibility`` for ``shaped`` and ``frea``.
    """
    reward, stats = step_rewards(data, config, feasibility)
    successor = successor_index(data.track.numpy())
    adv, value_targets = gae(reward, values, successor, data.terminated.numpy(), gamma, lam, next_values)
    if config.mode == "frea":
        if feasibility is None:
            raise ValueError("FREA needs the AV feasibility value")
        assert data.av_features is not None and data.av_next_features is not None and data.av_gap is not None
        v_h, v_h_next = feasibility.values(data.av_features), feasibility.values(data.av_next_features)
        h = constraint(data.av_gap.numpy(), config.feasibility)
        feas = feasibility_advantages(v_h, v_h_next, h, successor, gamma, lam)
        adv = frea_advantages(standardize(adv), standardize(feas), v_h, v_h_next)
        stats["infeasible_share"] = float((v_h > 0).mean())
        stats["feasibility_advantage_share"] = float(np.mean(~((v_h <= 0) & (v_h_next <= 0))))
    return (torch.as_tensor(adv, dtype=torch.float32), torch.as_tensor(value_targets, dtype=torch.float32), stats)
