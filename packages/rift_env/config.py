"""Configuration of the RIFT environments.

:class:`EnvConfig` describes everything about a RIFT environment (traffic, CBV selection, observations,
actions, reward) except the road, which is the chosen scenario's own frozen config
(``scenario_config``, e.g. :class:`~rift_env.scenario.intersection.IntersectionConfig`; it also holds
the episode length and the AV's start). Both validate in ``__post_init__`` and raise
:class:`ValueError` naming the field and the allowed values. Build them with keyword overrides through
:func:`make_config`, which routes each keyword to the dataclass that owns it for the chosen scenario
and rejects unknown names with the list of valid ones.
"""

from __future__ import annotations

import dataclasses
import functools
import importlib
import inspect
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from rift_env.errors import UnknownFieldError
from rift_env.scenario import SCENARIOS, ScenarioConfig, check_scenario_config, scenario_spec
from rift_env.scenario.intersection import IntersectionConfig
from rift_env.validation import (
    check_callable,
    check_choice,
    check_int,
    check_interval,
    check_range,
    store_field,
)

ACTION_TYPES = ("trajectory", "candidates", "continuous")
AV_ACTION_TYPES = ("trajectory", "continuous")
OBSERVATION_LAYOUTS = ("nested", "flat", "box")
AGENT_IDS = ("vehicles", "slots")
POLICY_FIELDS = ("candidate_generator", "av_policy", "background_cbv_policy")
"""The fields that take a callable: an object, or an import path ``"module:attr"`` (see
:func:`resolve_callable`)."""
TRAJECTORY_CHANNELS = (2, 6)
REWARD_STYLES = ("normal", "aggressive")
TRAFFIC_BACKENDS = ("python", "compiled")


def _check_scenario_name(value: Any) -> None:
    if not isinstance(value, str):
        raise ValueError(f"scenario must be a scenario name (str), got {value!r} ({type(value).__name__})")


