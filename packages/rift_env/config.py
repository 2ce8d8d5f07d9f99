"""Configuration of the RIFT environments.

Two frozen dataclasses: :class:`IntersectionConfig` describes the road geometry of the Intersection
scenario, :class:`EnvConfig` everything else (traffic, CBV selection, observations, actions, episode
end). Both validate in ``__post_init__`` and raise :class:`ValueError` naming the field and the allowed
values. Build them with keyword overrides through :func:`make_config`, which routes each keyword to the
dataclass that owns it and rejects unknown names with the list of valid ones.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

ACTION_TYPES = ("trajectory", "candidates", "continuous")
AV_ACTION_TYPES = ("trajectory", "continuous")
SCENARIOS = ("intersection",)
OBSERVATION_LAYOUTS = ("nested", "flat")


def _check_range(name: str, value: float, low: float | None = None, high: float | None = None,
                 *, low_open: bool = False) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    if low is not None and (value < low or (low_open and value == low)):
        bound = f"> {low}" if low_open else f">= {low}"
        raise ValueError(f"{name} must be {bound}, got {value!r}")
    if high is not None and value > high:
        raise ValueError(f"{name} must be <= {high}, got {value!r}")


def _check_int(name: str, value: int, low: int, high: int | None = None) -> None:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ValueError(f"{name} must be an int, got {value!r}")
    _check_range(name, value, low, high)


def _check_interval(name: str, value: tuple[float, float], low: float, high: float | None = None) -> None:
    if not (isinstance(value, (tuple, list)) and len(value) == 2):
        raise ValueError(f"{name} must be a (low, high) pair, got {value!r}")
    _check_range(f"{name}[0]", value[0], low, high)
    _check_range(f"{name}[1]", value[1], low, high)
    if value[0] > value[1]:
        raise ValueError(f"{name} must satisfy low <= high, got {value!r}")


def _check_choice(name: str, value: str, choices: tuple[str, ...]) -> None:
    if value not in choices:
        raise ValueError(f"{name} must be one of {list(choices)}, got {value!r}")


@dataclass(frozen=True)
class IntersectionConfig:
    """Geometry of the 4-way, two-lanes-per-direction Intersection scenario."""

    lane_width: float = 4.0
    """Width of every lane [m]."""
    approach_length: float = 150.0
    """Length of each approach and exit road [m] (>= 10 s of driving at ``speed_limit``)."""
    right_turn_radius: float = 10.0
    """Radius of the right-turn arcs, from the outer lane [m]."""
    speed_limit: float = 13.9
    """Speed limit on approaches, exits and straight movements [m/s] (50 km/h)."""
    left_turn_speed_limit: float = 9.0
    """Speed limit on the left-turn arcs [m/s]."""
    right_turn_speed_limit: float = 7.0
    """Speed limit on the right-turn arcs [m/s]."""

    def __post_init__(self) -> None:
        _check_range("lane_width", self.lane_width, 2.0, 6.0)
        _check_range("right_turn_radius", self.right_turn_radius, 4.0, 50.0)
        _check_range("speed_limit", self.speed_limit, 1.0, 40.0)
        _check_range("left_turn_speed_limit", self.left_turn_speed_limit, 1.0, 40.0)
        _check_range("right_turn_speed_limit", self.right_turn_speed_limit, 1.0, 40.0)
        _check_range("approach_length", self.approach_length, 10.0 * self.speed_limit, 2000.0)


@dataclass(frozen=True)
class EnvConfig:
    """Everything about a RIFT environment except the road geometry."""

    scenario: str = "intersection"
    """Scenario name; one of :data:`SCENARIOS`."""
    scenario_config: IntersectionConfig = field(default_factory=IntersectionConfig)
    """Road geometry of the scenario."""

    # --- time and episode end -------------------------------------------------------------------
    dt: float = 0.1
    """Simulation, policy and trajectory time step [s]."""
    episode_duration_s: float = 40.0
    """A scenario ends after this much simulated time [s]."""
    blocked_speed: float = 0.1
    """The AV counts as blocked below this speed [m/s] ..."""
    blocked_duration_s: float = 3.0
    """... for longer than this [s]; the scenario then ends."""

    # --- traffic ----------------------------------------------------------------------------------
    num_vehicles: int = 24
    """Background vehicles (BVs and CBVs) kept on the road; new ones enter at the entrances."""
    av_spawn_range: tuple[float, float] = (20.0, 50.0)
    """Longitudinal position of the AV on its approach at reset [m]."""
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
    e.g. ``agent_history`` ``(A * T * 8,)``), as Stable-Baselines3 expects of ``Dict`` entries."""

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
    """Gymnasium view only: drives the other CBVs (None: :class:`rift_env.policies.ReferenceLineFollower`)."""

    # --- reward (SPEC section 8) ------------------------------------------------------------------
    reward_style: str = "normal"
    """Driving style of the state-wise reward model: "normal" or "aggressive"."""

    def __post_init__(self) -> None:
        _check_choice("scenario", self.scenario, SCENARIOS)
        if not isinstance(self.scenario_config, IntersectionConfig):
            raise ValueError(f"scenario_config must be an IntersectionConfig, got {self.scenario_config!r}")
        _check_range("dt", self.dt, 0.01, 0.5)
        _check_range("episode_duration_s", self.episode_duration_s, 1.0, 3600.0)
        _check_range("blocked_speed", self.blocked_speed, 0.0)
        _check_range("blocked_duration_s", self.blocked_duration_s, 0.0)
        _check_int("num_vehicles", self.num_vehicles, 0, 200)
        _check_interval("av_spawn_range", self.av_spawn_range, 0.0, self.scenario_config.approach_length - 10.0)
        _check_interval("bv_speed_factor", self.bv_speed_factor, 0.1, 2.0)
        _check_interval("bv_time_headway", self.bv_time_headway, 0.3, 5.0)
        _check_interval("bv_politeness", self.bv_politeness, 0.0, 1.0)
        _check_range("spawn_min_gap", self.spawn_min_gap, 6.0, 200.0)
        _check_int("max_vehicle_ids", self.max_vehicle_ids, self.num_vehicles + 2, 100_000)
        _check_int("max_cbvs", self.max_cbvs, 1, 16)
        _check_int("cbv_selection_interval", self.cbv_selection_interval, 1)
        _check_range("cbv_warmup_s", self.cbv_warmup_s, 0.0)
        _check_interval("cbv_distance_range", self.cbv_distance_range, 0.0)
        _check_range("interaction_horizon", self.interaction_horizon, 1.0)
        _check_range("interaction_spacing", self.interaction_spacing, 0.1, low_open=False)
        _check_range("interaction_max_distance", self.interaction_max_distance, 1.0)
        _check_range("interaction_cone_deg", self.interaction_cone_deg, 0.0, 180.0)
        _check_range("delta", self.delta, 0.0, low_open=True)
        _check_range("cbv_route_length", self.cbv_route_length, 10.0)
        _check_int("max_agents", self.max_agents, 1, 256)
        _check_int("history_frames", self.history_frames, 1, 200)
        _check_range("neighbour_radius", self.neighbour_radius, 1.0)
        _check_int("max_polylines", self.max_polylines, 1, 1024)
        _check_int("polyline_points", self.polyline_points, 2, 200)
        _check_range("polyline_length", self.polyline_length, 1.0)
        _check_range("map_radius", self.map_radius, 1.0)
        _check_int("max_reference_lines", self.max_reference_lines, 1, 16)
        _check_int("reference_line_points", self.reference_line_points, 2, 1000)
        _check_range("reference_line_spacing", self.reference_line_spacing, 0.1, 10.0)
        _check_range("reference_line_merge_distance", self.reference_line_merge_distance, 0.0)
        _check_choice("observation_layout", self.observation_layout, OBSERVATION_LAYOUTS)
        _check_choice("action_type", self.action_type, ACTION_TYPES)
        _check_int("n_lon", self.n_lon, 1, 64)
        if self.candidate_generator is not None and not callable(self.candidate_generator):
            raise ValueError(f"candidate_generator must be a callable or None, got {self.candidate_generator!r}")
        _check_int("trajectory_length", self.trajectory_length, 2, 400)
        if self.trajectory_channels not in (2, 6):
            raise ValueError(f"trajectory_channels must be 2 or 6, got {self.trajectory_channels!r}")
        _check_range("max_acceleration", self.max_acceleration, 0.1, 20.0)
        _check_range("max_steering", self.max_steering, 0.01, math.pi / 3)
        _check_choice("av_action_type", self.av_action_type, AV_ACTION_TYPES)
        for name in ("av_policy", "background_cbv_policy"):
            value = getattr(self, name)
            if value is not None and not callable(value):
                raise ValueError(f"{name} must be a callable or None, got {value!r}")
        _check_choice("reward_style", self.reward_style, ("normal", "aggressive"))

    @property
    def num_candidates(self) -> int:
        """``G``: candidates per CBV for the ``"candidates"`` action type."""
        return self.max_reference_lines * self.n_lon

    @property
    def episode_steps(self) -> int:
        """Number of steps of a full-length scenario."""
        return int(round(self.episode_duration_s / self.dt))


