"""The simulation behind both APIs: a :class:`World` plus observations, actions, rewards and infos.

:class:`RiftSimulation` is what the PettingZoo and Gymnasium classes share; it knows nothing of
agents' names or of either API's conventions.
"""

from __future__ import annotations

import numbers
from collections.abc import Callable
from dataclasses import dataclass
from functools import lru_cache
from typing import cast

import numpy as np

from rift_env.candidates import LatticeGenerator
from rift_env.config import EnvConfig, Policies, PolicyArgument, check_cbv_selection
from rift_env.envs.actions import (
    trajectory_to_world,
    validate_candidates,
    validate_line_of,
    validate_trajectory,
)
from rift_env.envs.controls import ControlLimits, Controls, action_to_controls
from rift_env.errors import NoCBVSelectedError
from rift_env.features.layout import ACTIVE, apply_layout
from rift_env.features.observation import MapPolylines, agent_nested_space, observe
from rift_env.rewards import RewardModel, StepFeatures
from rift_env.road.drivable import DrivableArea
from rift_env.road.geometry import lane_positions
from rift_env.road.lane_graph import LaneGraph
from rift_env.road.reference_lines import ReferenceLines, reference_lines
from rift_env.scenario import Scenario, ScenarioConfig, build_scenario
from rift_env.sim.forward import (
    DEFAULT_FORWARD,
    ForwardConfig,
    PendingRollout,
    RolloutResult,
    SceneSnapshot,
)
from rift_env.sim.geometry import wrap_angle
from rift_env.sim.tracking import TrackingGains, TrackingState
from rift_env.sim.world import AV_ID, StepEvents, World

MAX_RESET_ATTEMPTS = 20
SEED_BOUND = 2**63
"""Seeds are integers in ``[0, SEED_BOUND)`` (they fit an int64 in logs and arrays)."""
AGENT_PREFIX = "cbv_"


def agent_name(vehicle_id: int) -> str:
    """The agent name of a vehicle id, e.g. ``cbv_3``."""
    return f"{AGENT_PREFIX}{vehicle_id}"


def vehicle_of(agent: str) -> int:
    """The vehicle id in an agent name (the inverse of :func:`agent_name`).

    Raises:
        ValueError: ``agent`` is not of the form ``cbv_<vehicle id>``.
    """
    if not (isinstance(agent, str) and agent.startswith(AGENT_PREFIX) and agent[len(AGENT_PREFIX):].isdigit()):
        raise ValueError(f"{agent!r} is not an agent name (expected '{AGENT_PREFIX}<vehicle id>')")
    return int(agent[len(AGENT_PREFIX):])


@lru_cache(maxsize=16)
@lru_cache(maxsize=16)
def _drivable(name: str, config: ScenarioConfig) -> DrivableArea:
    """The drivable area of a scenario's road, built once per (scenario, settings) and shared by the envs
    of this process (its arrays read-only)."""
    area = DrivableArea.build(build_scenario(name, config).graph)
    for value in vars(area).values():
        if isinstance(value, np.ndarray):
            value.setflags(write=False)
    return area


@lru_cache(maxsize=16)
def _polylines(name: str, config: ScenarioConfig, segment_length: float, n_points: int) -> MapPolylines:
    return MapPolylines.build(build_scenario(name, config).graph, segment_length, n_points)


def check_seed(seed, name: str = "seed") -> int:
    """A seed as a Python int: an integer (Python or numpy, not bool) in ``[0, SEED_BOUND)``.

    Raises:
        ValueError: naming ``name`` and the allowed values.
    """
    if isinstance(seed, bool) or not isinstance(seed, numbers.Integral) or not 0 <= int(seed) < SEED_BOUND:
        raise ValueError(f"{name} must be None or an integer in [0, 2**63), got {seed!r}")
    return int(seed)


def road_diameter(graph: LaneGraph, margin: float = 10.0) -> float:
    """An upper bound of the largest distance between two vehicles on the road [m]: the diagonal of the
    bounding box of every lane's centre line, widened by ``margin`` on each side."""
    pts = np.concatenate([lane_positions(graph.lanes[idx], np.linspace(0.0, graph.lengths[idx], 9))
                          for idx in graph.lane_indices])
    return float(np.linalg.norm(pts.max(axis=0) - pts.min(axis=0)) + 2.0 * margin)


