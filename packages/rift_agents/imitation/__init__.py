"""Imitation pre-training of the planner (SPEC section 11).

* :mod:`~rift_agents.imitation.demos`: demonstrations of the rule-based drivers recorded in the
  simulator (:func:`collect_demos`, :func:`save_demos`, :func:`load_demos`);
* :mod:`~rift_agents.imitation.pretrain`: the targets from the realised future, the loss and the
  open-loop quality metrics.
"""

from rift_agents.imitation.demos import DemoConfig, collect_demos, load_demos, save_demos
from rift_agents.imitation.pretrain import imitation_loss, make_targets, open_loop_quality, summarize_quality

__all__ = ["DemoConfig", "collect_demos", "imitation_loss", "load_demos", "make_targets", "open_loop_quality",
           "save_demos", "summarize_quality"]
