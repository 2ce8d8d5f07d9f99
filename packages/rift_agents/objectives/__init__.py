"""Fine-tuning objectives (paper section 4 and appendix).

* :mod:`~rift_agents.objectives.group`: over the candidate set of each state: :func:`rift_loss`,
  :func:`grpo_loss`, :func:`kl_to_reference`, :func:`clipped_surrogate`;
* :mod:`~rift_agents.objectives.single`: on the executed candidate: :func:`ppo_loss`,
  :func:`reinforce_loss`, :func:`sft_loss`, :func:`rtr_loss`;
* :mod:`~rift_agents.objectives.registry`: one signature for all of them,
  ``LOSSES[name](inputs, method) -> LossOutput``, and :func:`objective` with the logged statistics.

The first two are pure functions of tensors.
"""

from rift_agents.objectives.group import (
    DEFAULT_DUAL_CLIP,
    WEIGHTINGS,
    clip_fractions,
    clipped_surrogate,
    grpo_loss,
    kl_to_reference,
    rift_loss,
)
from rift_agents.objectives.registry import LOSSES, LossInputs, LossOutput, objective
from rift_agents.objectives.single import entropy, ppo_loss, reinforce_loss, rtr_loss, sft_loss

__all__ = ["DEFAULT_DUAL_CLIP", "LOSSES", "WEIGHTINGS", "LossInputs", "LossOutput", "clip_fractions",
           "clipped_surrogate", "entropy", "grpo_loss", "kl_to_reference", "objective", "ppo_loss", "reinforce_loss",
           "rift_loss", "rtr_loss", "sft_loss"]
