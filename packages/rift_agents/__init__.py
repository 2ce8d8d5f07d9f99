"""rift_agents: PyTorch planners and fine-tuning methods against the rift_env API.

The subpackages follow the data flow of the paper's Algorithm 1; each calls only those before it:

* :mod:`rift_agents.planner`: the Pluto-style planner (:class:`PlutoPolicy`: reference-line-conditioned
  multimodal trajectories and a separable scoring head), its config, :func:`collate` to turn env
  observations into its inputs, and the value head; :mod:`rift_agents.agent` wraps it as a policy
  callable for CBVs or the AV.
* :mod:`rift_agents.imitation`: stage 1, demonstrations and pre-training.
* Stage 2: :mod:`rift_agents.collection` (closed-loop collection with forward-simulated candidates, env
  workers, the local or Ray backend) -> :mod:`rift_agents.targets` (group advantages, returns and GAE
  along CBV lives, teacher labels) -> :mod:`rift_agents.objectives` (the losses and their registry) ->
  :mod:`rift_agents.update` (minibatch epochs) -> :mod:`rift_agents.finetune` (the resumable loop,
  :class:`~rift_agents.finetune.FinetuneRun`); :mod:`rift_agents.methods` names RIFT, the baselines
  and the ablations as configs, :mod:`rift_agents.adversarial` the AV-feasibility baselines.
* :mod:`rift_agents.evaluation`: one evaluator with bootstrap intervals, paired comparisons and the
  method-comparison report.
"""

from rift_agents.planner import PlannerOutput, PlutoPolicy
from rift_agents.planner.batch import PlannerBatch, collate, to_actions
from rift_agents.planner.config import PRESETS, PlannerConfig

__version__ = "0.1.0"

__all__ = ["PRESETS", "PlannerBatch", "PlannerConfig", "PlannerOutput", "PlutoPolicy", "collate", "to_actions"]
