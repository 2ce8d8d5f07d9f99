"""The PettingZoo view: agents are the CBVs (SPEC section 9.2)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, cast

import numpy as np
from gymnasium import spaces
from pettingzoo import AECEnv, ParallelEnv
from pettingzoo.utils.conversions import parallel_to_aec_wrapper
from pettingzoo.utils.wrappers import OrderEnforcingWrapper

from rift_env.config import EnvConfig, PolicyArgument, make_config
from rift_env.envs.actions import action_space
from rift_env.envs.core import AGENT_PREFIX, RiftSimulation, agent_name, check_seed, vehicle_of
from rift_env.features.observation import observation_space, space_copy
from rift_env.render.renderer import RenderingMixin
from rift_env.sim.forward import DEFAULT_FORWARD, PendingRollout, RolloutResult

RENDER_MODES = ("human", "rgb_array")
MAX_CYCLES_REASON = "max_cycles"
"""``scenario_end_reason`` of an episode ended by ``max_cycles``."""


def max_cbv_vehicle_id(cfg: EnvConfig) -> int:
    """The largest vehicle id that can become a CBV in an episode under ``cfg``.

    The AV is vehicle 0 and the initial background vehicles are ``1 .. num_vehicles``; afterwards the
    world lets at most one vehicle enter per step (``World._spawn_at_entrance``) and selects CBVs only
    in steps before the one that ends a full-length scenario, so no CBV's id exceeds
    ``num_vehicles + episode_steps - 1``; nor ``max_vehicle_ids - 1``, the world's cap.
    """
    return min(cfg.traffic.max_vehicle_ids - 1, cfg.traffic.num_vehicles + max(cfg.episode_steps - 1, 0))


def slot_name(slot: int) -> str:
    """The agent name of a slot (``agent_ids="slots"``), e.g. ``cbv_0``."""
    return f"{AGENT_PREFIX}{slot}"


def _derived_seed(*entropy: int) -> int:
    return int(np.random.SeedSequence(list(entropy)).generate_state(1)[0])


@dataclass
class _Acted:
    """What one CBV that acted in a step reports."""

    vehicle_id: int
    observation: Any
    reward: float
    info: dict
    release: str | None


class RiftParallelEnv(RenderingMixin, ParallelEnv):
    """AV-centric closed-loop traffic whose critical background vehicles are the agents.

    ## Description
    One AV drives its route through the scenario among rule-based BVs. Every 0.2 s the simulator
    selects critical BVs by route-level interaction analysis and hands each to an agent, which then
    controls it until it collides (removed), reaches the end of its route (handed back to the
    rule-based driver), or the scenario ends. A CBV that leaves its lane (even far off the road) stays
    with its agent: its off-road steps count in the off-road rate and its reward.

    ``reset()`` advances the rule-based traffic until the first CBV is selected; when the last CBV
    leaves while the scenario runs on, ``step()`` advances until the next selection, whose CBVs appear
    in that step's dicts. An empty :attr:`agents` list means the episode is over, so
    ``while env.agents:`` runs a whole scenario.

    ## Agents
    ``agent_ids="vehicles"`` (default): one agent ``"cbv_<vehicle id>"`` per CBV, acting from its
    selection until it leaves: terminated when its CBV collides or reaches its route's end
    (info ``release_reason``), truncated when the scenario ends. Names are never reused within an
    episode. :attr:`possible_agents` holds every vehicle id that can become a CBV under the config
    (:func:`max_cbv_vehicle_id`).

    ``agent_ids="slots"``: the agents are ``cbv_0 .. cbv_<max_cbvs - 1>``, all present from
    ``reset()`` until the scenario ends, as vector-env and MARL libraries with fixed agents expect.
    Each slot holds at most one CBV at a time. A slot without a CBV observes zeros with ``active`` 0
    (in the observation and the info), gets reward 0, and its action is ignored (it may be omitted).
    When a slot's CBV leaves, that step's reward is the CBV's last one and ``info["released"]`` holds
    the CBV's last step info, its ``release_reason`` and ``final_observation``; a slot handed to a
    new CBV says so with ``info["new_cbv"] = True`` and observes the new CBV (this can happen in the
    step its previous CBV left). New CBVs take the free slots in increasing order.

    ## Episode end
    The scenario ends by time limit, the AV reaching its goal, colliding or being blocked, or after
    ``max_cycles`` steps. In that step every agent still in the dicts reports
    ``info["scenario_end_reason"]`` and :attr:`agents` becomes empty. The rule for the flags, the
    same in both modes: an agent whose own CBV ended in that step (``agent_ids="vehicles"``) is
    terminated, and every other agent is truncated, so "no agent left" (``not env.agents``) is the
    episode end that wrappers read. CBVs selected in the very step the scenario ends appear once,
    truncated, with their first observation.

    ## Observation space
    One CBV's observation in its frame, see :mod:`rift_env.features.observation`, in the
    ``observation_layout``: "nested" or "flat" ``Dict`` of ``Box``, or "box", a single ``Box``
    (:mod:`rift_env.features.layout`). Each agent's spaces are their own objects, seeded from the
    episode's seed when the agent appears (or, for slots, at every reset), so that sampling is
    reproducible for agents that appear mid-episode too.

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
    ``config`` (an :class:`~rift_env.config.EnvConfig`) and/or keyword overrides of its fields, flat
    (``max_cbvs=3``) or by section (``traffic=TrafficConfig(...)``, see
    :func:`~rift_env.config.make_config`); ``render_mode`` "human" or "rgb_array";
    ``candidate_generator`` and ``av_policy`` (and ``background_cbv_policy``, which only the Gymnasium
    view runs): callables or import paths ``"module:attr"`` (:mod:`rift_env.config.policies`). A config
    that can never select a CBV (no agents, ever) is refused with the reason
    (:func:`rift_env.config.cbv_selection_problems`).

    ## Version History
    * v0: Intersection scenario.
    """

    metadata = {"name": "rift_intersection_v0", "render_modes": list(RENDER_MODES), "render_fps": 10,
                "is_parallelizable": True}

    def __init__(self, config: EnvConfig | None = None, render_mode: str | None = None, *,
                 candidate_generator: PolicyArgument = None, av_policy: PolicyArgument = None,
                 background_cbv_policy: PolicyArgument = None, **overrides: Any) -> None:
        if render_mode is not None and render_mode not in RENDER_MODES:
            raise ValueError(f"render_mode must be one of {list(RENDER_MODES)} or None, got {render_mode!r}")
        self.config = make_config(config, **overrides)
        slug = "".join(c if c.isalnum() else "_" for c in self.config.scenario).lower()
        self.metadata = {**type(self).metadata, "name": f"rift_{slug}_v0"}
        self.render_mode = render_mode
        self.sim = RiftSimulation(self.config, candidate_generator=candidate_generator, av_policy=av_policy,
                                  background_cbv_policy=background_cbv_policy)
        self.sim.check_cbv_selection()
        self.slots = self.config.agent_ids == "slots"
        max_cbvs = self.config.cbv.max_cbvs
        if self.slots:
            self.possible_agents = [slot_name(k) for k in range(max_cbvs)]
        else:
            self.possible_agents = [agent_name(i) for i in range(1, max_cbv_vehicle_id(self.config) + 1)]
        self._possible = frozenset(self.possible_agents)
        self.agents: list[str] = []
        self._observation_space = observation_space(self.config)
        self._obs_spaces: dict[str, spaces.Space] = {}
        self._act_spaces: dict[str, spaces.Space] = {}
        self._slot_vehicle: list[int | None] = [None] * max_cbvs
        self._seed_rng = np.random.default_rng()
        self._renderer = None
        self._cycles = 0
        self.episode_seed: int | None = None
        self._failure: str | None = None
        self.fast_forward_frames: list[np.ndarray] = []
        """In "rgb_array" mode, the frames of the steps the last ``reset``/``step`` advanced on its own
        (no CBV yet), oldest first; ``render()`` gives the frame after them."""

    # --- agents and spaces -----------------------------------------------------------------------
    def _check_agent(self, agent: str) -> None:
        if agent not in self._possible:
            if self.slots:
                raise ValueError(f"{agent!r} is not an agent of this env; agents: {self.possible_agents}")
            vehicle_of(agent)  # names the expected format
            raise ValueError(f"{agent!r} is not a possible agent: vehicle ids of CBVs are in "
                             f"[1, {len(self.possible_agents)}] under this config")

    def observation_space(self, agent: str) -> spaces.Space:
        """The agent's observation space (one object per agent, see "Observation space")."""
        space = self._obs_spaces.get(agent)
        if space is None:
            self._check_agent(agent)
            space = self._obs_spaces[agent] = space_copy(self._observation_space)
        return space

    def action_space(self, agent: str) -> spaces.Space:
        """The agent's action space (one object per agent, seeded when the agent appears)."""
        space = self._act_spaces.get(agent)
        if space is None:
            self._check_agent(agent)
            space = self._act_spaces[agent] = action_space(self.config)
        return space

    def _seed_spaces(self, agent: str, key: int) -> None:
        """Seed the agent's spaces from the episode's seed and ``key`` (vehicle id or slot)."""
        assert self.episode_seed is not None  # set by reset()
        self.action_space(agent).seed(_derived_seed(self.episode_seed, key))
        self.observation_space(agent).seed(_derived_seed(self.episode_seed, key, 1))

    def vehicle_of(self, agent: str) -> int | None:
        """The vehicle id an agent drives now (None for an empty slot)."""
        self._check_agent(agent)
        return self._slot_vehicle[self.possible_agents.index(agent)] if self.slots else vehicle_of(agent)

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
        self._cycles = 0
        self.agents = []
        ids = self.sim.reset(self.episode_seed)
        if self.slots:
            self._slot_vehicle = [None] * self.config.cbv.max_cbvs
            self._slot_vehicle[:len(ids)] = ids
            observations, infos = {}, {}
            for k, agent in enumerate(self.possible_agents):
                vid = self._slot_vehicle[k]
                if vid is None:
                    observations[agent], infos[agent] = self.sim.empty_observation(), self._empty_slot_info()
                else:
                    observations[agent] = self.sim.agent_observation(vid)
                    infos[agent] = {**self._new_agent_info(vid), "active": True, "new_cbv": True}
                self._seed_spaces(agent, k)
            self.agents = list(self.possible_agents)
        else:
            self.agents = [agent_name(i) for i in ids]
            observations = {agent_name(i): self.sim.agent_observation(i) for i in ids}
            infos = {agent_name(i): self._new_agent_info(i) for i in ids}
            for i in ids:
                self._seed_spaces(agent_name(i), i)
        if self.render_mode == "human":
            self.render()
        return observations, infos

    def _new_agent_info(self, vehicle_id: int) -> dict:
        return {"vehicle_id": vehicle_id, "time_s": self.sim.world.time_s,
                "selection": self.sim.world.cbvs[vehicle_id].selection.as_info()}

    def _empty_slot_info(self) -> dict:
        return {"active": False, "vehicle_id": None, "time_s": self.sim.world.time_s, "new_cbv": False}

    def step(self, actions: dict[str, Any]) -> tuple[dict, dict, dict, dict, dict]:
        """Advance one step with an action for every agent in :attr:`agents` (see "Errors" above;
        with ``agent_ids="slots"`` the actions of empty slots are ignored and may be omitted)."""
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
        drivers = self._drivers()
        missing = [a for a in drivers if a not in actions]
        if missing:
            raise ValueError(f"no action given for agent(s) {missing}")
        sim = self.sim
        # Validate and convert everything first; nothing changes until sim.apply.
        plans = [sim.plan_control(vid, actions[a], self.config.action.action_type, a) for a, vid in drivers.items()]
        av_plan = sim.plan_av()
        try:
            return self._advance(plans, av_plan, drivers)
        except BaseException as exc:
            self._failure = f"{type(exc).__name__}: {exc}"
            self.agents = []
            raise

    def _drivers(self) -> dict[str, int]:
        """Agent -> vehicle id of every agent that drives a CBV now."""
        if self.slots:
            return {slot_name(k): vid for k, vid in enumerate(self._slot_vehicle) if vid is not None}
        return {a: vehicle_of(a) for a in self.agents}

    def _advance(self, plans: list, av_plan, drivers: dict[str, int]) -> tuple[dict, dict, dict, dict, dict]:
        sim, world = self.sim, self.sim.world
        self.fast_forward_frames = []
        events = sim.apply(plans, av_plan)
        self._cycles += 1
        crashed = {i for pair in events.collisions for i in pair}
        acted = []
        for vid in drivers.values():
            features = sim.step_features(vid, vid in crashed)
            info = sim.step_info(vid, features)
            release = events.released.get(vid)
            if release is not None:
                info["release_reason"] = release
            acted.append(_Acted(vid, sim.agent_observation(vid), float(sim.reward_model(features)), info, release))
        new = list(events.new_cbvs)
        max_cycles = self.config.episode.max_cycles
        cycles_over = max_cycles is not None and self._cycles >= max_cycles
        continuing = [a for a in acted if a.release is None]
        if not continuing and not new and not world.scenario_over and not cycles_over:
            world.flush_removals()
            if self.render_mode == "rgb_array":
                new.extend(sim.fast_forward(lambda: self.fast_forward_frames.append(cast(np.ndarray, self.render()))))
            else:
                new.extend(sim.fast_forward(self.render if self.render_mode == "human" else None))
        over = world.scenario_over or cycles_over
        end_reason = world.end_reason if world.scenario_over else (MAX_CYCLES_REASON if over else None)
        if over:
            sim.end_scenario(cast(str, end_reason))
        firsts = {vid: (sim.agent_observation(vid), self._new_agent_info(vid)) for vid in new}
        out = self._slot_outputs(acted, firsts, over) if self.slots else self._vehicle_outputs(acted, firsts, over)
        if over:
            for info in out[4].values():
                info["scenario_end_reason"] = end_reason
        if self.render_mode == "human":
            self.render()
        return out

    def _vehicle_outputs(self, acted: list[_Acted], firsts: dict, over: bool) -> tuple[dict, dict, dict, dict, dict]:
        obs, rewards, terms, truncs, infos = {}, {}, {}, {}, {}
        for a in acted:
            agent = agent_name(a.vehicle_id)
            obs[agent], rewards[agent], infos[agent] = a.observation, a.reward, a.info
            terms[agent] = a.release is not None
            truncs[agent] = a.release is None and over
        for vid, (first, info) in firsts.items():
            agent = agent_name(vid)
            obs[agent], rewards[agent], terms[agent], truncs[agent], infos[agent] = first, 0.0, False, over, info
            self._seed_spaces(agent, vid)
        self.agents = [] if over else [a for a in obs if not (terms[a] or truncs[a])]
        return obs, rewards, terms, truncs, infos

    def _slot_outputs(self, acted: list[_Acted], firsts: dict, over: bool) -> tuple[dict, dict, dict, dict, dict]:
        by_vehicle: dict[int | None, _Acted] = {a.vehicle_id: a for a in acted}
        obs, rewards, infos = {}, {}, {}
        for k, agent in enumerate(self.possible_agents):
            a = by_vehicle.get(self._slot_vehicle[k])
            if a is None:
                obs[agent], rewards[agent], infos[agent] = self.sim.empty_observation(), 0.0, self._empty_slot_info()
            elif a.release is None:
                obs[agent], rewards[agent] = a.observation, a.reward
                infos[agent] = {**a.info, "active": True, "new_cbv": False}
            else:
                obs[agent], rewards[agent] = self.sim.empty_observation(), a.reward
                infos[agent] = {**self._empty_slot_info(), "released": {**a.info, "final_observation": a.observation}}
                self._slot_vehicle[k] = None
        for vid, (first, info) in firsts.items():
            if None not in self._slot_vehicle:
                raise RuntimeError(f"CBV {vid} was selected while all {len(self._slot_vehicle)} slots hold a CBV "
                                   "(the world selects at most max_cbvs)")
            k = self._slot_vehicle.index(None)
            agent = self.possible_agents[k]
            self._slot_vehicle[k] = vid
            obs[agent] = first
            infos[agent] = {**info, "active": True, "new_cbv": True,
                            **({"released": infos[agent]["released"]} if "released" in infos[agent] else {})}
        terms = dict.fromkeys(self.possible_agents, False)
        truncs = dict.fromkeys(self.possible_agents, over)
        self.agents = [] if over else list(self.possible_agents)
        return obs, rewards, terms, truncs, infos

    def _driver_of(self, agent: str) -> int:
        """The vehicle id of the CBV that ``agent`` drives.

        Raises:
            ValueError: naming the agents that drive CBVs, when ``agent`` drives none.
        """
        drivers = self._drivers() if self.agents else {}
        if agent not in drivers:
            raise ValueError(f"{agent!r} is not driving a CBV; agents driving CBVs: {sorted(drivers)}")
        return drivers[agent]

    def forward_simulate(self, agent: str, trajectories, horizon: int = DEFAULT_FORWARD.horizon,
                         gamma: float = DEFAULT_FORWARD.gamma,
                         inflation: float = DEFAULT_FORWARD.inflation, line_of=None) -> RolloutResult:
        """Roll out candidate trajectories of an acting agent without changing the simulation (SPEC 7).

        Args:
            agent: an agent in :attr:`agents` that drives a CBV.
            trajectories: ``(G, T, 2 | 6)`` candidates in the agent's frame, as trajectory actions
                (``T >= horizon``).
            horizon: steps to roll out (at most 80).
            gamma: discount of the returns.
            inflation: scale of the boxes in the collision test.
            line_of: ``(G,)`` reference line of each candidate (default: the nearest line).

        Returns:
            A :class:`~rift_env.sim.forward.RolloutResult` (world frame).
        """
        return self.prepare_rollout(agent, trajectories, horizon, gamma, inflation, line_of).run()

    def prepare_rollout(self, agent: str, trajectories, horizon: int = DEFAULT_FORWARD.horizon,
                        gamma: float = DEFAULT_FORWARD.gamma, inflation: float = DEFAULT_FORWARD.inflation,
                        line_of=None) -> PendingRollout:
        """:meth:`forward_simulate` of the scene as it is now, to run later: the inputs are checked and
        copied now, and :meth:`PendingRollout.run <rift_env.sim.forward.PendingRollout.run>` (after any
        number of env steps, or in another process) gives the result that :meth:`forward_simulate` gives
        now. Same arguments and errors."""
        return self.sim.prepare_rollout(self._driver_of(agent), trajectories, horizon=horizon, gamma=gamma,
                                        inflation=inflation, line_of=line_of, agent=agent)

    def rule_based_plan(self, agent: str, horizon: int = 40, target_speed: float | None = None):
        """What the rule-based driver of the BVs would do over ``horizon`` steps in the place of an acting
        agent's CBV, on the CBV's route, with junction and merge yielding
        (:func:`rift_env.policies.rule_based_plan`): the teacher of SFT, RTR and RS. Changes nothing.

        Args:
            agent: an agent in :attr:`agents` that drives a CBV.
            horizon: steps (0.1 s each).
            target_speed: the speed to aim at [m/s] (None: the vehicle's driver's own).

        Returns:
            A :class:`~rift_env.policies.RuleBasedPlan` (speeds, distances, ``mean_speed``).
        """
        return self.sim.rule_based_plan(self._driver_of(agent), horizon, target_speed)

    @property
    def unwrapped(self) -> RiftParallelEnv:
        """This env (it wraps nothing)."""
        return self


def parallel_env(scenario: str = "intersection", render_mode: str | None = None, **overrides: Any) -> RiftParallelEnv:
    """The PettingZoo ``ParallelEnv`` of a scenario: ``overrides`` are the keywords of
    :class:`RiftParallelEnv` (config fields, flat or by section, and the policies)."""
    return RiftParallelEnv(render_mode=render_mode, scenario=scenario, **overrides)


def raw_env(scenario: str = "intersection", render_mode: str | None = None, **overrides: Any) -> AECEnv:
    """The AEC view of :func:`parallel_env` by PettingZoo's standard conversion
    (``parallel_to_aec_wrapper``), without the order-enforcing wrapper."""
    return parallel_to_aec_wrapper(parallel_env(scenario, render_mode=render_mode, **overrides))


def env(scenario: str = "intersection", render_mode: str | None = None, **overrides: Any) -> AECEnv:
    """The PettingZoo AEC env of a scenario: :func:`raw_env` in PettingZoo's ``OrderEnforcingWrapper``
    (as ``pettingzoo.utils.parallel_to_aec`` builds it)."""
    return OrderEnforcingWrapper(raw_env(scenario, render_mode=render_mode, **overrides))