@dataclass(frozen=True)
class EnvConfig:
    """Everything about a RIFT environment except the road geometry."""

    scenario: str = "intersection"
    """Scenario name: a key of :data:`rift_env.scenario.SCENARIOS` or ``"highway-env:ENV_ID"``."""
    scenario_config: ScenarioConfig | None = None
    """The scenario's own config (road geometry, episode length, AV start); None: its default."""

    # --- time and episode end -------------------------------------------------------------------
    dt: float = 0.1
    """Simulation, policy and trajectory time step [s]."""
    blocked_speed: float = 0.1
    """The AV counts as blocked below this speed [m/s] ..."""
    blocked_duration_s: float = 3.0
    """... for longer than this [s]; the scenario then ends."""
    end_on_av_collision: bool = True
    """The scenario ends when the AV collides (the default: the variant of the paper and of SPEC, under
    which the driving score counts at most one collision). False: the AV drives on after a collision,
    as on the CARLA leaderboard, where every collision is an infraction of the driving score; the other
    vehicle leaves the road (a BV is removed, a CBV is released as ``"collision"``), the AV's crash
    flag is cleared and its planner or ``av_policy`` keeps driving it (docs/metrics.md)."""

    # --- traffic ----------------------------------------------------------------------------------
    num_vehicles: int = 24
    """Background vehicles (BVs and CBVs) kept on the road; new ones enter at the entrances."""
    bv_speed_factor: tuple[float, float] = (0.8, 1.1)
    """Per-BV desired speed as a factor of the lane speed limit (uniform range)."""
    bv_time_headway: tuple[float, float] = (1.0, 2.0)
    """Per-BV IDM time headway [s] (uniform range)."""
    bv_politeness: tuple[float, float] = (0.0, 0.5)
    """Per-BV MOBIL politeness (uniform range)."""
    spawn_min_gap: float = 20.0
    """A new BV enters only if the entrance is free over this distance [m]."""
    max_vehicle_ids: int = 400
    """Cap on vehicles spawned in one episode; sizes ``possible_agents`` of the PettingZoo env."""
    traffic_backend: str = "python"
    """How :class:`rift_env.sim.world.World` steps the traffic: "python" (highway-env vehicle objects) or
    "compiled" (the array core :mod:`rift_env.sim.core`, numba kernels; the vehicle objects are
    refreshed from the arrays after every step). Both give the same episodes (docs/performance.md)."""

    # --- CBV selection (SPEC section 4) -----------------------------------------------------------
    max_cbvs: int = 2
    """At most this many CBVs at a time (2 for evaluation, 3 for training)."""
    cbv_selection_interval: int = 2
    """Selection runs every this many steps."""
    cbv_warmup_s: float = 1.0
    """No selection before this much simulated time [s]."""
    cbv_distance_range: tuple[float, float] = (10.0, 60.0)
    """Candidate BVs are at this distance from the AV [m]."""
    interaction_horizon: float = 80.0
    """Interaction points cover this much of the AV's remaining route [m]."""
    interaction_spacing: float = 4.0
    """Spacing of the interaction points [m]."""
    interaction_max_distance: float = 90.0
    """A point counts for a candidate within this Euclidean distance [m] ..."""
    interaction_cone_deg: float = 75.0
    """... and inside this half-angle cone around its heading [deg]."""
    delta: float = 15.0
    """A candidate is critical if ``min |D_bv - D_av|`` is below this [m]."""
    cbv_route_length: float = 160.0
    """A CBV's route is its A* path to the interaction point, extended to about this length [m]."""

    # --- observations (SPEC section 5) ------------------------------------------------------------
    max_agents: int = 33
    """Rows of ``agent_history``: the observed vehicle plus ``max_agents - 1`` neighbours."""
    history_frames: int = 21
    """Frames of history (2 s at 10 Hz plus the current one)."""
    neighbour_radius: float = 60.0
    """Neighbours are observed within this distance [m]."""
    max_polylines: int = 64
    """Rows of ``map``: nearest lane segments."""
    polyline_points: int = 20
    """Points per lane segment."""
    polyline_length: float = 20.0
    """Lanes are cut into segments of at most this length [m]."""
    map_radius: float = 120.0
    """Lane segments are observed within this distance [m]."""
    max_reference_lines: int = 4
    """Rows of ``reference_lines``."""
    reference_line_points: int = 120
    """Points per reference line."""
    reference_line_spacing: float = 1.0
    """Euclidean spacing of reference-line points [m]."""
    reference_line_merge_distance: float = 0.5
    """Lines whose max point distance over the common prefix is below this are merged [m]."""
    observation_layout: str = "nested"
    """"nested": arrays as in SPEC section 5; "flat": every array flattened to one dimension (row-major,
    e.g. ``agent_history`` ``(A * T * 8,)``), as Stable-Baselines3 expects of ``Dict`` entries; "box":
    one float32 ``Box`` vector, the flat arrays concatenated in the documented order of
    :mod:`rift_env.features.layout` (for libraries that take one array)."""

    # --- actions (SPEC section 6) -----------------------------------------------------------------
    action_type: str = "trajectory"
    """One of :data:`ACTION_TYPES`."""
    trajectory_length: int = 80
    """Points of a trajectory action (0.1 s apart)."""
    trajectory_channels: int = 2
    """Channels of the trajectory action space: 2 (x, y) or 6 (x, y, cos, sin, vx, vy)."""
    max_acceleration: float = 5.0
    """Acceleration for a continuous action of +-1 [m/s2]; also the tracking controller's limit."""
    max_steering: float = math.pi / 4
    """Steering angle for a continuous action of +-1 [rad]; also the tracking controller's limit."""
    n_lon: int = 12
    """Longitudinal profiles per reference line of the candidate lattice."""
    candidate_generator: Callable[[dict], Any] | None = None
    """``"candidates"`` only: callable from the CBV's nested observation to ``(trajectories
    (max_reference_lines * n_lon, trajectory_length, 2 | 6), mask)`` in the CBV frame; None: the
    built-in :class:`rift_env.candidates.LatticeGenerator`."""
    av_action_type: str = "trajectory"
    """Action format of ``av_policy``: "trajectory" or "continuous"."""
    av_policy: Callable[[dict], Any] | None = None
    """Callable from the AV's observation to an action; None uses the rule-based AV planner."""
    background_cbv_policy: Callable[[dict], Any] | None = None
    """Gymnasium view only: drives the other CBVs (None: :class:`rift_env.policies.ReferenceLineFollower`).

    Every callable field (:data:`POLICY_FIELDS`) also takes an import path ``"module:attr"`` (a class
    there is instantiated without arguments), so that a Gymnasium ``env.spec`` holding it serialises
    with ``to_json()`` and is rebuilt by ``from_json()``; the field then holds the imported callable."""

    # --- agents (PettingZoo view) -------------------------------------------------------------------
    agent_ids: str = "vehicles"
    """PettingZoo view: "vehicles": one agent ``cbv_<vehicle id>`` per CBV, from its selection until it
    leaves; "slots": the fixed agents ``cbv_0 .. cbv_<max_cbvs - 1>``, present from reset until the
    scenario ends, each holding at most one CBV at a time (see :class:`rift_env.RiftParallelEnv`). The
    Gymnasium view takes "vehicles" only."""
    max_cycles: int | None = None
    """At most this many ``step()`` calls per episode; the last one truncates every agent (info
    ``scenario_end_reason="max_cycles"``). None: the scenario's own end only."""

    # --- reward (SPEC section 8) ------------------------------------------------------------------
    reward_style: str = "normal"
    """Driving style of the state-wise reward model: "normal" or "aggressive"."""

    def __post_init__(self) -> None:
        set_ = functools.partial(store_field, self)
        _check_scenario_name(self.scenario)
        if self.scenario_config is None:
            set_("scenario_config", scenario_spec(self.scenario).default_config())
        assert self.scenario_config is not None  # set just above
        check_scenario_config(self.scenario, self.scenario_config)
        set_("dt", check_range("dt", self.dt, 0.01, 0.5))
        set_("blocked_speed", check_range("blocked_speed", self.blocked_speed, 0.0))
        set_("blocked_duration_s", check_range("blocked_duration_s", self.blocked_duration_s, 0.0))
        if not isinstance(self.end_on_av_collision, (bool, np.bool_)):
            raise ValueError(f"end_on_av_collision must be a bool, got {self.end_on_av_collision!r}")
        set_("end_on_av_collision", bool(self.end_on_av_collision))
        set_("num_vehicles", check_int("num_vehicles", self.num_vehicles, 0, 200))
        set_("bv_speed_factor", check_interval("bv_speed_factor", self.bv_speed_factor, 0.1, 2.0))
        set_("bv_time_headway", check_interval("bv_time_headway", self.bv_time_headway, 0.3, 5.0))
        set_("bv_politeness", check_interval("bv_politeness", self.bv_politeness, 0.0, 1.0))
        set_("spawn_min_gap", check_range("spawn_min_gap", self.spawn_min_gap, 6.0, 200.0))
        set_("max_vehicle_ids", check_int("max_vehicle_ids", self.max_vehicle_ids, self.num_vehicles + 2, 100_000))
        set_("traffic_backend", check_choice("traffic_backend", self.traffic_backend, TRAFFIC_BACKENDS))
        set_("max_cbvs", check_int("max_cbvs", self.max_cbvs, 1, 16))
        set_("cbv_selection_interval", check_int("cbv_selection_interval", self.cbv_selection_interval, 1))
        set_("cbv_warmup_s", check_range("cbv_warmup_s", self.cbv_warmup_s, 0.0))
        set_("cbv_distance_range", check_interval("cbv_distance_range", self.cbv_distance_range, 0.0))
        set_("interaction_horizon", check_range("interaction_horizon", self.interaction_horizon, 1.0))
        set_("interaction_spacing", check_range("interaction_spacing", self.interaction_spacing, 0.1))
        set_("interaction_max_distance", check_range("interaction_max_distance", self.interaction_max_distance, 1.0))
        set_("interaction_cone_deg", check_range("interaction_cone_deg", self.interaction_cone_deg, 0.0, 180.0))
        set_("delta", check_range("delta", self.delta, 0.0, low_open=True))
        set_("cbv_route_length", check_range("cbv_route_length", self.cbv_route_length, 10.0))
        set_("max_agents", check_int("max_agents", self.max_agents, 1, 256))
        set_("history_frames", check_int("history_frames", self.history_frames, 1, 200))
        set_("neighbour_radius", check_range("neighbour_radius", self.neighbour_radius, 1.0))
        set_("max_polylines", check_int("max_polylines", self.max_polylines, 1, 1024))
        set_("polyline_points", check_int("polyline_points", self.polyline_points, 2, 200))
        set_("polyline_length", check_range("polyline_length", self.polyline_length, 1.0))
        set_("map_radius", check_range("map_radius", self.map_radius, 1.0))
        set_("max_reference_lines", check_int("max_reference_lines", self.max_reference_lines, 1, 16))
        set_("reference_line_points", check_int("reference_line_points", self.reference_line_points, 2, 1000))
        set_("reference_line_spacing", check_range("reference_line_spacing", self.reference_line_spacing, 0.1, 10.0))
        set_("reference_line_merge_distance", check_range("reference_line_merge_distance",
                                                           self.reference_line_merge_distance, 0.0))
        set_("observation_layout", check_choice("observation_layout", self.observation_layout, OBSERVATION_LAYOUTS))
        set_("action_type", check_choice("action_type", self.action_type, ACTION_TYPES))
        set_("n_lon", check_int("n_lon", self.n_lon, 1, 64))
        set_("trajectory_length", check_int("trajectory_length", self.trajectory_length, 2, 400))
        set_("trajectory_channels", check_choice("trajectory_channels", self.trajectory_channels,
                                                  TRAJECTORY_CHANNELS))
        set_("max_acceleration", check_range("max_acceleration", self.max_acceleration, 0.1, 20.0))
        set_("max_steering", check_range("max_steering", self.max_steering, 0.01, math.pi / 3))
        set_("av_action_type", check_choice("av_action_type", self.av_action_type, AV_ACTION_TYPES))
        for name in POLICY_FIELDS:
            value = getattr(self, name)
            if isinstance(value, str):
                set_(name, resolve_callable(name, value))
            elif isinstance(value, dict):
                raise ValueError(f"{name} must be a callable, None or an import path 'module:attr', got a dict "
                                 f"{value!r}: Gymnasium's EnvSpec.to_json() writes a policy object as a dict of its "
                                 "attributes, which cannot be rebuilt; give the policy as an import path for a spec "
                                 "that round-trips")
            check_callable(name, getattr(self, name))
        if getattr(self.av_policy, "world_planner", False) is True:
            set_("av_policy", None)  # rift_env.avs.RuleBasedAV: the world's own (privileged) planner
        set_("agent_ids", check_choice("agent_ids", self.agent_ids, AGENT_IDS))
        if self.max_cycles is not None:
            set_("max_cycles", check_int("max_cycles", self.max_cycles, 1))
        set_("reward_style", check_choice("reward_style", self.reward_style, REWARD_STYLES))

    @property
    def num_candidates(self) -> int:
        """``G``: candidates per CBV for the ``"candidates"`` action type."""
        return self.max_reference_lines * self.n_lon

    @property
    def episode_duration_s(self) -> float:
        """A scenario ends after this much simulated time [s] (a field of ``scenario_config``)."""
        assert self.scenario_config is not None  # __post_init__ sets the default
        return self.scenario_config.episode_duration_s

    @property
    def episode_steps(self) -> int:
        """Number of steps of a full-length scenario."""
        return int(round(self.episode_duration_s / self.dt))


