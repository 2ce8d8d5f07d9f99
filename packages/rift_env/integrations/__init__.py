"""Adapters for external RL libraries (see docs/integrations.md).

* :mod:`rift_env.integrations.pettingzoo`: :class:`~rift_env.integrations.pettingzoo.NumericInfoWrapper`,
  fixed numeric infos for libraries that turn infos into arrays (TorchRL's ``PettingZooWrapper``);
* :mod:`rift_env.integrations.rllib`: :class:`~rift_env.integrations.rllib.RiftMultiAgentEnv`, an
  RLlib ``MultiAgentEnv`` (needs the ``rllib`` extra: ``pip install -e ".[rllib]"``).

Importing :mod:`rift_env` imports none of these; each imports its library only when it is imported.
"""
