"""Collection: the planner drives the CBVs of many scenarios in closed loop (paper Algorithm 1, lines
3 to 8).

* :mod:`~rift_agents.collection.runners`: the env side of a step, one :class:`ScenarioRunner` per
  scenario stream (forward simulation of every candidate, the rule-based teacher), hosted in this
  process or in worker processes (:class:`RunnerPool`);
* :mod:`~rift_agents.collection.backends`: where the runners run, the local process pool or Ray
  (:func:`make_executor`);
* :mod:`~rift_agents.collection.collector`: :func:`collect`, one batched planner call per step over
  every runner's CBVs;
* :mod:`~rift_agents.collection.transitions`: what it returns, :class:`Transitions`, and their files.
"""

from rift_agents.collection.backends import BackendConfig, make_executor
from rift_agents.collection.collector import CollectConfig, collect
from rift_agents.collection.runners import (
           DEFAULT_CONCURRENT_SCENARIOS,
           EpisodeJob,
           RunnerConfig,
           RunnerPool,
           ScenarioRunner,
)
from rift_agents.collection.transitions import Transitions, load_transitions, save_transitions

__all__ = ["DEFAULT_CONCURRENT_SCENARIOS", "BackendConfig", "CollectConfig", "EpisodeJob", "RunnerConfig", "RunnerPool",
           "ScenarioRunner", "Transitions", "collect", "load_transitions", "make_executor", "save_transitions"]