def resolve_callable(name: str, path: str) -> Callable:
    """Import ``"module:attr"`` (``attr`` may be dotted) for the config field ``name``; a class is
    instantiated without arguments.

    Raises:
        ValueError: naming the field and the path, for a malformed path, a module that cannot be
            imported, a missing attribute or an object that is not callable.
    """
    module_name, sep, attr = path.partition(":")
    if not sep or not module_name or not attr or ":" in attr:
        raise ValueError(f"{name} must be a callable, None or an import path 'module:attr', got {path!r}")
    try:
        obj: Any = importlib.import_module(module_name)
    except ImportError as exc:
        raise ValueError(f"{name}: cannot import module {module_name!r} of {path!r}: {exc}") from None
    for part in attr.split("."):
        if not hasattr(obj, part):
            raise ValueError(f"{name}: {path!r} names no attribute {part!r} of {obj!r}")
        obj = getattr(obj, part)
    if inspect.isclass(obj):
        try:
            obj = obj()
        except TypeError as exc:
            raise ValueError(f"{name}: the class {path!r} cannot be instantiated without arguments: {exc}") from None
    if not callable(obj):
        raise ValueError(f"{name}: {path!r} is not callable ({type(obj).__name__})")
    return obj


def first_selection_step(cfg: EnvConfig) -> int | None:
    """The first step at which the world runs CBV selection (a multiple of ``cbv_selection_interval``
    at or after ``cbv_warmup_s``, before the step that ends a full-length scenario), or None."""
    interval, dt, warmup = cfg.cbv_selection_interval, cfg.dt, cfg.cbv_warmup_s
    start = interval * max(1, int(warmup / dt / interval) - 1)  # at or before the first candidate step
    for step in range(start, cfg.episode_steps, interval):
        if step * dt >= warmup - 1e-9:  # the world's test (sim/world.py)
            return step
    return None