_ENV_FIELDS = {f.name for f in dataclasses.fields(EnvConfig)}
_SCENARIO_FIELDS = {f.name for f in dataclasses.fields(IntersectionConfig)}


def make_config(config: EnvConfig | None = None, **overrides: Any) -> EnvConfig:
    """Build an :class:`EnvConfig` from a base config and keyword overrides.

    Keywords naming a field of :class:`IntersectionConfig` go to ``scenario_config``; the others to
    :class:`EnvConfig`.

    Raises:
        ValueError: for an unknown keyword (the message lists the valid ones) or an invalid value.
    """
    base = config if config is not None else EnvConfig()
    if not isinstance(base, EnvConfig):
        raise ValueError(f"config must be an EnvConfig, got {base!r}")
    unknown = sorted(set(overrides) - _ENV_FIELDS - _SCENARIO_FIELDS)
    if unknown:
        valid = sorted(_ENV_FIELDS | _SCENARIO_FIELDS)
        raise ValueError(f"unknown config field(s) {unknown}; valid fields are {valid}")
    scenario_overrides = {k: v for k, v in overrides.items() if k in _SCENARIO_FIELDS}
    env_overrides = {k: v for k, v in overrides.items() if k in _ENV_FIELDS}
    scenario_config = env_overrides.pop("scenario_config", base.scenario_config)
    if scenario_overrides:
        scenario_config = dataclasses.replace(scenario_config, **scenario_overrides)
    return dataclasses.replace(base, scenario_config=scenario_config, **env_overrides)
