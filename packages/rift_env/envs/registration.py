"""Gymnasium registration of the registered scenarios (``RIFT-<Name>-v0``, and ``RIFT-<Name>-AV-v0`` for
the AV-training view)."""

from __future__ import annotations

import gymnasium as gym

from rift_env.scenario import SCENARIOS

AV_ENTRY_POINT = "rift_env.envs.av:RiftAVEnv"


def env_ids() -> dict[str, str]:
    """Scenario name -> Gymnasium id, for every registered scenario that has one."""
    return {name: spec.env_id for name, spec in SCENARIOS.items() if spec.env_id is not None}


def av_env_id(env_id: str) -> str:
    """The id of the AV-training view of a scenario's Gymnasium id: ``-AV`` after the name
    (``"RIFT-Intersection-v0"`` -> ``"RIFT-Intersection-AV-v0"``)."""
    namespace, name, version = gym.envs.registration.parse_env_id(env_id)
    return gym.envs.registration.get_env_id(namespace, f"{name}-AV", version)


def av_env_ids() -> dict[str, str]:
    """Scenario name -> Gymnasium id of its AV-training view (:class:`rift_env.envs.av.RiftAVEnv`)."""
    return {name: av_env_id(env_id) for name, env_id in env_ids().items()}


def register_av_env(scenario: str, env_id: str) -> None:
    """Register the AV-training view of ``scenario`` under :func:`av_env_id` of ``env_id`` (idempotent)."""
    av_id = av_env_id(env_id)
    if av_id not in gym.registry:
        gym.register(id=av_id, entry_point=AV_ENTRY_POINT, kwargs={"scenario": scenario}, disable_env_checker=False)


def register_envs() -> None:
    """Register every scenario's Gymnasium ids (idempotent; :func:`rift_env.scenario.register` also
    registers the ids of a scenario added later)."""
    for scenario, env_id in env_ids().items():
        if env_id not in gym.registry:
            gym.register(id=env_id, entry_point="rift_env.envs.single:RiftGymEnv",
                         kwargs={"scenario": scenario}, disable_env_checker=False)
        register_av_env(scenario, env_id)