def cbv_selection_problems(cfg: EnvConfig, road_diameter: float | None = None) -> tuple[str, ...]:
    """Why a populated episode under ``cfg`` could never select a CBV; empty when it can.

    These settings are valid for rule-based traffic and hand-built scenes (``World``,
    ``RiftSimulation.reset_traffic``), where no CBV is wanted, so :class:`EnvConfig` accepts them;
    the environments, whose agents are the CBVs, refuse them when they are built. The conditions
    follow ``World.cbv_candidates`` / ``World.select_new_cbvs`` and ``cbv.selection``:

    * background vehicles exist (``num_vehicles >= 1``) and a selection step comes before the end of
      a full-length scenario (``cbv_warmup_s``, ``cbv_selection_interval``, ``episode_duration_s``);
    * the AV's route holds at least one interaction point (``interaction_horizon >=
      interaction_spacing``), points can lie in a candidate's cone (``interaction_cone_deg > 0``);
    * ``delta >= interaction_spacing``: points are ``interaction_spacing`` apart along the AV's route,
      so ``|D_bv - D_av|`` is resolved no finer than that and a smaller ``delta`` is met only by the
      luck of the sampling grid;
    * the candidate band ``cbv_distance_range`` has a width (``low < high``) and its near edge can
      reach an interaction point: every point lies within ``interaction_horizon`` of the AV, so a
      candidate ``low`` metres away is at least ``low - interaction_horizon`` from every point, which
      must be within ``interaction_max_distance`` and (being a lower bound of ``D_bv``) below
      ``interaction_horizon + delta``; with ``road_diameter`` (the largest distance between two points
      of the road [m]), ``low`` must not exceed it.

    Args:
        cfg: the configuration.
        road_diameter: the scenario road's diameter [m], or None to skip that test.

    Returns:
        One sentence per problem, naming the fields.
    """
    problems = []
    low, high = cfg.cbv_distance_range
    horizon, spacing = cfg.interaction_horizon, cfg.interaction_spacing
    if cfg.num_vehicles < 1:
        problems.append("num_vehicles is 0: there is no background vehicle to select")
    if first_selection_step(cfg) is None:
        problems.append(f"no selection step before the end of the episode: selection runs every "
                        f"cbv_selection_interval={cfg.cbv_selection_interval} steps from cbv_warmup_s="
                        f"{cfg.cbv_warmup_s} s, and the episode ends at episode_duration_s={cfg.episode_duration_s} s")
    if horizon < spacing:
        problems.append(f"interaction_horizon ({horizon} m) < interaction_spacing ({spacing} m): the AV's route "
                        "holds no interaction point")
    if cfg.interaction_cone_deg <= 0.0:
        problems.append("interaction_cone_deg is 0: no interaction point lies inside a candidate's cone; use > 0")
    if cfg.delta < spacing:
        problems.append(f"delta ({cfg.delta} m) < interaction_spacing ({spacing} m): interaction points are "
                        "interaction_spacing apart, so |D_bv - D_av| is resolved no finer than that; use "
                        "delta >= interaction_spacing")
    if not low < high:
        problems.append(f"cbv_distance_range {cfg.cbv_distance_range} is empty: use low < high")
    if low > horizon + cfg.interaction_max_distance:
        problems.append(f"cbv_distance_range[0] ({low} m) > interaction_horizon + interaction_max_distance "
                        f"({horizon + cfg.interaction_max_distance} m): every candidate is farther than "
                        "interaction_max_distance from every interaction point")
    elif low >= 2.0 * horizon + cfg.delta:
        problems.append(f"cbv_distance_range[0] ({low} m) >= 2 * interaction_horizon + delta "
                        f"({2.0 * horizon + cfg.delta} m): every candidate's D_bv exceeds D_av + delta")
    if road_diameter is not None and low > road_diameter:
        problems.append(f"cbv_distance_range[0] ({low} m) exceeds the road's diameter ({road_diameter:.1f} m): "
                        "no vehicle is that far from the AV")
    return tuple(problems)


