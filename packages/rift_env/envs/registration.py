"""Gymnasium registration of the scenarios: ``RIFT-<Name>-v0``."""

from __future__ import annotations

import gymnasium as gym

ENV_IDS = {"intersection": "RIFT-Intersection-v0"}


def register_envs() -> None:
    """Register every scenario's Gymnasium id (idempotent)."""
    for scenario, env_id in ENV_IDS.items():
        if env_id in gym.registry:
            continue
        gym.register(id=env_id, entry_point="rift_env.envs.single:RiftGymEnv",
                     kwargs={"scenario": scenario}, disable_env_checker=False)
