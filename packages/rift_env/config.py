"""Configuration of the RIFT environments.

Two frozen dataclasses: :class:`IntersectionConfig` describes the road geometry of the Intersection
scenario, :class:`EnvConfig` everything else (traffic, CBV selection, observations, actions, episode
end). Both validate in ``__post_init__`` and raise :class:`ValueError` naming the field and the allowed
values. Build them with keyword overrides through :func:`make_config`, which routes each keyword to the
dataclass that owns it and rejects unknown names with the list of valid ones.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import numbers
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

ACTION_TYPES = ("trajectory", "candidates", "continuous")
AV_ACTION_TYPES = ("trajectory", "continuous")
SCENARIOS = ("intersection",)
OBSERVATION_LAYOUTS = ("nested", "flat")
TRAJECTORY_CHANNELS = (2, 6)
REWARD_STYLES = ("normal", "aggressive")


def _as_float(name: str, value: Any) -> float:
    """``value`` as a finite Python float; any real number (``int``, ``float``, numpy scalars) but bool."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ValueError(f"{name} must be a finite real number, got {value!r} ({type(value).__name__})")
    try:
        out = float(value)
    except (OverflowError, ValueError, TypeError):
        out = math.inf
    if not math.isfinite(out):
        shown = repr(value) if len(repr(value)) <= 40 else f"{repr(value)[:37]}..."
        raise ValueError(f"{name} must be a finite real number, got {shown}")
    return out


def _check_range(name: str, value: Any, low: float | None = None, high: float | None = None,
                 *, low_open: bool = False) -> float:
    """Check a real number against ``[low, high]`` (``(low, high]`` with ``low_open``); return it as float."""
    x = _as_float(name, value)
    if low is not None and (x < low or (low_open and x == low)):
        bound = f"> {low}" if low_open else f">= {low}"
        raise ValueError(f"{name} must be {bound}, got {value!r}")
    if high is not None and x > high:
        raise ValueError(f"{name} must be <= {high}, got {value!r}")
    return x


