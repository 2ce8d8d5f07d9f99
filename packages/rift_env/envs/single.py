"""The Gymnasium view: one episode is the life of one CBV (SPEC section 9.1)."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from rift_env.config import EnvConfig, PolicyArgument, make_config
from rift_env.envs.actions import action_space
from rift_env.envs.core import RiftSimulation, check_seed
from rift_env.features.observation import observation_space
from rift_env.policies import ReferenceLineFollower
from rift_env.render.renderer import RenderingMixin
from rift_env.sim.forward import DEFAULT_FORWARD, RolloutResult

RENDER_MODES = ("human", "rgb_array")


class RiftGymEnv(RenderingMixin, gym.Env):  # type: ignore[misc]  # (render: see RenderingMixin)
    """A single critical background vehicle (CBV) in AV-centric closed-loop traffic.

    ## Description
    ``reset()`` builds a scenario (one AV on its route among rule-based BVs) and advances it until a
    CBV is selected by route-level interaction analysis; the agent then drives that CBV. With
    ``max_cbvs > 1`` other CBVs may be selected meanwhile; ``background_cbv_policy`` drives them
    (default: :class:`~rift_env.policies.ReferenceLineFollower`) from their nested observations, its
    actions read as continuous controls when ``action_type="continuous"`` and as trajectories
    otherwise.

    ## Observation space
    A ``Dict`` of ``Box`` arrays in the CBV's frame (:mod:`rift_env.features.observation`).

    ## Action space
    ``"trajectory"`` (default) ``Box((80, 2))``, ``"candidates"`` ``Discrete(G)`` over the candidates in
    the observation, or ``"continuous"`` ``Box(-1, 1, (2,))`` (:mod:`rift_env.envs.actions`).

    ## Rewards
    The state-wise reward model of SPEC section 8 on the real step (``reward_style``).

    ## Episode End
    Terminated when the CBV collides or reaches the end of its route; truncated when the scenario ends
    (40 s, the AV at its goal, the AV collided or blocked for more than 3 s) or after ``max_cycles``
    steps (info ``scenario_end_reason="max_cycles"``).

    ## Errors
    ``step()`` is transactional: the agent's action, every background CBV's ``background_cbv_policy``
    output and the ``av_policy`` output are validated before anything changes, so a
    :class:`ValueError` (naming the agent or callable) leaves the episode as it was. An error raised
    after the simulation has advanced ends the episode (the next ``step()`` raises until ``reset()``).

    ## Arguments
    ``config`` and/or keyword overrides of :class:`~rift_env.config.EnvConfig` fields, flat or by
    section (:func:`~rift_env.config.make_config`), ``render_mode``, and the policies
    ``candidate_generator``, ``av_policy`` and ``background_cbv_policy``: callables or import paths
    ``"module:attr"`` (:mod:`rift_env.config.policies`; a path keeps ``env.spec`` serialisable).
    A config that can never select a CBV is refused with the reason
    (:func:`rift_env.config.cbv_selection_problems`).

    ## Version History
    * v0: Intersection scenario.
    """

    metadata = {"render_modes": list(RENDER_MODES), "render_fps": 10}

    def __init__(self, render_mode: str | None = None, config: EnvConfig | None = None, *,
                 candidate_generator: PolicyArgument = None, av_policy: PolicyArgument = None,
                 background_cbv_policy: PolicyArgument = None, **overrides: Any) -> None:
        if render_mode is not None and render_mode not in RENDER_MODES:
            raise ValueError(f"render_mode must be one of {list(RENDER_MODES)} or None, got {render_mode!r}")
        self.config = make_config(config, **overrides)
        if self.config.agent_ids != "vehicles":
            raise ValueError(f"agent_ids={self.config.agent_ids!r} applies to the PettingZoo view "
                             "(rift_env.parallel_env); the Gymnasium view follows one CBV, agent_ids='vehicles'")
        self.render_mode = render_mode
        self.sim = RiftSimulation(self.config, candidate_generator=candidate_generator, av_policy=av_policy,
                                  background_cbv_policy=background_cbv_policy)
        self.sim.check_cbv_selection()
        self.observation_space = observation_space(self.config)
        self.action_space = action_space(self.config)
        act = self.config.action
        # Background CBVs act with continuous controls when the agent does, with trajectories otherwise.
        self.background_action_type = "continuous" if act.action_type == "continuous" else "trajectory"
        given = self.sim.policies.background_cbv_policy
        self.background_policy = given or ReferenceLineFollower(
            action_type=self.background_action_type, horizon=act.trajectory_length, dt=self.config.episode.dt,
            max_acceleration=act.max_acceleration, max_steering=act.max_steering)
        self.background_source = ("background_cbv_policy" if given is not None
                                  else "the default background policy (background_cbv_policy=None)")
        self.ego: int | None = None
        self._done = True
        self._failure: str | None = None
        self._renderer = None
        self._cycles = 0

    def forward_simulate(self, trajectories, horizon: int = DEFAULT_FORWARD.horizon,
                         gamma: float = DEFAULT_FORWARD.gamma, inflation: float = DEFAULT_FORWARD.inflation,
                         line_of=None) -> RolloutResult:
        """Roll out candidate trajectories ``(G, T, 2 | 6)`` (the agent's frame) of the agent's CBV without
        changing the simulation; see :meth:`rift_env.RiftParallelEnv.forward_simulate`."""
        if self._done or self.ego is None:
            raise RuntimeError("the episode is over; call reset()")
        return self.sim.forward_simulate(self.ego, trajectories, horizon=horizon, gamma=gamma, inflation=inflation,
                                         line_of=line_of, agent="the agent's CBV")

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[dict | np.ndarray, dict]:
        """Start an episode; ``seed``: None or an integer in ``[0, 2**63)`` (ValueError otherwise)."""
        seed = check_seed(seed) if seed is not None else None
        self._done, self._failure = True, None
        super().reset(seed=seed)
        episode_seed = int(seed) if seed is not None else int(self.np_random.integers(2**31 - 1))
        ids = self.sim.reset(episode_seed)
        self.ego = ids[0]
        self._done, self._cycles = False, 0
        info = {"vehicle_id": self.ego, "time_s": self.sim.world.time_s, "episode_seed": episode_seed,
                "selection": self.sim.world.cbvs[self.ego].selection.as_info()}
        if self.render_mode == "human":
            self.render()
        return self.sim.agent_observation(self.ego), info

    def step(self, action: Any) -> tuple[dict | np.ndarray, float, bool, bool, dict]:
        """Advance one step (see "Errors" above)."""
        if self._failure is not None:
            raise RuntimeError(f"the episode ended when a step failed after the simulation had advanced "
                               f"({self._failure}); call reset()")
        if self._done or self.ego is None:
            raise RuntimeError("the episode is over; call reset()")
        sim, world, cfg = self.sim, self.sim.world, self.config
        # Validate and convert everything first; nothing changes until sim.apply.
        plans = [sim.plan_control(self.ego, action, cfg.action.action_type, "the agent's CBV")]
        for vid in world.cbvs:
            if vid != self.ego:
                plans.append(sim.plan_control(
                    vid, self.background_policy(sim.observe(vid)), self.background_action_type,
                    f"background CBV {vid}",
                    what=f"{self.background_source}'s {self.background_action_type} action for background CBV {vid}"))
        av_plan = sim.plan_av()
        try:
            return self._advance(plans, av_plan)
        except BaseException as exc:
            self._failure, self._done = f"{type(exc).__name__}: {exc}", True
            raise

    def _advance(self, plans: list, av_plan) -> tuple[dict | np.ndarray, float, bool, bool, dict]:
        sim, world = self.sim, self.sim.world
        assert self.ego is not None  # step() checked it
        events = sim.apply(plans, av_plan)
        crashed = {i for pair in events.collisions for i in pair}
        features = sim.step_features(self.ego, self.ego in crashed)
        obs = sim.agent_observation(self.ego)
        reward = float(sim.reward_model(features))
        info = sim.step_info(self.ego, features)
        release = events.released.get(self.ego)
        self._cycles += 1
        max_cycles = self.config.episode.max_cycles
        cycles_over = max_cycles is not None and self._cycles >= max_cycles
        terminated = release is not None
        truncated = not terminated and (world.scenario_over or cycles_over)
        if release is not None:
            info["release_reason"] = release
        if world.scenario_over:
            info["scenario_end_reason"] = world.end_reason
        elif cycles_over:
            info["scenario_end_reason"] = "max_cycles"
            sim.end_scenario("max_cycles")
        self._done = terminated or truncated
        if self.render_mode == "human":
            self.render()
        return obs, reward, terminated, truncated, info
