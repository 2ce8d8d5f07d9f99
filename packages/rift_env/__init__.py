"""rift_env: AV-centric closed-loop traffic with learned, controllable background vehicles.

One AV drives its route on a highway-env road network among rule-based background vehicles; critical
background vehicles (CBVs), selected by route-level interaction analysis, are handed to a learned
policy. Two views of the same simulation:

* ``rift_env.parallel_env(scenario="intersection", **overrides)``: a PettingZoo ``ParallelEnv`` whose
  agents are the CBVs (``agent_ids="slots"`` for fixed agents ``cbv_0 .. cbv_<max_cbvs - 1>``), and
  ``rift_env.env()`` / ``rift_env.raw_env()``, its AEC view by PettingZoo's standard conversion;
* ``gymnasium.make("RIFT-Intersection-v0", **overrides)``: one CBV's life as a Gymnasium episode;
* ``gymnasium.make("RIFT-Intersection-AV-v0", cbv_policy=..., **overrides)``: the AV-training view, where
  the learner drives the AV among CBVs driven by ``cbv_policy``.

Scenarios (:data:`SCENARIOS`): ``intersection``, ``highway``, ``merge``, any road of highway-env's own
environments as ``"highway-env:ENV_ID"``, and users' own through :func:`rift_env.scenario.register`.

This package never imports torch.
"""

from __future__ import annotations

from rift_env import metrics, scenario  # noqa: E402  (after the envs: the recorder reads RiftSimulation)
from rift_env.config import ACTION_TYPES, SCENARIOS, EnvConfig, IntersectionConfig, make_config
from rift_env.envs.av import RiftAVEnv
from rift_env.envs.av_rewards import AVRewardWeights
from rift_env.envs.core import NoCBVSelectedError
from rift_env.envs.parallel import RiftParallelEnv, env, parallel_env, raw_env
from rift_env.envs.registration import register_envs
from rift_env.envs.single import RiftGymEnv
from rift_env.policies import ReferenceLineFollower
from rift_env.rewards import STYLES, RewardModel, RewardWeights, StepFeatures

__version__ = "0.1.0"

register_envs()

__all__ = [
    "ACTION_TYPES",
    "AVRewardWeights",
    "SCENARIOS",
    "STYLES",
    "EnvConfig",
    "IntersectionConfig",
    "NoCBVSelectedError",
    "ReferenceLineFollower",
    "RewardModel",
    "RewardWeights",
    "RiftAVEnv",
    "RiftGymEnv",
    "RiftParallelEnv",
    "StepFeatures",
    "make_config",
    "metrics",
    "env",
    "parallel_env",
    "raw_env",
    "scenario",
]
