"""Comfort, driving score and blocking (SPEC section 13, Bench2Drive conventions)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType

import numpy as np


@dataclass(frozen=True)
class ComfortBounds:
    """Bench2Drive comfort bounds; a sample is comfortable strictly inside all of them."""

    a_long_min: float = -4.05
    """Lower bound of the longitudinal acceleration [m/s2]."""
    a_long_max: float = 2.40
    """Upper bound of the longitudinal acceleration [m/s2]."""
    a_lat_max: float = 4.89
    """Bound of the absolute lateral acceleration [m/s2]."""
    jerk_max: float = 8.37
    """Bound of the absolute longitudinal jerk [m/s3]."""


COMFORT_BOUNDS = ComfortBounds()

INFRACTION_PENALTIES: Mapping[str, float] = MappingProxyType({
    "collision_pedestrian": 0.5,
    "collision_vehicle": 0.6,
    "collision_static": 0.65,
    "red_light": 0.7,
    "stop_sign": 0.8,
})
"""Multiplicative Driving Score penalty per infraction (Bench2Drive). The simulator has neither
pedestrians, static obstacles, traffic lights nor stop signs, so only ``collision_vehicle`` occurs."""


def uncomfortable(a_long: np.ndarray, a_lat: np.ndarray, jerk: np.ndarray,
                  bounds: ComfortBounds = COMFORT_BOUNDS) -> np.ndarray:
    """Whether samples lie outside the comfort bounds.

    Comfortable means ``a_long_min < a_long < a_long_max`` and ``|a_lat| < a_lat_max`` and
    ``|jerk| < jerk_max``; a value on a bound is uncomfortable. A NaN component (e.g. the jerk of a
    vehicle's first sample, which has no previous acceleration) is not judged.

    Args:
        a_long: signed longitudinal acceleration [m/s2].
        a_lat: lateral acceleration [m/s2].
        jerk: longitudinal jerk [m/s3].
        bounds: the bounds (default Bench2Drive's).

    Returns:
        Boolean array of the broadcast shape of the inputs.
    """
    a_long, a_lat, jerk = (np.asarray(x, dtype=np.float64) for x in (a_long, a_lat, jerk))
    with np.errstate(invalid="ignore"):
        return ((a_long <= bounds.a_long_min) | (a_long >= bounds.a_long_max)
                | (np.abs(a_lat) >= bounds.a_lat_max) | (np.abs(jerk) >= bounds.jerk_max))


def driving_score(route_completion: np.ndarray | float, infractions: Mapping[str, np.ndarray | int]) -> np.ndarray:
    """Driving Score: route completion times the product of the infraction penalties.

    ``DS = RC * prod_k penalty_k ** count_k`` with the penalties of :data:`INFRACTION_PENALTIES`.

    Args:
        route_completion: route completion [%] in [0, 100] (array or scalar; clipped to the range).
        infractions: infraction name -> number of occurrences (int or array broadcastable with
            ``route_completion``), e.g. ``{"collision_vehicle": 1}``.

    Returns:
        Driving Score [%] in [0, 100], of the broadcast shape.

    Raises:
        ValueError: for an unknown infraction name or a negative count.
    """
    score = np.clip(np.asarray(route_completion, dtype=np.float64), 0.0, 100.0)
    for name, count in infractions.items():
        if name not in INFRACTION_PENALTIES:
            raise ValueError(f"unknown infraction {name!r}; allowed: {sorted(INFRACTION_PENALTIES)}")
        count = np.asarray(count, dtype=np.float64)
        if np.any(count < 0):
            raise ValueError(f"infraction count of {name!r} must be >= 0, got {count}")
        score = score * INFRACTION_PENALTIES[name] ** count
    return score


def route_completion(route_length: float, remaining: float, goal_tolerance: float = 0.0) -> float:
    """Route completion [%]: the share of the route driven, 100 once within ``goal_tolerance`` of its end.

    Args:
        route_length: length of the route from the vehicle's start [m].
        remaining: distance from the vehicle to the route's end [m].
        goal_tolerance: the route counts as completed below this remaining distance [m].

    Returns:
        ``100 * clip((route_length - remaining) / route_length, 0, 1)``, NaN for a route of no length.
    """
    if not np.isfinite(route_length) or route_length <= 0.0:
        return float("nan")
    if remaining < goal_tolerance:
        return 100.0
    return float(100.0 * np.clip((route_length - remaining) / route_length, 0.0, 1.0))


def longest_stop(speeds: np.ndarray, dt: float, speed_threshold: float = 0.1) -> float:
    """Longest run of consecutive samples with ``|speed| < speed_threshold``, in seconds.

    Args:
        speeds: ``(T,)`` speeds [m/s], one per step of ``dt`` [s].
        dt: time step [s].
        speed_threshold: [m/s].
    """
    slow = np.abs(np.asarray(speeds, dtype=np.float64).ravel()) < speed_threshold
    if not slow.any():
        return 0.0
    edges = np.diff(np.concatenate([[0], slow.astype(np.int8), [0]]))
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    return float((ends - starts).max() * dt)


def is_blocked(speeds: np.ndarray, dt: float, speed_threshold: float = 0.1, duration_s: float = 3.0) -> bool:
    """Whether the vehicle stood (``|speed| < speed_threshold``) for more than ``duration_s``.

    This is the simulator's blocking rule (SPEC section 1): the stop time accumulates ``dt`` per
    step below the threshold, and the vehicle is blocked once it exceeds ``duration_s``.

    Args:
        speeds: ``(T,)`` speeds [m/s], one per step of ``dt`` [s].
        dt: time step [s].
        speed_threshold: [m/s] (0.1 by default).
        duration_s: [s] (3 by default).
    """
    return longest_stop(speeds, dt, speed_threshold) > duration_s + 1e-9
