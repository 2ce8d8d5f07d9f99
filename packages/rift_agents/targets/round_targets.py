"""What each method's objective needs from one round's transitions, computed once before the epochs
(SPEC section 12): old and reference log-probabilities, GAE advantages and value targets,
returns-to-go, teacher labels (:func:`prepare_targets`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import cast

import numpy as np
import torch

from rift_agents.adversarial import FeasibilityValue, adversarial_targets
from rift_agents.collection.transitions import Transitions
from rift_agents.methods import MethodConfig
from rift_agents.planner.model import ScoringHead
from rift_agents.planner.value import ValueHead
from rift_agents.targets.returns import gae, returns_to_go, successor_index
from rift_agents.targets.rewards import sparse_reward, speed_shaping
from rift_agents.targets.teacher import teacher_labels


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
      :attr:`~rift_agents.collection.transitions.Transitions.bootstrap_state`); with an adversarial reward
      (``ppo-adv``, ``fppo-rs``, ``frea``) the advantages of
      :func:`rift_agents.adversarial.adversarial_targets` (``feasibility``: the AV feasibility value
      of FPPO-RS and FREA);
    * RTR: the same on the sparse reward, plus the SFT labels;
    * REINFORCE: discounted return-to-go of the dense reward; RS: of the sparse reward plus the
      speed shaping of the executed candidate;
    * SFT: labels from :func:`~rift_agents.targets.teacher.teacher_labels`;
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
        targets.action_returns = torch.as_tensor(returns_to_go(rewards, successor, method.gamma),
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
