"""The Gymnasium view: one episode is the life of one CBV (SPEC section 9.1)."""

from __future__ import annotations

from typing import Any

import gymnasium as gym

from rift_env.config import EnvConfig, make_config
from rift_env.envs.actions import action_space
from rift_env.envs.core import RiftSimulation
from rift_env.features.observation import observation_space
from rift_env.policies import ReferenceLineFollower
from rift_env.render.renderer import RenderingMixin
from rift_env.sim.forward import RolloutResult

RENDER_MODES = ("human", "rgb_array")


class RiftGymEnv(RenderingMixin, gym.Env):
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
    (40 s, the AV at its goal, the AV collided or blocked for more than 3 s).

    ## Arguments
    ``config`` and/or keyword overrides of :class:`~rift_env.config.EnvConfig` fields, ``render_mode``.

    ## Version History
    * v0: Intersection scenario.
    """

    metadata = {"render_modes": list(RENDER_MODES), "render_fps": 10}

    def __init__(self, render_mode: str | None = None, config: EnvConfig | None = None, **overrides: Any) -> None:
        if render_mode is not None and render_mode not in RENDER_MODES:
            raise ValueError(f"render_mode must be one of {list(RENDER_MODES)} or None, got {render_mode!r}")
        self.config = make_config(config, **overrides)
        self.render_mode = render_mode
        self.sim = RiftSimulation(self.config)
        self.observation_space = observation_space(self.config)
        self.action_space = action_space(self.config)
        # Background CBVs act with continuous controls when the agent does, with trajectories otherwise.
        self.background_action_type = "continuous" if self.config.action_type == "continuous" else "trajectory"
        self.background_policy = self.config.background_cbv_policy or ReferenceLineFollower(
            action_type=self.background_action_type, horizon=self.config.trajectory_length, dt=self.config.dt,
            max_acceleration=self.config.max_acceleration, max_steering=self.config.max_steering)
        self.ego: int | None = None
        self._done = True
        self._renderer = None

    def forward_simulate(self, trajectories, horizon: int = 40, gamma: float = 0.98, inflation: float = 1.1,
                         line_of=None) -> RolloutResult:
        """Roll out candidate trajectories ``(G, T, 2 | 6)`` (the agent's frame) of the agent's CBV without
        changing the simulation; see :meth:`rift_env.RiftParallelEnv.forward_simulate`."""
        if self._done or self.ego is None:
            raise RuntimeError("the episode is over; call reset()")
        return self.sim.forward_simulate(self.ego, trajectories, horizon=horizon, gamma=gamma, inflation=inflation,
                                         line_of=line_of, agent="the agent's CBV")

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[dict, dict]:
        super().reset(seed=seed)
        episode_seed = int(seed) if seed is not None else int(self.np_random.integers(2**31 - 1))
        ids = self.sim.reset(episode_seed)
        self.ego = ids[0]
        self._done = False
        info = {"vehicle_id": self.ego, "time_s": self.sim.world.time_s, "episode_seed": episode_seed,
                "selection": self.sim.world.cbvs[self.ego].selection.as_info()}
        if self.render_mode == "human":
            self.render()
        return self.sim.agent_observation(self.ego), info

    def step(self, action: Any) -> tuple[dict, float, bool, bool, dict]:
        if self._done or self.ego is None:
            raise RuntimeError("the episode is over; call reset()")
        sim, world, cfg = self.sim, self.sim.world, self.config
        controls = {self.ego: sim.control(self.ego, action, cfg.action_type, "the agent's CBV")}
        for vid in world.cbvs:
            if vid != self.ego:
                controls[vid] = sim.control(vid, self.background_policy(sim.observe(vid)),
                                            self.background_action_type, f"background CBV {vid}")
        events = sim.advance(controls)
        crashed = {i for pair in events.collisions for i in pair}
        features = sim.step_features(self.ego, self.ego in crashed)
        obs = sim.agent_observation(self.ego)
        reward = float(sim.reward_model(features))
        info = sim.step_info(self.ego, features)
        release = events.released.get(self.ego)
        terminated = release is not None
        truncated = not terminated and world.scenario_over
        if release is not None:
            info["release_reason"] = release
        if world.scenario_over:
            info["scenario_end_reason"] = world.end_reason
        self._done = terminated or truncated
        if self.render_mode == "human":
            self.render()
        return obs, reward, terminated, truncated, info
