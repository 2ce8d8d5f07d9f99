"""Observations: the vehicle-centric arrays (:mod:`rift_env.features.observation`) and how they reach
the agent (:mod:`rift_env.features.layout`)."""
