"""rift_agents: PyTorch planners and fine-tuning methods against the rift_env API.

* :class:`PlutoPolicy`: a Pluto-style planner (reference-line-conditioned multimodal trajectories and a
  separable scoring head), :func:`collate` to turn env observations into its inputs.
"""

from rift_agents.batch import PlannerBatch, collate, to_actions
from rift_agents.config import PRESETS, PlannerConfig
from rift_agents.planner import PlannerOutput, PlutoPolicy

__version__ = "0.1.0"

__all__ = ["PRESETS", "PlannerBatch", "PlannerConfig", "PlannerOutput", "PlutoPolicy", "collate", "to_actions"]