@dataclass(frozen=True)
class PlannedControl(Controls):
    """A validated action of one vehicle, converted but not yet applied (see
    :meth:`RiftSimulation.plan_control`): its :class:`~rift_env.envs.controls.Controls` and the vehicle.

    Attributes:
        vehicle_id: the vehicle.
    """

    vehicle_id: int


@dataclass(frozen=True)
class AVPlan:
    """The AV's controls for the next step: from ``av_policy`` (with the tracking memory after it), or
    ``control=None`` for the rule-based planner."""

    control: tuple[float, float] | None
    tracking: TrackingState | None = None


class RiftSimulation:
    """World + observation, action conversion, reward and info of the CBVs.

    Args:
        config: the environment's config.
        candidate_generator: the candidates of the ``"candidates"`` action type (None: the built-in
            lattice); an object or an import path ``"module:attr"`` (:mod:`rift_env.config.policies`).
        av_policy: drives the AV (None: the rule-based planner); an object or an import path.
        background_cbv_policy: the Gymnasium view's policy of the other CBVs (kept in :attr:`policies`;
            the simulation itself does not run it).

    A policy left None falls back to the one ``config`` was built with, if any (see
    :class:`~rift_env.config.EnvConfig`).
    """

    def __init__(self, config: EnvConfig, *, candidate_generator: PolicyArgument = None,
                 av_policy: PolicyArgument = None, background_cbv_policy: PolicyArgument = None) -> None:
        self.config = config
        self.policies = Policies.of(candidate_generator=candidate_generator, av_policy=av_policy,
                                    background_cbv_policy=background_cbv_policy)
        """The policies given (resolved), None where the defaults apply."""
        obs, act = config.observation, config.action
        self.scenario: Scenario = build_scenario(config.scenario, config.scenario_config)
        self.graph = self.scenario.graph
        self.polylines = _polylines(config.scenario, config.scenario_config, obs.polyline_length,
                                    obs.polyline_points)
        self.drivable = _drivable(config.scenario, config.scenario_config)
        self.world = World(config, self.scenario)
        self.reward_model = RewardModel(config.reward)
        self.gains = TrackingGains(max_acceleration=act.max_acceleration, max_steering=act.max_steering)
        self.av_tracking = TrackingState.zeros(1)
        self._lines: dict[int, tuple[int, ReferenceLines]] = {}
        self._candidates: dict[int, tuple[int, np.ndarray, np.ndarray]] = {}
        self.candidate_generator = self.policies.candidate_generator or LatticeGenerator(
            n_lon=act.n_lon, horizon=act.trajectory_length, dt=config.episode.dt,
            speed_limit=self.scenario.speed_limit, max_lines=obs.max_reference_lines)
        self._yaw_rate: dict[int, float] = {}
        self.reset_attempts = 0
        self.observers: list = []
        """Objects with ``on_world_reset(sim)`` and ``on_advance(sim, events)`` (e.g. a metrics recorder)."""
        self.road_diameter = road_diameter(self.graph)
        """Upper bound of the distance between two vehicles on this road [m]."""

    def check_cbv_selection(self) -> None:
        """Raise :class:`ValueError` when the config can never select a CBV on this road (see
        :func:`rift_env.config.cbv_selection_problems`); the environments call it when built."""
        check_cbv_selection(self.config, self.road_diameter)

    def add_observer(self, observer) -> None:
        """Call ``observer.on_world_reset(self)`` after every world reset and
        ``observer.on_advance(self, events)`` after every step."""
        if observer in self.observers:
            raise RuntimeError("this observer is already attached")
        self.observers.append(observer)

    def remove_observer(self, observer) -> None:
        """Detach an observer that :meth:`add_observer` attached."""
        self.observers.remove(observer)

    def end_scenario(self, reason: str) -> None:
        """End the scenario from outside the world, for an env's own limit (``max_cycles``, the AV
        view's off-road or off-route end): the world reports it over with ``reason``, and observers
        with an ``on_scenario_end(sim)`` hook (a :class:`~rift_env.metrics.MetricsRecorder`) close
        the episode. Nothing happens when the world has ended already."""
        world = self.world
        if world.scenario_over:
            return
        world.scenario_over, world.end_reason = True, reason
        for observer in self.observers:
            hook = getattr(observer, "on_scenario_end", None)
            if hook is not None:
                hook(self)

    def _world_reset(self, seed: int) -> None:
        self.world.reset(seed)
        self.av_tracking = TrackingState.zeros(1)
        self._lines, self._yaw_rate, self._candidates = {}, {}, {}
        for observer in self.observers:
            observer.on_world_reset(self)

    # --- episode -------------------------------------------------------------------------------
    def reset(self, seed: int) -> list[int]:
        """Build a scenario from ``seed`` and advance it until the first CBV is selected.

        A scenario that ends before any selection is rebuilt from the next derived seed (at most
        ``MAX_RESET_ATTEMPTS`` times); :attr:`reset_attempts` says how many were needed.

        Returns:
            The ids of the first CBVs.

        Raises:
            ValueError: for a seed that is not an integer in ``[0, 2**63)`` or a config that can never
                select a CBV.
            NoCBVSelectedError: when no attempt selected a CBV.
        """
        seed = check_seed(seed)
        self.check_cbv_selection()
        for attempt in range(MAX_RESET_ATTEMPTS):
            scenario_seed = int(np.random.SeedSequence([seed, attempt]).generate_state(1)[0])
            self._world_reset(scenario_seed if attempt else seed)
            self.fast_forward()
            if self.world.cbvs:
                self.reset_attempts = attempt + 1
                return sorted(self.world.cbvs)
        raise NoCBVSelectedError(f"no CBV was selected in {MAX_RESET_ATTEMPTS} scenarios from seed {seed}; "
                                 "check delta, cbv_distance_range and num_vehicles")

    def fast_forward(self, before_step: Callable[[], object] | None = None) -> list[int]:
        """Advance the rule-based traffic until a CBV is selected or the scenario ends; returns the new
        CBVs. ``before_step`` (e.g. a renderer) runs before every step.

        Unless ``before_step``, an ``av_policy`` or an observer reads the vehicle objects in between, the
        compiled backend mirrors its arrays into them once, at the end
        (:meth:`rift_env.sim.world.World.deferred_mirroring`): the same world, without the per-step copy."""
        new: list[int] = []
        defer = before_step is None and self.policies.av_policy is None and not self.observers
        with self.world.deferred_mirroring(enabled=defer):
            while not self.world.cbvs and not self.world.scenario_over:
                if before_step is not None:
                    before_step()
                new.extend(self.advance({}).new_cbvs)
        return new

    def reset_traffic(self, seed: int) -> None:
        """Build a scenario from ``seed`` without advancing it (rule-based traffic only, e.g. for
        recording demonstrations)."""
        self._world_reset(check_seed(seed))

    def advance(self, controls: dict[int, tuple[float, float]], av_plan: AVPlan | None = None) -> StepEvents:
        """One world step with the AV driven by ``av_policy`` when configured.

        Args:
            controls: acceleration [m/s2] and steering [rad] of every CBV (already applied plans, see
                :meth:`apply`).
            av_plan: the AV's validated plan from :meth:`plan_av`; None plans it here (before anything
                changes, so an invalid ``av_policy`` output leaves the simulation as it was).
        """
        av_plan = av_plan if av_plan is not None else self.plan_av()
        events = self.world.advance(controls, av_control=av_plan.control)
        if av_plan.tracking is not None:
            self.av_tracking = av_plan.tracking
        for observer in self.observers:
            observer.on_advance(self, events)
        return events

    def apply(self, plans: list[PlannedControl], av_plan: AVPlan | None = None) -> StepEvents:
        """Commit validated plans (every CBV's) and advance one step: the transactional step of both
        APIs. Nothing is changed before this call, so a rejected action anywhere leaves the episode as
        it was."""
        return self.advance(self.commit_controls(plans), av_plan)

    # --- reference lines and observations ------------------------------------------------------
    def reference_lines(self, vehicle_id: int) -> ReferenceLines:
        """Reference lines of a vehicle at the current step (cached per step)."""
        cached = self._lines.get(vehicle_id)
        if cached is not None and cached[0] == self.world.step_count:
            return cached[1]
        obs, v = self.config.observation, self.world.vehicle(vehicle_id)
        lines = reference_lines(self.graph, v.lane_index, v.position, v.route, max_lines=obs.max_reference_lines,
                                n_points=obs.reference_line_points, spacing=obs.reference_line_spacing,
                                merge_distance=obs.reference_line_merge_distance)
        self._lines[vehicle_id] = (self.world.step_count, lines)
        return lines

    def observe(self, vehicle_id: int) -> dict[str, np.ndarray]:
        """The nested observation of a vehicle (policies given to the env receive this layout)."""
        return observe(self.world, vehicle_id, self.reference_lines(vehicle_id), self.polylines)

    def agent_observation(self, vehicle_id: int) -> dict[str, np.ndarray] | np.ndarray:
        """The observation in the configured ``observation_layout``, as the envs return it (with the
        candidates for the ``"candidates"`` action type)."""
        obs = self.observe(vehicle_id)
        if self.config.action.action_type == "candidates":
            trajectories, mask = self.candidates(vehicle_id, obs)
            obs = {**obs, "candidates": trajectories[..., :2].astype(np.float32), "candidates_mask": mask}
        if self.config.agent_ids == "slots":
            obs = {ACTIVE: np.ones(1, np.float32), **obs}
        return apply_layout(self.config.observation.observation_layout, obs)

    def empty_observation(self) -> dict[str, np.ndarray] | np.ndarray:
        """The observation of an empty slot (``agent_ids="slots"``): zeros, ``active`` 0, in the
        configured ``observation_layout``."""
        nested = agent_nested_space(self.config)
        return apply_layout(self.config.observation.observation_layout,
                            {k: np.zeros(cast("tuple[int, ...]", space.shape), np.float32)
                             for k, space in nested.items()})

    def candidates(self, vehicle_id: int, obs: dict | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Candidate trajectories ``(G, T, 2 | 6)`` (vehicle frame) and mask ``(G,)`` of a vehicle at the
        current step, from ``candidate_generator`` or the lattice (cached per step)."""
        cached = self._candidates.get(vehicle_id)
        if cached is not None and cached[0] == self.world.step_count:
            return cached[1], cached[2]
        cfg = self.config
        obs = obs if obs is not None else self.observe(vehicle_id)
        source = ("candidate_generator" if self.policies.candidate_generator is not None
                  else "the built-in LatticeGenerator (candidate_generator=None)")
        out = self.candidate_generator(obs)
        if not (isinstance(out, (tuple, list)) and len(out) == 2):
            raise ValueError(f"{source} must return a (trajectories, mask) pair, got {type(out).__name__}")
        trajectories, mask = validate_candidates(out[0], out[1], cfg.num_candidates, cfg.action.trajectory_length,
                                                 source=f"{source} (vehicle {vehicle_id})")
        self._candidates[vehicle_id] = (self.world.step_count, trajectories, mask)
        return trajectories, mask

    # --- actions -------------------------------------------------------------------------------
    @property
    def control_limits(self) -> ControlLimits:
        """The config's limits and sizes that :func:`~rift_env.envs.controls.action_to_controls` reads."""
        cfg, act = self.config, self.config.action
        return ControlLimits(act.max_acceleration, act.max_steering, act.trajectory_length, cfg.num_candidates,
                             cfg.episode.dt)

    def plan_control(self, vehicle_id: int, action, action_type: str, agent: str, what: str | None = None
                     ) -> PlannedControl:
        """Validate an action of a CBV and convert it into controls, changing nothing.

        The tracking controller is a pure function of the current state and its memory, so the memory
        after the step is computed here and stored only by :meth:`commit_controls`.

        Args:
            vehicle_id: a current CBV.
            action: its action in the ``action_type`` format.
            action_type: "trajectory", "candidates" or "continuous".
            agent: who acts, for error messages.
            what: the subject of error messages (e.g. naming the policy that produced the action).

        Raises:
            ValueError: for an invalid action (nothing is changed).
        """
        v, state = self.world.vehicle(vehicle_id), self.world.cbvs[vehicle_id]
        c = action_to_controls(action, action_type, (v.position[0], v.position[1], v.heading, v.speed), state.tracking,
                               self.control_limits, self.gains, lambda: self.candidates(vehicle_id)[0],
                               agent=agent, what=what)
        return PlannedControl(c.acceleration, c.steering, c.trajectory, c.tracking, vehicle_id=vehicle_id)

    def commit_controls(self, plans: list[PlannedControl]) -> dict[int, tuple[float, float]]:
        """Store the plans' trajectories and tracking memories on their CBVs; return the controls."""
        controls = {}
        for plan in plans:
            state = self.world.cbvs[plan.vehicle_id]
            state.trajectory = plan.trajectory
            if plan.tracking is not None:
                state.tracking = plan.tracking
            controls[plan.vehicle_id] = plan.control
        return controls

    def control(self, vehicle_id: int, action, action_type: str, agent: str) -> tuple[float, float]:
        """Validate an action of one CBV, store its plan and return (acceleration, steering).

        Not transactional over several vehicles: a step validates every action with
        :meth:`plan_control` first and then calls :meth:`apply`.
        """
        return self.commit_controls([self.plan_control(vehicle_id, action, action_type, agent)])[vehicle_id]

    def plan_av(self) -> AVPlan:
        """The AV's validated controls from ``av_policy`` for the next step, changing nothing; the
        rule-based planner (``control=None``) without ``av_policy``.

        Raises:
            ValueError: for an invalid ``av_policy`` output, naming ``av_policy``.
        """
        av_policy, action_type = self.policies.av_policy, self.config.action.av_action_type
        if av_policy is None or self.world.scenario_over:
            return AVPlan(None)
        action = av_policy(self.observe(AV_ID))
        return self.plan_av_action(action, action_type, what=f"av_policy's {action_type} action for the AV")

    def plan_av_action(self, action, action_type: str, agent: str = "the AV", what: str | None = None) -> AVPlan:
        """Validate an action of the AV and convert it into its controls for the next step, changing
        nothing (the AV's counterpart of :meth:`plan_control`, for ``av_policy`` and for an AV driven by
        a learner).

        Args:
            action: the action in the ``action_type`` format.
            action_type: "trajectory", "candidates" (an index into :meth:`candidates` of the AV) or
                "continuous".
            agent: who acts, for error messages.
            what: the subject of error messages (e.g. naming the policy that produced the action).

        Raises:
            ValueError: for an invalid action or action type (nothing is changed).
        """
        av = self.world.av
        c = action_to_controls(action, action_type, (av.position[0], av.position[1], av.heading, av.speed),
                               self.av_tracking, self.control_limits, self.gains, lambda: self.candidates(AV_ID)[0],
                               agent=agent, what=what)
        return AVPlan(c.control, c.tracking)

    # --- features, rewards, infos --------------------------------------------------------------
    def yaw_rate(self, vehicle_id: int, lag: int = 0) -> float:
        """Yaw rate [rad/s] over the last step (``lag`` steps earlier), from the recorded history."""
        frames = self.world.history.get(vehicle_id)
        if not frames or len(frames) < lag + 2:
            return 0.0
        return float(wrap_angle(frames[-1 - lag][3] - frames[-2 - lag][3]) / self.config.episode.dt)

    def is_offroad(self, vehicle_id: int) -> bool:
        """Whether the vehicle's centre lies outside the drivable area (exact lane geometry)."""
        return not bool(self.drivable.is_drivable(self.world.vehicle(vehicle_id).position[None])[0])

    # --- forward simulation ----------------------------------------------------------------------
    def snapshot(self, vehicle_id: int) -> SceneSnapshot:
        """The scene around a CBV, copied out of the world."""
        world = self.world
        ego = world.vehicle(vehicle_id)
        others = [v for v in world.traffic() if v is not ego]
        neighbours = np.array([[v.position[0], v.position[1], v.heading, v.speed, v.action["acceleration"],
                                v.action["steering"]] for v in others], dtype=np.float64).reshape(-1, 6)
        sizes = np.array([[v.LENGTH, v.WIDTH] for v in others], dtype=np.float64).reshape(-1, 2)
        state = world.cbvs.get(vehicle_id)
        tracking = state.tracking.copy() if state is not None else TrackingState.zeros(1)
        return SceneSnapshot(ego=np.array([ego.position[0], ego.position[1], ego.heading, ego.speed]),
                             ego_size=np.array([ego.LENGTH, ego.WIDTH]), ego_yaw_rate=self.yaw_rate(vehicle_id),
                             tracking=tracking, neighbours=neighbours, neighbour_size=sizes, dt=self.config.episode.dt)

    def forward_simulate(self, vehicle_id: int, trajectories, horizon: int = DEFAULT_FORWARD.horizon,
                         gamma: float = DEFAULT_FORWARD.gamma,
                         inflation: float = DEFAULT_FORWARD.inflation, line_of=None, agent: str = "the vehicle") -> RolloutResult:
        """Roll out vehicle-frame candidate trajectories ``(G, T, 2 | 6)`` of a vehicle (SPEC section 7)."""
        return self.prepare_rollout(vehicle_id, trajectories, horizon, gamma, inflation, line_of, agent).run()

    def prepare_rollout(self, vehicle_id: int, trajectories, horizon: int = DEFAULT_FORWARD.horizon,
                        gamma: float = DEFAULT_FORWARD.gamma, inflation: float = DEFAULT_FORWARD.inflation,
                        line_of=None, agent: str = "the vehicle") -> PendingRollout:
        """:meth:`forward_simulate`'s inputs, checked and copied out of the scene as it is now, to run later
        (:meth:`PendingRollout.run <rift_env.sim.forward.PendingRollout.run>`: the same result)."""
        cfg, v = self.config, self.world.vehicle(vehicle_id)
        try:
            arr = np.asarray(trajectories, dtype=np.float64)
        except (TypeError, ValueError, OverflowError) as exc:
            raise ValueError(f"trajectories of {agent} must be a numeric array of shape (G, T, 2 | 6): {exc}") from None
        length = arr.shape[1] if arr.ndim == 3 else cfg.action.trajectory_length
        local = validate_trajectory(agent, arr, length, batched=True)
        if isinstance(horizon, numbers.Integral) and not isinstance(horizon, bool):
            horizon = int(horizon)
        for name, value in (("gamma", gamma), ("inflation", inflation)):
            if isinstance(value, bool) or not isinstance(value, numbers.Real):
                raise ValueError(f"{name} must be a real number, got {value!r}")
        forward = ForwardConfig(horizon=horizon, gamma=float(gamma), inflation=float(inflation),
                                neighbour_radius=cfg.observation.neighbour_radius)
        if local.shape[1] < forward.horizon:
            raise ValueError(f"trajectories of {agent} have {local.shape[1]} points, fewer than horizon={forward.horizon}")
        lines = self.reference_lines(vehicle_id)
        if line_of is not None:
            line_of = validate_line_of(agent, line_of, local.shape[0], lines.mask)
        world_traj = trajectory_to_world(local, v.position, v.heading)
        return PendingRollout(self.snapshot(vehicle_id), world_traj, lines.points.copy(), lines.point_mask.copy(),
                              lines.mask.copy(), self.drivable, self.reward_model, forward, self.gains,
                              line_of=None if line_of is None else np.array(line_of))

    def rule_based_plan(self, vehicle_id: int, horizon: int = 40, target_speed: float | None = None):
        """What the BVs' rule-based driver would do in the vehicle's place on its route over ``horizon``
        steps (:func:`rift_env.policies.rule_based_plan`); changes nothing."""
        from rift_env.policies import rule_based_plan

        return rule_based_plan(self.world, vehicle_id, horizon, target_speed)

    def step_features(self, vehicle_id: int, collided: bool) -> StepFeatures:
        """Features of the real step of a CBV against its nearest reference line."""
        v = self.world.vehicle(vehicle_id)
        lines = self.reference_lines(vehicle_id)
        offsets, errors = [], []
        for r in np.flatnonzero(lines.mask):
            x0, y0, c, s = lines.points[r, 0]
            d = v.position - np.array([x0, y0])
            offsets.append(float(-s * d[0] + c * d[1]))
            errors.append(float(wrap_angle(v.heading - np.arctan2(s, c))))
        best = int(np.argmin(np.abs(offsets))) if offsets else None
        yaw_rate = self.yaw_rate(vehicle_id)
        yaw_prev = self.yaw_rate(vehicle_id, lag=1)
        a_long = float(v.action["acceleration"])
        a_lat = float(v.speed * yaw_rate)
        return StepFeatures(
            collision=np.array(collided), offroad=np.array(self.is_offroad(vehicle_id)),
            speed=np.array(v.speed), acceleration=np.array(np.hypot(a_long, a_lat)),
            yaw_acceleration=np.array((yaw_rate - yaw_prev) / self.config.episode.dt),
            heading_error=np.array(errors[best] if best is not None else 0.0),
            lateral_offset=np.array(offsets[best] if best is not None else 0.0))

    def step_info(self, vehicle_id: int, features: StepFeatures) -> dict:
        """The info dict of a CBV's step: its speed, acceleration and steering, the step's features and
        reward terms, and its selection (while it is a CBV)."""
        v = self.world.vehicle(vehicle_id)
        state = self.world.cbvs.get(vehicle_id)
        info = {
            "vehicle_id": vehicle_id,
            "time_s": self.world.time_s,
            "speed": float(v.speed),
            "acceleration": float(v.action["acceleration"]),
            "steering": float(v.action["steering"]),
            "collision": bool(features.collision),
            "offroad": bool(features.offroad),
            "lateral_offset": float(features.lateral_offset),
            "heading_error": float(features.heading_error),
            "reward_terms": {k: float(x) for k, x in self.reward_model.terms(features).items()},
        }
        if state is not None:
            info["selection"] = state.selection.as_info()
        return info
