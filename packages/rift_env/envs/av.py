"""The AV-training view: the learner drives the AV along its route through RIFT traffic.

``gymnasium.make("RIFT-<Scenario>-AV-v0")`` (e.g. ``RIFT-Intersection-AV-v0``) builds a
:class:`RiftAVEnv`. The simulation is the one behind the other views (:class:`~rift_env.envs.core.RiftSimulation`):
the learner's action reaches the AV through the same conversion as ``av_policy``'s
(:meth:`~rift_env.envs.core.RiftSimulation.plan_av_action`), the background vehicles drive by their
rule-based drivers, and the critical background vehicles (CBVs), selected around the AV by route-level
interaction analysis as in the other views, are driven by ``cbv_policy``.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from rift_env.config import EnvConfig, Policies, PolicyArgument, make_config, resolve_policy
from rift_env.envs.actions import action_space
from rift_env.envs.av_rewards import (
    AVRewardWeights,
    AVStepOutcome,
    RouteProgress,
    av_reward_terms,
    right_of_way_violation,
)
from rift_env.envs.core import PlannedControl, RiftSimulation, check_seed
from rift_env.features.observation import observation_space
from rift_env.metrics.driving import driving_score, uncomfortable
from rift_env.policies import ReferenceLineFollower
from rift_env.render.renderer import RenderingMixin
from rift_env.sim.world import AV_ID

RENDER_MODES = ("human", "rgb_array")
CBV_ACTION_TYPES = ("trajectory", "continuous")
END_REASONS = ("goal", "collision", "offroad", "off_route", "blocked", "time_limit", "max_cycles")
"""Values of ``info["end_reason"]`` at the last step; ``"time_limit"`` and ``"max_cycles"`` truncate,
the others terminate."""
INFRACTIONS = ("collision_vehicle", "right_of_way")
"""Keys of ``info["infractions"]``."""
DRIVING_SCORE_PENALTIES = {"collision_vehicle": "collision_vehicle", "right_of_way": "red_light"}
"""The Bench2Drive infraction whose penalty each infraction gets in ``info["driving_score"]``: a
right-of-way violation is scored as running a red light (the simulator's junctions have no signals)."""
_WORLD_ENDS: dict[str | None, str] = {"av_goal": "goal", "av_collision": "collision", "av_blocked": "blocked",
                                      "time_limit": "time_limit"}


class RiftAVEnv(RenderingMixin, gym.Env):  # type: ignore[misc]  # (render: see RenderingMixin)
    """Drive the AV along its route among rule-based traffic and policy-driven CBVs.

    ## Description
    ``reset()`` builds a scenario from the seed: the AV at the start of its route, background vehicles
    (BVs) spread over the road. The learner drives the AV from the first step. From ``cbv_warmup_s``
    on, BVs that would interact with the AV's route are selected as CBVs (up to ``max_cbvs`` at a time)
    and driven by ``cbv_policy`` from their nested observations; the other BVs keep their IDM/MOBIL
    drivers and the junctions' right of way. Rule-based traffic does not count on the learned AV
    yielding: a lane it is on or about to enter counts as held (:mod:`rift_env.sim.junction`).

    ## Observation space
    The AV's observation built as every vehicle's (:mod:`rift_env.features.observation`): a ``Dict``
    in the AV's frame, in the ``observation_layout`` (``"nested"``; ``"flat"``: every entry 1-D, for
    Stable-Baselines3's ``MultiInputPolicy``; ``"box"``: one array); with ``action_type="candidates"`` it also holds the
    candidates and their mask.

    ## Action space
    ``action_type`` (of :class:`~rift_env.config.ActionConfig`) is the AV's: ``"continuous"`` ``Box(-1, 1,
    (2,))`` (acceleration and steering as fractions of ``max_acceleration`` and ``max_steering``),
    ``"candidates"`` ``Discrete(G)``, a meta action that picks one of the ``G`` lattice trajectories
    (reference line x target speed, :class:`rift_env.candidates.LatticeGenerator`) tracked by the
    controller, or ``"trajectory"`` ``Box((T, 2 | 6))`` in the AV's frame (:mod:`rift_env.envs.actions`).

    ## Rewards
    Route progress with goal, collision, off-road, off-route, right-of-way (red-light and yield),
    comfort and blocking terms, weighted by ``reward_weights`` (:class:`~rift_env.envs.av_rewards.AVRewardWeights`;
    the terms are in :mod:`rift_env.envs.av_rewards`); ``info["reward_terms"]`` holds each term.

    ## Episode End
    Terminated at the goal (the route's end), at a collision of the AV, when it leaves the drivable area
    (``offroad``) or its route (``off_route``), and when it stood still for more than
    ``blocked_duration_s`` (``blocked``: a failure of the task, not a cut-off); truncated at the
    scenario's time limit (``episode_duration_s``) and after ``max_cycles`` steps when it is set.
    ``info["end_reason"]`` says which (:data:`END_REASONS`).

    ## Info
    Every step: ``time_s``, ``speed``, ``acceleration``, ``steering``, ``route_length`` and
    ``progress`` [m], ``route_completion`` [%], ``infractions`` (cumulative counts, :data:`INFRACTIONS`),
    ``driving_score`` [%] (Bench2Drive: completion times the infraction penalties, see
    :data:`DRIVING_SCORE_PENALTIES`), ``offroad``, ``off_route``, ``uncomfortable``, ``reward_terms``
    and ``cbvs`` (the current CBV ids); at the last step also ``end_reason`` and ``is_success``.

    ## Errors
    ``step()`` is transactional: the learner's action and every ``cbv_policy`` output are validated
    before anything changes, so a :class:`ValueError` leaves the episode as it was.

    ## Arguments
    * ``cbv_policy``: callable from a CBV's nested observation to its action, an object with
      ``act_batch(observations) -> actions`` (one call per step for every CBV), or an import path
      ``"module:attr"``; None: :class:`~rift_env.policies.ReferenceLineFollower` at the scenario's
      cruise speed, the rule-based CBV behaviour of the other views.
    * ``cbv_action_type``: ``"trajectory"`` (default) or ``"continuous"``, the format of ``cbv_policy``'s
      actions.
    * ``reward_weights``: :class:`~rift_env.envs.av_rewards.AVRewardWeights`, a dict of its fields or None.
    * ``candidate_generator``: the AV's candidates for ``action_type="candidates"`` (None: the
      built-in lattice), a callable or an import path (:mod:`rift_env.config.policies`); ``av_policy``
      and ``background_cbv_policy`` belong to the other views and are refused.
    * ``config`` and/or keyword overrides of :class:`~rift_env.config.EnvConfig` fields, flat or by
      section (:func:`~rift_env.config.make_config`), ``render_mode``.

    ## Version History
    * v0: every registered scenario.
    """

    metadata = {"render_modes": list(RENDER_MODES), "render_fps": 10}

    def __init__(self, render_mode: str | None = None, config: EnvConfig | None = None, *,
                 cbv_policy: Any = None, cbv_action_type: str = "trajectory",
                 reward_weights: AVRewardWeights | dict | None = None, candidate_generator: PolicyArgument = None,
                 av_policy: PolicyArgument = None, background_cbv_policy: PolicyArgument = None,
                 **overrides: Any) -> None:
        if render_mode is not None and render_mode not in RENDER_MODES:
            raise ValueError(f"render_mode must be one of {list(RENDER_MODES)} or None, got {render_mode!r}")
        if cbv_action_type not in CBV_ACTION_TYPES:
            raise ValueError(f"cbv_action_type must be one of {list(CBV_ACTION_TYPES)}, got {cbv_action_type!r}")
        self.config = make_config(config, **overrides)
        refused = Policies.of(av_policy=av_policy, background_cbv_policy=background_cbv_policy)
        for name, use in (("av_policy", "the learner drives the AV"), ("background_cbv_policy", "use cbv_policy")):
            if getattr(refused, name) is not None:
                raise ValueError(f"{name} is not an option of the AV-training view ({use})")
        if self.config.agent_ids != "vehicles":
            raise ValueError(f"agent_ids={self.config.agent_ids!r} applies to the PettingZoo view "
                             "(rift_env.parallel_env); the AV-training view has one agent, the AV")
        self.render_mode = render_mode
        self.sim = RiftSimulation(self.config, candidate_generator=candidate_generator)
        self.weights = AVRewardWeights.from_value(reward_weights)
        self.cbv_action_type = cbv_action_type
        act = self.config.action
        self.cbv_policy = resolve_policy(cbv_policy) or ReferenceLineFollower(
            target_speed=self.sim.scenario.cruise_speed, action_type=cbv_action_type,
            horizon=act.trajectory_length, dt=self.config.episode.dt,
            max_acceleration=act.max_acceleration, max_steering=act.max_steering)
        self.cbv_source = "cbv_policy" if cbv_policy is not None else "the default cbv_policy (ReferenceLineFollower)"
        self.observation_space = observation_space(self.config)
        self.action_space = action_space(self.config)
        self.route: RouteProgress | None = None
        self._done = True
        self._failure: str | None = None
        self._renderer = None

    # --- episode ---------------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[dict | np.ndarray, dict]:
        """Start an episode; ``seed``: None or an integer in ``[0, 2**63)`` (ValueError otherwise)."""
        seed = check_seed(seed) if seed is not None else None
        self._done, self._failure = True, None
        super().reset(seed=seed)
        episode_seed = int(seed) if seed is not None else int(self.np_random.integers(2**31 - 1))
        self.sim.reset_traffic(episode_seed)
        av = self.sim.world.av
        self.route = RouteProgress(self.sim.graph, list(av.route), av.s)
        self._infractions = dict.fromkeys(INFRACTIONS, 0)
        self._lane = av.lane_index
        self._last_acceleration: float | None = None
        self._cycles = 0
        self._done = False
        info = {**self._status(), "episode_seed": episode_seed}
        if self.render_mode == "human":
            self.render()
        return self.sim.agent_observation(AV_ID), info

    def _status(self) -> dict:
        world, route = self.sim.world, self.route
        assert route is not None  # set by reset()
        av = world.av
        penalties = {DRIVING_SCORE_PENALTIES[k]: n for k, n in self._infractions.items()}
        return {
            "time_s": world.time_s,
            "speed": float(av.speed),
            "acceleration": float(av.action["acceleration"]),
            "steering": float(av.action["steering"]),
            "route_length": route.length,
            "progress": route.progress,
            "route_completion": route.completion,
            "infractions": dict(self._infractions),
            "driving_score": float(driving_score(route.completion, penalties)),
            "cbvs": sorted(world.cbvs),
        }

    def _cbv_actions(self) -> dict[int, Any]:
        sim = self.sim
        ids = sorted(sim.world.cbvs)
        if not ids:
            return {}
        observations = [sim.observe(vid) for vid in ids]
        batch = getattr(self.cbv_policy, "act_batch", None)
        if batch is None:
            return {vid: self.cbv_policy(obs) for vid, obs in zip(ids, observations, strict=True)}
        actions = batch(observations)
        if len(actions) != len(ids):
            raise ValueError(f"{self.cbv_source}.act_batch returned {len(actions)} actions for {len(ids)} CBVs")
        return dict(zip(ids, actions, strict=True))

    def step(self, action: Any) -> tuple[dict | np.ndarray, float, bool, bool, dict]:
        """Advance one step (see "Errors" above)."""
        if self._failure is not None:
            raise RuntimeError(f"the episode ended when a step failed after the simulation had advanced "
                               f"({self._failure}); call reset()")
        if self._done or self.route is None:
            raise RuntimeError("the episode is over; call reset()")
        sim = self.sim
        # Validate and convert everything first; nothing changes until sim.apply.
        av_plan = sim.plan_av_action(action, self.config.action.action_type, agent="the AV (the learner's action)")
        plans: list[PlannedControl] = [
            sim.plan_control(vid, cbv_action, self.cbv_action_type, f"CBV {vid}",
                             what=f"{self.cbv_source}'s {self.cbv_action_type} action for CBV {vid}")
            for vid, cbv_action in self._cbv_actions().items()]
        try:
            return self._advance(plans, av_plan)
        except BaseException as exc:
            self._failure, self._done = f"{type(exc).__name__}: {exc}", True
            raise

    def _advance(self, plans: list[PlannedControl], av_plan) -> tuple[dict | np.ndarray, float, bool, bool, dict]:
        sim, world, cfg, route = self.sim, self.sim.world, self.config, self.route
        assert route is not None  # step() checked it
        events = sim.apply(plans, av_plan)
        self._cycles += 1
        av = world.av
        collision = any(AV_ID in pair for pair in events.collisions)
        gained = route.update(av.lane_index, av.s)
        off_route = gained is None or abs(av.lateral) > av.lane.width_at(av.s)
        entered = av.lane_index != self._lane
        self._lane = av.lane_index
        violation = int(entered and not off_route and av.lane_index in world.junction.lanes
                        and right_of_way_violation(world, av.lane_index))
        self._infractions["collision_vehicle"] += int(collision)
        self._infractions["right_of_way"] += violation
        offroad = sim.is_offroad(AV_ID)
        a_long = float(av.action["acceleration"])
        jerk = np.nan if self._last_acceleration is None else (a_long - self._last_acceleration) / cfg.episode.dt
        self._last_acceleration = a_long
        discomfort = bool(uncomfortable(a_long, av.speed * sim.yaw_rate(AV_ID), jerk))
        world_end = _WORLD_ENDS.get(world.end_reason) if world.scenario_over else None
        if collision:
            end = "collision"
        elif offroad:
            end = "offroad"
        elif off_route:
            end = "off_route"
        else:
            end = world_end
        max_cycles = cfg.episode.max_cycles
        if end is None and max_cycles is not None and self._cycles >= max_cycles:
            end = "max_cycles"
        if end is not None:
            sim.end_scenario(end)  # a no-op when the world itself has ended
        if end == "goal":  # the world's goal tolerance: the rest of the route counts as driven
            gained = (gained or 0.0) + route.finish()
        outcome = AVStepOutcome(progress_m=gained or 0.0, goal=end == "goal", collision=collision,
                                offroad=offroad, off_route=off_route and end == "off_route",
                                right_of_way=violation, uncomfortable=discomfort, blocked=end == "blocked",
                                elapsed_s=cfg.episode.dt)
        terms = av_reward_terms(outcome, self.weights)
        info = {**self._status(), "offroad": offroad, "off_route": off_route, "uncomfortable": discomfort,
                "reward_terms": terms}
        truncated = end in ("time_limit", "max_cycles")
        terminated = end is not None and not truncated
        if end is not None:
            info["end_reason"] = end
            info["is_success"] = end == "goal"
        self._done = terminated or truncated
        if self.render_mode == "human":
            self.render()
        return sim.agent_observation(AV_ID), float(sum(terms.values())), terminated, truncated, info
