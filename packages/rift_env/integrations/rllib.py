"""RLlib: :class:`RiftMultiAgentEnv`, the PettingZoo view as an RLlib ``MultiAgentEnv`` (new API stack).

Needs Ray (``pip install -e ".[rllib]"``); importing this module imports ``ray.rllib``.

::

    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.tune.registry import register_env
    from rift_env.integrations.rllib import RiftMultiAgentEnv

    register_env("rift", lambda env_config: RiftMultiAgentEnv(env_config))
    config = (PPOConfig()
              .environment("rift", env_config={"scenario": "intersection", "action_type": "continuous"})
              .multi_agent(policies={"cbv"}, policy_mapping_fn=lambda agent_id, episode, **kw: "cbv"))
    algo = config.build_algo()
    algo.train()

The agents are the CBVs (``agent_ids="vehicles"``): each CBV's life is one agent's episode in RLlib's
``MultiAgentEpisode``, so its end (terminated on collision, route end or loss; truncated when the
scenario ends) is bootstrapped correctly, and a CBV selected later appears as a new agent with its
first observation. The env's rules become RLlib's:

* ``__all__`` is set when the scenario is over (the PettingZoo env has no agents left, whatever the
  flags of the single agents): ``terminateds["__all__"]`` when every agent of that step terminated,
  ``truncateds["__all__"]`` otherwise (time limit, the AV's goal, collision or blockage,
  ``max_cycles``);
* RLlib ends a multi-agent episode in the step in which all of its agents are done, so when the last
  CBVs leave and new ones are selected in the same step (the env advances to the next selection when
  no CBV is left), that step ends the RLlib episode (``terminateds["__all__"]``; the infos say
  ``"scenario_continues": True``) and the next ``reset()`` without a seed or options continues the
  same scenario: it returns the new CBVs' first observations (their infos say
  ``"continues_scenario": True``). ``reset(seed=...)`` always starts a new scenario (RLlib's env
  runners seed only their first reset);
* a CBV selected in the very step the scenario ends never acts, so it is not reported (RLlib drops
  agents whose first observation is also their last); its vehicle id is in
  ``infos[<agent>]["unreported_new_cbvs"]`` of that step;
* rewards are reported for the agents that acted; a new agent's first step has observation and info
  only.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from ray.rllib.env.multi_agent_env import MultiAgentEnv

from rift_env.envs.actions import action_space
from rift_env.envs.parallel import RiftParallelEnv
from rift_env.features.observation import observation_space

DEFAULTS = {"observation_layout": "box"}
"""Options that differ from :class:`rift_env.EnvConfig`'s defaults: RLlib's default encoders take one
``Box`` vector."""


class RiftMultiAgentEnv(MultiAgentEnv):
    """The CBVs of a RIFT scenario as RLlib agents (see the module docstring for the rules).

    Args:
        config: RLlib's ``env_config`` (an ``EnvContext`` or a dict): ``scenario``, ``render_mode`` and
            any keyword of :class:`rift_env.RiftParallelEnv`: config fields, flat or by section, and
            the policies (``observation_layout`` defaults to ``"box"``).

    Raises:
        ValueError: for ``agent_ids="slots"`` (RLlib handles agents that come and go itself, and a slot
            would join several CBVs' lives in one agent episode), unknown fields or invalid values.
    """

    def __init__(self, config: Mapping[str, Any] | None = None) -> None:
        super().__init__()
        options = {**DEFAULTS, **dict(config or {})}
        if options.get("agent_ids", "vehicles") != "vehicles":
            raise ValueError("RiftMultiAgentEnv takes agent_ids='vehicles' (one RLlib agent per CBV), got "
                             f"agent_ids={options['agent_ids']!r}")
        render_mode = options.pop("render_mode", None)
        self.env = RiftParallelEnv(render_mode=render_mode, **options)
        self.render_mode = render_mode
        cfg = self.env.config
        self.possible_agents = list(self.env.possible_agents)
        self.agents = []
        self._pending: tuple[dict, dict] | None = None
        obs_space, act_space = observation_space(cfg), action_space(cfg)
        self.observation_spaces = dict.fromkeys(self.possible_agents, obs_space)
        self.action_spaces = dict.fromkeys(self.possible_agents, act_space)

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[dict, dict]:
        """The first observations and infos of the agents; without a seed or options, after an RLlib episode
        that the env's scenario outlived, those of the CBVs selected in its last step (see the module
        docstring)."""
        pending, self._pending = self._pending, None
        if pending is not None and seed is None and options is None:
            obs, infos = pending
        else:
            obs, infos = self.env.reset(seed=seed, options=options)
        self.agents = list(self.env.agents)
        return obs, infos

    # RLlib's multi-agent step (dicts by agent) is not the step of gymnasium.Env, which MultiAgentEnv subclasses.
    def step(self, action_dict: dict[str, Any]) -> tuple[dict, dict, dict, dict, dict]:  # type: ignore[override]
        """Step the acting agents: observations, rewards, terminateds, truncateds and infos by RLlib's rules,
        ``__all__`` included (see the module docstring)."""
        obs, rewards, terms, truncs, infos = self.env.step(action_dict)
        over = not self.env.agents
        new = [a for a in obs if a not in action_dict]
        for agent in new:  # first observation only
            del rewards[agent], terms[agent], truncs[agent]
        if over and new:
            ids = [self.env.vehicle_of(a) for a in new]
            for agent in new:
                obs.pop(agent), infos.pop(agent)
            for info in infos.values():
                info["unreported_new_cbvs"] = ids
        ends_episode = over or all(terms[a] or truncs[a] for a in action_dict)
        if ends_episode and not over:  # the last CBVs left and new ones were selected in this step
            self._pending = ({a: obs.pop(a) for a in new},
                             {a: {**infos.pop(a), "continues_scenario": True} for a in new})
            for info in infos.values():
                info["scenario_continues"] = True
        all_terminated = ends_episode and all(terms.values())
        terms["__all__"] = all_terminated
        truncs["__all__"] = ends_episode and not all_terminated
        self.agents = [] if ends_episode else list(self.env.agents)
        return obs, rewards, terms, truncs, infos

    def render(self):
        """The wrapped env's ``render()``: its frame, or None."""
        return self.env.render()

    def close(self) -> None:
        """Close the wrapped env."""
        self.env.close()
