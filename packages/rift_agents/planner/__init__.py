"""The Pluto-style planner: its configuration, its inputs, the model and the value head of the
value-based methods.

* :mod:`~rift_agents.planner.config`: :class:`PlannerConfig` and its presets;
* :mod:`~rift_agents.planner.batch`: env observations to planner tensors and trajectories back to env
  actions (:func:`collate`, :func:`to_actions`);
* :mod:`~rift_agents.planner.layers`, :mod:`~rift_agents.planner.decoding`,
  :mod:`~rift_agents.planner.model`: the network (:class:`PlutoPolicy`: candidate generator and
  separable scoring head);
* :mod:`~rift_agents.planner.value`: :class:`ValueHead` (PPO, RTR).
"""

from rift_agents.planner.batch import PlannerBatch, collate, to_actions
from rift_agents.planner.config import PRESETS, PlannerConfig
from rift_agents.planner.model import Generator, PlannerOutput, PlutoPolicy, ScoringHead
from rift_agents.planner.value import ValueHead

__all__ = ["PRESETS", "Generator", "PlannerBatch", "PlannerConfig", "PlannerOutput", "PlutoPolicy", "ScoringHead",
           "ValueHead", "collate", "to_actions"]