def _check_int(name: str, value: Any, low: int, high: int | None = None) -> int:
    """Check an integer (``int`` or a numpy integer, not bool, not a float such as ``2.0``) against
    ``[low, high]``; return it as a Python int."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise ValueError(f"{name} must be an integer, got {value!r} ({type(value).__name__})")
    x = int(value)
    if x < low or (high is not None and x > high):
        allowed = f"in [{low}, {high}]" if high is not None else f">= {low}"
        raise ValueError(f"{name} must be an integer {allowed}, got {x}")
    return x


def _check_interval(name: str, value: Any, low: float, high: float | None = None) -> tuple[float, float]:
    """Check a ``(low, high)`` pair of real numbers within ``[low, high]``; return it as a tuple of floats."""
    if not (isinstance(value, (tuple, list)) and len(value) == 2):
        raise ValueError(f"{name} must be a (low, high) pair, got {value!r}")
    pair = (_check_range(f"{name}[0]", value[0], low, high), _check_range(f"{name}[1]", value[1], low, high))
    if pair[0] > pair[1]:
        raise ValueError(f"{name} must satisfy low <= high, got {value!r}")
    return pair


def _check_choice(name: str, value: Any, choices: tuple) -> Any:
    """Check that ``value`` is one of ``choices`` (same type: ``2.0`` is not the integer choice ``2``)."""
    for choice in choices:
        if type(choice) is str and isinstance(value, str) and value == choice:
            return choice
        if type(choice) is int and isinstance(value, numbers.Integral) and not isinstance(value, bool) \
                and int(value) == choice:
            return choice
    raise ValueError(f"{name} must be one of {list(choices)}, got {value!r}")


def _check_scenario_name(value: Any) -> None:
    if not isinstance(value, str):
        raise ValueError(f"scenario must be a scenario name (str), got {value!r} ({type(value).__name__})")


def _check_callable(name: str, value: Any) -> None:
    if value is not None and not callable(value):
        raise ValueError(f"{name} must be a callable or None, got {value!r}")


def _normalise(obj: Any, name: str, value: Any) -> None:
    """Store a checked value on a frozen dataclass (plain Python types only)."""
    object.__setattr__(obj, name, value)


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
        set_ = functools.partial(_normalise, self)
        set_("lane_width", _check_range("lane_width", self.lane_width, 2.0, 6.0))
        set_("right_turn_radius", _check_range("right_turn_radius", self.right_turn_radius, 4.0, 50.0))
        set_("speed_limit", _check_range("speed_limit", self.speed_limit, 1.0, 40.0))
        set_("left_turn_speed_limit", _check_range("left_turn_speed_limit", self.left_turn_speed_limit, 1.0, 40.0))
        set_("right_turn_speed_limit", _check_range("right_turn_speed_limit", self.right_turn_speed_limit, 1.0, 40.0))
        set_("approach_length", _check_range("approach_length", self.approach_length, 10.0 * self.speed_limit,
                                             2000.0))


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
        set_ = functools.partial(_normalise, self)
        _check_scenario_name(self.scenario)
        set_("scenario", _check_choice("scenario", self.scenario, SCENARIOS))
        if not isinstance(self.scenario_config, IntersectionConfig):
            raise ValueError(f"scenario_config must be an IntersectionConfig, got {self.scenario_config!r}")
        set_("dt", _check_range("dt", self.dt, 0.01, 0.5))
        set_("episode_duration_s", _check_range("episode_duration_s", self.episode_duration_s, 1.0, 3600.0))
        set_("blocked_speed", _check_range("blocked_speed", self.blocked_speed, 0.0))
        set_("blocked_duration_s", _check_range("blocked_duration_s", self.blocked_duration_s, 0.0))
        set_("num_vehicles", _check_int("num_vehicles", self.num_vehicles, 0, 200))
        set_("av_spawn_range", _check_interval("av_spawn_range", self.av_spawn_range, 0.0,
                                               self.scenario_config.approach_length - 10.0))
        set_("bv_speed_factor", _check_interval("bv_speed_factor", self.bv_speed_factor, 0.1, 2.0))
        set_("bv_time_headway", _check_interval("bv_time_headway", self.bv_time_headway, 0.3, 5.0))
        set_("bv_politeness", _check_interval("bv_politeness", self.bv_politeness, 0.0, 1.0))
        set_("spawn_min_gap", _check_range("spawn_min_gap", self.spawn_min_gap, 6.0, 200.0))
        set_("max_vehicle_ids", _check_int("max_vehicle_ids", self.max_vehicle_ids, self.num_vehicles + 2, 100_000))
        set_("max_cbvs", _check_int("max_cbvs", self.max_cbvs, 1, 16))
        set_("cbv_selection_interval", _check_int("cbv_selection_interval", self.cbv_selection_interval, 1))
        set_("cbv_warmup_s", _check_range("cbv_warmup_s", self.cbv_warmup_s, 0.0))
        set_("cbv_distance_range", _check_interval("cbv_distance_range", self.cbv_distance_range, 0.0))
        set_("interaction_horizon", _check_range("interaction_horizon", self.interaction_horizon, 1.0))
        set_("interaction_spacing", _check_range("interaction_spacing", self.interaction_spacing, 0.1))
        set_("interaction_max_distance", _check_range("interaction_max_distance", self.interaction_max_distance, 1.0))
        set_("interaction_cone_deg", _check_range("interaction_cone_deg", self.interaction_cone_deg, 0.0, 180.0))
        set_("delta", _check_range("delta", self.delta, 0.0, low_open=True))
        set_("cbv_route_length", _check_range("cbv_route_length", self.cbv_route_length, 10.0))
        set_("max_agents", _check_int("max_agents", self.max_agents, 1, 256))
        set_("history_frames", _check_int("history_frames", self.history_frames, 1, 200))
        set_("neighbour_radius", _check_range("neighbour_radius", self.neighbour_radius, 1.0))
        set_("max_polylines", _check_int("max_polylines", self.max_polylines, 1, 1024))
        set_("polyline_points", _check_int("polyline_points", self.polyline_points, 2, 200))
        set_("polyline_length", _check_range("polyline_length", self.polyline_length, 1.0))
        set_("map_radius", _check_range("map_radius", self.map_radius, 1.0))
        set_("max_reference_lines", _check_int("max_reference_lines", self.max_reference_lines, 1, 16))
        set_("reference_line_points", _check_int("reference_line_points", self.reference_line_points, 2, 1000))
        set_("reference_line_spacing", _check_range("reference_line_spacing", self.reference_line_spacing, 0.1, 10.0))
        set_("reference_line_merge_distance", _check_range("reference_line_merge_distance",
                                                           self.reference_line_merge_distance, 0.0))
        set_("observation_layout", _check_choice("observation_layout", self.observation_layout, OBSERVATION_LAYOUTS))
        set_("action_type", _check_choice("action_type", self.action_type, ACTION_TYPES))
        set_("n_lon", _check_int("n_lon", self.n_lon, 1, 64))
        set_("trajectory_length", _check_int("trajectory_length", self.trajectory_length, 2, 400))
        set_("trajectory_channels", _check_choice("trajectory_channels", self.trajectory_channels,
                                                  TRAJECTORY_CHANNELS))
        set_("max_acceleration", _check_range("max_acceleration", self.max_acceleration, 0.1, 20.0))
        set_("max_steering", _check_range("max_steering", self.max_steering, 0.01, math.pi / 3))
        set_("av_action_type", _check_choice("av_action_type", self.av_action_type, AV_ACTION_TYPES))
        for name in ("candidate_generator", "av_policy", "background_cbv_policy"):
            _check_callable(name, getattr(self, name))
        set_("reward_style", _check_choice("reward_style", self.reward_style, REWARD_STYLES))

    @property
    def num_candidates(self) -> int:
        """``G``: candidates per CBV for the ``"candidates"`` action type."""
        return self.max_reference_lines * self.n_lon

    @property
    def episode_steps(self) -> int:
        """Number of steps of a full-length scenario."""
        return int(round(self.episode_duration_s / self.dt))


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
    _check_scenario_name(overrides.get("scenario", base.scenario))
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
