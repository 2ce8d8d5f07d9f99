"""rift_agents: PyTorch planners and fine-tuning methods against the rift_env API.

* :class:`PlutoPolicy`: a Pluto-style planner (reference-line-conditioned multimodal trajectories and a
  separable scoring head), :func:`collate` to turn env observations into its inputs;
  :mod:`rift_agents.agent` wraps it as a policy callable for CBVs or the AV.
* Stage 1: :mod:`rift_agents.demos` and :mod:`rift_agents.imitation` (pre-training on recorded demos).
* Stage 2: :mod:`rift_agents.losses` (pure objectives), :mod:`rift_agents.methods` (RIFT, the baselines and
  the ablations as configs), :mod:`rift_agents.rollout` and :mod:`rift_agents.workers` (collection with
  forward-simulated candidates, env worker processes), :mod:`rift_agents.returns` (returns along CBV
  lives, GAE, teacher labels), :mod:`rift_agents.trainer` (updates) and :mod:`rift_agents.finetune` (the
  resumable loop with evaluation).
"""

from rift_agents.batch import PlannerBatch, collate, to_actions
from rift_agents.config import PRESETS, PlannerConfig
from rift_agents.planner import PlannerOutput, PlutoPolicy

__version__ = "0.1.0"

__all__ = ["PRESETS", "PlannerBatch", "PlannerConfig", "PlannerOutput", "PlutoPolicy", "collate", "to_actions"]