def check_cbv_selection(cfg: EnvConfig, road_diameter: float | None = None) -> None:
    """Raise :class:`ValueError` listing :func:`cbv_selection_problems`, if any."""
    problems = cbv_selection_problems(cfg, road_diameter)
    if problems:
        raise ValueError("this configuration can never select a CBV (an environment needs CBVs as its agents): "
                         + "; ".join(problems))


_ENV_FIELDS = {f.name for f in dataclasses.fields(EnvConfig)}


def make_config(config: EnvConfig | None = None, **overrides: Any) -> EnvConfig:
    """Build an :class:`EnvConfig` from a base config and keyword overrides.

    Keywords naming a field of the chosen scenario's config class (``scenario=`` or the base's
    scenario) go to ``scenario_config``; the others to :class:`EnvConfig`. A change of scenario starts
    from the new scenario's default config.

    Raises:
        ValueError: for an unknown scenario or keyword (the message lists the valid ones) or an
            invalid value.
    """
    base = config if config is not None else EnvConfig()
    if not isinstance(base, EnvConfig):
        raise ValueError(f"config must be an EnvConfig, got {base!r}")
    scenario = overrides.get("scenario", base.scenario)
    _check_scenario_name(scenario)
    spec = scenario_spec(scenario)
    scenario_fields = {f.name for f in dataclasses.fields(spec.config_class)}
    unknown = sorted(set(overrides) - _ENV_FIELDS - scenario_fields)
    if unknown:
        raise UnknownFieldError(f"unknown config field(s) {unknown} (got an unexpected keyword argument "
                                f"{unknown[0]!r}); valid fields are {sorted(_ENV_FIELDS)} and, for "
                         f"scenario {scenario!r}, {sorted(scenario_fields)}")
    scenario_overrides = {k: v for k, v in overrides.items() if k in scenario_fields}
    env_overrides = {k: v for k, v in overrides.items() if k in _ENV_FIELDS}
    if "scenario_config" in env_overrides:
        scenario_config = env_overrides.pop("scenario_config")
    else:
        scenario_config = base.scenario_config if scenario == base.scenario else spec.default_config()
    if scenario_overrides:
        if not isinstance(scenario_config, spec.config_class):
            raise ValueError(f"scenario_config of scenario {scenario!r} must be a {spec.config_class.__name__}, "
                             f"got {scenario_config!r}")
        scenario_config = dataclasses.replace(scenario_config, **scenario_overrides)
    env_overrides["scenario"] = scenario
    return dataclasses.replace(base, scenario_config=scenario_config, **env_overrides)


__all__ = ["ACTION_TYPES", "AGENT_IDS", "AV_ACTION_TYPES", "OBSERVATION_LAYOUTS", "POLICY_FIELDS", "TRAFFIC_BACKENDS",
           "UnknownFieldError",
           "resolve_callable", "SCENARIOS", "EnvConfig", "IntersectionConfig",
           "cbv_selection_problems", "check_cbv_selection", "first_selection_step", "make_config"]
