"""Gymnasium registration of the registered scenarios (``RIFT-<Name>-v0``)."""

from __future__ import annotations

import gymnasium as gym

from rift_env.scenario import SCENARIOS


def env_ids() -> dict[str, str]:
    """Scenario name -> Gymnasium id, for every registered scenario that has one."""
    return {name: spec.env_id for name, spec in SCENARIOS.items() if spec.env_id is not None}


def register_envs() -> None:
    """Register every scenario's Gymnasium id (idempotent; :func:`rift_env.scenario.register` also
    registers the id of a scenario added later)."""
    for scenario, env_id in env_ids().items():
        if env_id in gym.registry:
            continue
        gym.register(id=env_id, entry_point="rift_env.envs.single:RiftGymEnv",
                     kwargs={"scenario": scenario}, disable_env_checker=False)
