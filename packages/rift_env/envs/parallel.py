"""The PettingZoo view: agents are the CBVs (SPEC section 9.2)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from rift_env.config import EnvConfig, make_config
from rift_env.envs.actions import action_space
from rift_env.envs.core import RiftSimulation, agent_name, check_seed, vehicle_of
from rift_env.features.observation import observation_space
from rift_env.render.renderer import RenderingMixin
from rift_env.sim.forward import RolloutResult

RENDER_MODES = ("human", "rgb_array")


class RiftParallelEnv(RenderingMixin, ParallelEnv):
    """AV-centric closed-loop traffic whose critical background vehicles are the agents.

    ## Description
    One AV drives its route through the scenario among rule-based BVs. Every 0.2 s the simulator
    selects critical BVs by route-level interaction analysis and hands each to an agent named
    ``"cbv_<vehicle id>"``, which then controls it until it collides (terminated, removed), reaches the
    end of its route (terminated, handed back to the rule-based driver) or the scenario ends
    (truncated). Names are never reused within an episode.

    ``reset()`` advances the rule-based traffic until the first CBV is selected; when the last CBV
    leaves while the scenario runs on, ``step()`` advances until the next selection, whose agents
    appear in that step's dicts. An empty :attr:`agents` list means the episode is over, so
    ``while env.agents:`` runs a whole scenario.

    ## Observation space
    A ``Dict`` of ``Box`` arrays in the CBV's frame, see :mod:`rift_env.features.observation`.

    ## Action space
    ``"trajectory"`` (default): ``Box((80, 2))`` points in the CBV frame, 0.1 s apart (``(80, 6)``
    with headings and velocities is accepted too); ``"candidates"``: ``Discrete(G)``, one of the ``G``
    candidate trajectories given in the observation (:mod:`rift_env.candidates`); ``"continuous"``:
    ``Box(-1, 1, (2,))`` normalised acceleration and steering. See :mod:`rift_env.envs.actions`.

    ## Rewards
    The state-wise reward model of SPEC section 8 on the real step (``reward_style``).

    ## Errors
    ``step()`` is transactional: every agent's action and the ``av_policy`` output are validated
    before anything changes, so a :class:`ValueError` (naming the agent or callable) leaves the
    episode exactly as it was and the step can be retried. An error raised after the simulation has
    advanced (e.g. by ``candidate_generator`` while building the new observations) ends the episode:
    the next ``step()`` raises until ``reset()``.

    ## Arguments
    ``config`` (an :class:`~rift_env.config.EnvConfig`) and/or keyword overrides of its fields;
    ``render_mode`` "human" or "rgb_array". A config that can never select a CBV (no agents, ever) is
    refused with the reason (:func:`rift_env.config.cbv_selection_problems`).

    ## Version History
    * v0: Intersection scenario.
    """

    metadata = {"name": "rift_intersection_v0", "render_modes": list(RENDER_MODES), "render_fps": 10,
                "is_parallelizable": True}

    def __init__(self, config: EnvConfig | None = None, render_mode: str | None = None, **overrides: Any) -> None:
        if render_mode is not None and render_mode not in RENDER_MODES:
            raise ValueError(f"render_mode must be one of {list(RENDER_MODES)} or None, got {render_mode!r}")
        self.config = make_config(config, **overrides)
        slug = "".join(c if c.isalnum() else "_" for c in self.config.scenario).lower()
        self.metadata = {**type(self).metadata, "name": f"rift_{slug}_v0"}
        self.render_mode = render_mode
        self.sim = RiftSimulation(self.config)
        self.sim.check_cbv_selection()
        self.possible_agents = [agent_name(i) for i in range(1, self.config.max_vehicle_ids)]
        self.agents: list[str] = []
        self._observation_space = observation_space(self.config)
        self._obs_spaces: dict[str, spaces.Space] = {}
        self._act_spaces: dict[str, spaces.Space] = {}
        self._seed_rng = np.random.default_rng()
        self._renderer = None
        self.episode_seed: int | None = None
        self._failure: str | None = None
        self.fast_forward_frames: list[np.ndarray] = []
        """In "rgb_array" mode, the frames of the steps the last ``reset``/``step`` advanced on its own
        (no CBV yet), oldest first; ``render()`` gives the frame after them."""

    # --- spaces (one cached object per agent) ----------------------------------------------------
    def observation_space(self, agent: str) -> spaces.Space:
        if agent not in self._obs_spaces:
            vehicle_of(agent)
            self._obs_spaces[agent] = self._observation_space
        return self._obs_spaces[agent]

    def action_space(self, agent: str) -> spaces.Space:
        """The agent's action space (one cached object per agent). A space first asked for during an
        episode is seeded from the episode's seed and the agent's vehicle id, so that sampling is
        reproducible also for CBVs that appear mid-episode."""
        if agent not in self._act_spaces:
            vehicle_id = vehicle_of(agent)
            space = action_space(self.config)
            if self.episode_seed is not None:
                space.seed(int(np.random.SeedSequence([self.episode_seed, vehicle_id]).generate_state(1)[0]))
            self._act_spaces[agent] = space
        return self._act_spaces[agent]

    # --- episode ---------------------------------------------------------------------------------
    def reset(self, seed: int | None = None, options: dict | None = None) -> tuple[dict, dict]:
        """Start an episode; ``seed``: None or an integer in ``[0, 2**63)`` (ValueError otherwise)."""
        if seed is not None:
            seed = check_seed(seed)
            self._seed_rng = np.random.default_rng(seed)
            self.episode_seed = seed
        else:
            self.episode_seed = int(self._seed_rng.integers(2**31 - 1))
        self.fast_forward_frames = []
        self._failure = None
        self.agents = []
        ids = self.sim.reset(self.episode_seed)
        self.agents = [agent_name(i) for i in ids]
        observations = {agent_name(i): self.sim.agent_observation(i) for i in ids}
        infos = {agent_name(i): self._new_agent_info(i) for i in ids}
        if self.render_mode == "human":
            self.render()
        return observations, infos

    def _new_agent_info(self, vehicle_id: int) -> dict:
        return {"vehicle_id": vehicle_id, "time_s": self.sim.world.time_s,
                "selection": self.sim.world.cbvs[vehicle_id].selection.as_info()}

    def step(self, actions: dict[str, Any]) -> tuple[dict, dict, dict, dict, dict]:
        """Advance one step with an action for every agent in :attr:`agents` (see "Errors" above)."""
        if self._failure is not None:
            raise RuntimeError(f"the episode ended when a step failed after the simulation had advanced "
                               f"({self._failure}); call reset()")
        if not self.agents:
            raise RuntimeError("the episode is over (no agents); call reset()")
        if not isinstance(actions, Mapping):
            raise ValueError(f"actions must be a dict from agent name to action, got {type(actions).__name__}; "
                             f"acting agents: {self.agents}")
        acting = set(self.agents)
        unknown = [a for a in actions if a not in acting]
        if unknown:
            raise ValueError(f"actions given for agents that are not acting: {unknown}; acting agents: {self.agents}")
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise ValueError(f"no action given for agent(s) {missing}")
        sim = self.sim
        # Validate and convert everything first; nothing changes until sim.apply.
        plans = [sim.plan_control(vehicle_of(a), actions[a], self.config.action_type, a) for a in self.agents]
        av_plan = sim.plan_av()
        try:
            return self._advance(plans, av_plan)
        except BaseException as exc:
            self._failure = f"{type(exc).__name__}: {exc}"
            self.agents = []
            raise

    def _advance(self, plans: list, av_plan) -> tuple[dict, dict, dict, dict, dict]:
        sim, world = self.sim, self.sim.world
        self.fast_forward_frames = []
        events = sim.apply(plans, av_plan)
        crashed = {i for pair in events.collisions for i in pair}
        obs, rewards, terms, truncs, infos = {}, {}, {}, {}, {}
        for agent in self.agents:
            vid = vehicle_of(agent)
            features = sim.step_features(vid, vid in crashed)
            obs[agent] = sim.agent_observation(vid)
            rewards[agent] = float(sim.reward_model(features))
            infos[agent] = sim.step_info(vid, features)
            released = events.released.get(vid)
            terms[agent] = released is not None
            truncs[agent] = released is None and world.scenario_over
            if released is not None:
                infos[agent]["release_reason"] = released
        for vid in events.new_cbvs:
            self._add_new_agent(vid, obs, rewards, terms, truncs, infos)
        remaining = [a for a in self.agents if not (terms[a] or truncs[a])] + [agent_name(i) for i in events.new_cbvs]
        if not remaining and not world.scenario_over:
            world.flush_removals()
            while not world.cbvs and not world.scenario_over:
                if self.render_mode == "rgb_array":
                    self.fast_forward_frames.append(self.render())
                elif self.render_mode == "human":
                    self.render()
                idle = sim.advance({})
                for vid in idle.new_cbvs:
                    self._add_new_agent(vid, obs, rewards, terms, truncs, infos)
                    remaining.append(agent_name(vid))
        if world.scenario_over:
            for agent in remaining:  # selected at the very last step
                truncs[agent] = True
            remaining = []
            for agent in infos:
                infos[agent]["scenario_end_reason"] = world.end_reason
        self.agents = remaining
        if self.render_mode == "human":
            self.render()
        return obs, rewards, terms, truncs, infos

    def _add_new_agent(self, vid: int, obs: dict, rewards: dict, terms: dict, truncs: dict, infos: dict) -> None:
        agent = agent_name(vid)
        obs[agent] = self.sim.agent_observation(vid)
        rewards[agent], terms[agent], truncs[agent] = 0.0, False, False
        infos[agent] = self._new_agent_info(vid)

    def forward_simulate(self, agent: str, trajectories, horizon: int = 40, gamma: float = 0.98,
                         inflation: float = 1.1, line_of=None) -> RolloutResult:
        """Roll out candidate trajectories of an acting agent without changing the simulation (SPEC 7).

        Args:
            agent: an agent in :attr:`agents`.
            trajectories: ``(G, T, 2 | 6)`` candidates in the agent's frame, as trajectory actions
                (``T >= horizon``).
            horizon: steps to roll out (at most 80).
            gamma: discount of the returns.
            inflation: scale of the boxes in the collision test.
            line_of: ``(G,)`` reference line of each candidate (default: the nearest line).

        Returns:
            A :class:`~rift_env.sim.forward.RolloutResult` (world frame).
        """
        if agent not in self.agents:
            raise ValueError(f"{agent!r} is not acting; acting agents: {self.agents}")
        return self.sim.forward_simulate(vehicle_of(agent), trajectories, horizon=horizon, gamma=gamma,
                                         inflation=inflation, line_of=line_of, agent=agent)

    @property
    def unwrapped(self) -> RiftParallelEnv:
        return self


def parallel_env(scenario: str = "intersection", render_mode: str | None = None, **overrides: Any) -> RiftParallelEnv:
    """The PettingZoo ``ParallelEnv`` of a scenario (keyword overrides of :class:`EnvConfig` fields)."""
    return RiftParallelEnv(render_mode=render_mode, scenario=scenario, **overrides)
