"""Advantages and targets: what the objectives need, computed from a round's transitions (pure
functions on arrays, and ``round_targets.prepare_targets``, which applies them per method).

* :mod:`~rift_agents.targets.advantages`: group-relative advantages of the candidates' returns (RIFT,
  GRPO);
* :mod:`~rift_agents.targets.returns`: returns-to-go and GAE along each CBV life;
* :mod:`~rift_agents.targets.rewards`: the sparse reward (RTR, RS) and RS's speed shaping;
* :mod:`~rift_agents.targets.teacher`: candidate speeds and the rule-based teacher's labels (SFT, RTR,
  RS);
* :mod:`~rift_agents.targets.round_targets`: :func:`~rift_agents.targets.round_targets.prepare_targets`,
  a method's targets for one round, from the functions above and the adversarial methods' targets
  (:mod:`rift_agents.adversarial`); import it from its module (it sits above them).
"""

from rift_agents.targets.advantages import group_advantages
from rift_agents.targets.returns import gae, returns_to_go, successor_index
from rift_agents.targets.rewards import sparse_reward, speed_shaping
from rift_agents.targets.teacher import path_speed, teacher_labels

__all__ = ["gae", "group_advantages", "path_speed", "returns_to_go", "sparse_reward", "speed_shaping", "successor_index",
           "teacher_labels"]
