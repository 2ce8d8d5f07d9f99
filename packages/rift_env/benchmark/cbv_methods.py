"""CBV behaviours of the AV benchmark that need no learning.

:class:`RuleBasedCBVs` is the ``rule`` CBV method of ``examples/evaluate_av.py``: every CBV follows its
first reference line with IDM car following at its scenario's cruise speed
(:class:`rift_env.policies.ReferenceLineFollower`, the default ``cbv_policy`` of the AV-training view).
It depends on the scenario, so the evaluator asks it for the policy of each episode's scenario
(:meth:`RuleBasedCBVs.for_scenario`).

This module does not import torch.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rift_env.policies import ReferenceLineFollower
from rift_env.scenario import build_scenario, default_config


@dataclass(frozen=True)
class RuleBasedCBVs:
    """Rule-based CBVs: :class:`~rift_env.policies.ReferenceLineFollower` at the scenario's
    ``cruise_speed`` (see the module docstring).

    Args:
        horizon: trajectory points (the env's ``trajectory_length``).
        dt: time step [s].
    """

    horizon: int = 80
    dt: float = 0.1

    def for_scenario(self, scenario: str) -> ReferenceLineFollower:
        """The CBV policy on ``scenario`` (a registered name)."""
        cruise = build_scenario(scenario, default_config(scenario)).cruise_speed
        return ReferenceLineFollower(target_speed=float(cruise), horizon=self.horizon, dt=self.dt)

    def __call__(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        """Not callable without a scenario: use :meth:`for_scenario`.

        Raises:
            RuntimeError: always.
        """
        raise RuntimeError("RuleBasedCBVs drives at the cruise speed of a scenario: call for_scenario(name) for the "
                           "policy of a scenario (rift_agents.evaluation.evaluator.evaluate does)")
