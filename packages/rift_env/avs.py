"""AVs under test that need no learning (docs/av_zoo.md), each usable as ``av_policy=``.

* :class:`RuleBasedAV`: the **rule-based privileged reference AV**, the world's own AV planner (IDM
  car following on its route with privileged state, lane keeping, and the junction manager's right
  of way, served first). It reads the world, not the observation: ``av_policy=RuleBasedAV()`` resolves
  to ``None`` (:class:`~rift_env.config.Policies`), the rule-based planner. It is the reference of the
  ΔDS of :mod:`examples/evaluate_av.py`, as PDM-Lite is in the paper.
* :class:`IDMOnlyAV`: the **IDM-only AV**, the weakest baseline: from its observation it follows its
  route's reference line at the lane's speed limit with IDM car following behind the nearest vehicle
  on that line; it neither yields at junctions nor looks at crossing or merging traffic.
  ``car_following=False`` makes it a constant-velocity AV (it keeps the speed limit whatever is ahead).
* :class:`GapAcceptanceAV`: a **gap-acceptance AV** that looks at crossing traffic from its observation
  alone: of the lattice candidates on its route's reference line, it drives the fastest whose next
  seconds keep a margin from every neighbour's constant-velocity prediction.

This module does not import torch.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import ClassVar

import numpy as np

from rift_env.candidates import LatticeGenerator
from rift_env.policies import ReferenceLineFollower
from rift_env.sim.vehicles import IDM_TIME_HEADWAY

MAP_ON_ROUTE, MAP_SPEED_LIMIT = 5, 6
"""Channels of the observation's ``map`` points: the on-route flag and the lane's speed limit [m/s]."""


@dataclass(frozen=True)
class RuleBasedAV:
    """The rule-based privileged reference AV: the world's own AV planner (see the module docstring).

    ``av_policy=RuleBasedAV()`` (or the import path ``"rift_env.avs:RuleBasedAV"``) is the same as
    ``av_policy=None``: :class:`~rift_env.config.Policies` keeps ``None``.
    """

    world_planner: ClassVar[bool] = True
    """Marks the world's own planner for :class:`~rift_env.config.Policies`."""

    def __call__(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        """Not callable: the world drives this AV itself (give the instance as ``av_policy``).

        Raises:
            RuntimeError: always.
        """
        raise RuntimeError("RuleBasedAV is the world's own AV planner (privileged state and right of way), not a "
                           "function of the observation: give it as av_policy=, which the environment turns into None")


def speed_limit_ahead(obs: dict[str, np.ndarray]) -> float | None:
    """The speed limit [m/s] of the map point nearest the vehicle among those on its route (among all
    map points when none is on its route); None when the observation has no map point."""
    points = obs["map"][obs["map_mask"] > 0].reshape(-1, obs["map"].shape[-1])
    points = points[np.any(points[:, :4] != 0.0, axis=1)]  # padded points of a real segment are zeros
    if points.shape[0] == 0:
        return None
    on_route = points[points[:, MAP_ON_ROUTE] > 0.5]
    candidates = on_route if on_route.shape[0] else points
    nearest = int(np.argmin(np.hypot(candidates[:, 0], candidates[:, 1])))
    return float(candidates[nearest, MAP_SPEED_LIMIT])


@dataclass(frozen=True)
class IDMOnlyAV:
    """The IDM-only AV (see the module docstring): :class:`~rift_env.policies.ReferenceLineFollower` on
    reference line 0 (the lane path along its route) at ``speed_factor`` times the speed limit of its
    lane.

    Args:
        speed_factor: desired speed as a factor of the speed limit read from the map.
        default_speed: desired speed [m/s] when the map shows no lane.
        car_following: IDM behind the nearest vehicle on the line; False: a constant-velocity AV that
            ignores every other vehicle.
        time_headway: IDM time headway [s].
        horizon: trajectory points (0.1 s apart; the env's ``trajectory_length``).
        dt: time step [s].
        action_type: "trajectory" (the env's default ``av_action_type``) or "continuous".
    """

    speed_factor: float = 1.0
    default_speed: float = 10.0
    car_following: bool = True
    time_headway: float = IDM_TIME_HEADWAY
    horizon: int = 80
    dt: float = 0.1
    action_type: str = "trajectory"

    def __post_init__(self) -> None:
        if not (isinstance(self.speed_factor, (int, float)) and 0.0 < self.speed_factor <= 2.0):
            raise ValueError(f"speed_factor must be in (0, 2], got {self.speed_factor!r}")
        if self.action_type not in ("trajectory", "continuous"):
            raise ValueError(f"action_type must be 'trajectory' or 'continuous', got {self.action_type!r}")

    def __call__(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        """The AV's action for one observation: a :class:`~rift_env.policies.ReferenceLineFollower` on line
        0 at ``speed_factor`` times the speed limit ahead (``default_speed`` without one), with the other
        agents masked out for the constant-velocity variant."""
        limit = speed_limit_ahead(obs)
        target = self.default_speed if limit is None else self.speed_factor * limit
        follower = ReferenceLineFollower(target_speed=float(target), line=0, horizon=self.horizon, dt=self.dt,
                                         action_type=self.action_type, time_headway=self.time_headway)
        if not self.car_following:
            obs = {**obs, "agent_mask": np.concatenate([obs["agent_mask"][:1], np.zeros_like(obs["agent_mask"][1:])])}
        return follower(obs)


@dataclass(frozen=True)
class GapAcceptanceAV:
    """The gap-acceptance AV (see the module docstring).

    Each step it builds the lattice candidates of reference line 0 (:class:`~rift_env.candidates.LatticeGenerator`:
    target speeds ``linspace(0, max_speed_factor * speed_limit, n_lon)``, from the AV's speed at the
    lattice's rates) and predicts every observed neighbour at constant velocity (its current position
    and velocity in the AV's frame). A candidate is accepted when, at each step of its first
    ``look_ahead_s`` seconds, its point is more than ``margin`` metres from every neighbour's predicted
    centre. It drives the fastest accepted candidate among those at most ``cruise_factor`` times the
    speed limit, and the slowest profile (a stop) when none is accepted.

    Args:
        margin: centre distance a candidate must keep from every predicted neighbour [m].
        look_ahead_s: seconds of each candidate that are checked.
        cruise_factor: the fastest target speed it picks, as a factor of the speed limit.
        n_lon: target speeds of the lattice.
        max_speed_factor: the lattice's fastest target speed as a factor of the speed limit.
        speed_limit: the lattice's speed limit [m/s] (the env's ``scenario.speed_limit`` makes its
            indices those of the env's candidates); None: the map's speed limit ahead
            (:func:`speed_limit_ahead`), ``default_speed`` without one.
        default_speed: speed limit [m/s] when ``speed_limit`` is None and the map shows no lane.
        horizon: trajectory points (0.1 s apart; the env's ``trajectory_length``).
        dt: time step [s].
    """

    margin: float = 4.0
    look_ahead_s: float = 3.0
    cruise_factor: float = 1.0
    n_lon: int = 8
    max_speed_factor: float = 1.25
    speed_limit: float | None = None
    default_speed: float = 10.0
    horizon: int = 80
    dt: float = 0.1

    def __post_init__(self) -> None:
        for name in ("margin", "look_ahead_s", "cruise_factor", "max_speed_factor", "default_speed", "dt"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and np.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive number, got {value!r}")
        if not (isinstance(self.n_lon, int) and self.n_lon >= 2):
            raise ValueError(f"n_lon must be an int >= 2, got {self.n_lon!r}")
        if self.speed_limit is not None and not self.speed_limit > 0:
            raise ValueError(f"speed_limit must be > 0 or None, got {self.speed_limit!r}")

    def lattice(self, obs: dict[str, np.ndarray]) -> LatticeGenerator:
        """The lattice of ``obs``'s speed limit (``speed_limit``, or the map's)."""
        limit = self.speed_limit if self.speed_limit is not None else speed_limit_ahead(obs)
        return LatticeGenerator(n_lon=self.n_lon, horizon=self.horizon, dt=self.dt,
                                speed_limit=float(self.default_speed if limit is None else limit),
                                max_speed_factor=self.max_speed_factor)

    def target_speed_index(self, obs: dict[str, np.ndarray]) -> int:
        """The index of the chosen target speed in the lattice's ``target_speeds``."""
        index, _ = self._choose(obs)
        return index

    def __call__(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        """The chosen candidate, ``(horizon, 2)`` in the AV's frame."""
        _, trajectory = self._choose(obs)
        return trajectory

    def _choose(self, obs: dict[str, np.ndarray]) -> tuple[int, np.ndarray]:
        lattice = self.lattice(obs)
        steps = max(1, min(self.horizon, int(round(self.look_ahead_s / self.dt))))
        t = self.dt * np.arange(1, steps + 1)
        current = obs["agent_history"][1:, -1]
        valid = (obs["agent_mask"][1:] > 0) & (obs["agent_history_mask"][1:, -1] > 0)
        neighbours = current[valid]
        predicted = neighbours[:, None, :2] + neighbours[:, None, 4:6] * t[None, :, None]  # (N, steps, 2)
        allowed = np.flatnonzero(lattice.target_speeds <= self.cruise_factor * lattice.speed_limit + 1e-9)
        for k in allowed[::-1]:
            trajectory = lattice.candidate(obs, 0, int(k))
            gaps = np.linalg.norm(trajectory[None, :steps].astype(np.float64) - predicted, axis=-1)
            if gaps.size == 0 or float(gaps.min()) > self.margin:
                return int(k), trajectory
        return 0, lattice.candidate(obs, 0, 0)


ConstantVelocityAV = replace(IDMOnlyAV(), car_following=False)
"""The constant-velocity variant of :class:`IDMOnlyAV` (an instance)."""

__all__ = ["ConstantVelocityAV", "GapAcceptanceAV", "IDMOnlyAV", "RuleBasedAV", "speed_limit_ahead"]
