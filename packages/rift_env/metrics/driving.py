"""Comfort, driving score and blocking (SPEC section 13, Bench2Drive and CARLA leaderboard conventions).

The AV's driving score follows the CARLA leaderboard (1.0, whose penalties Bench2Drive uses):
``DS = RC * prod_k p_k ** n_k``, the route completion [%] times the product over the infraction types
``k`` of the type's penalty ``p_k`` to the power of its count ``n_k`` in the episode. The AV's
infraction types (:data:`AV_INFRACTIONS`) and the leaderboard infraction whose penalty each takes
(:data:`AV_INFRACTION_PENALTIES`):

| AV infraction | counted | leaderboard infraction | penalty |
|---|---|---|---|
| ``collision_vehicle`` | every collision of the AV with another vehicle | collision with a vehicle | 0.60 |
| ``offroad`` | every time the AV's centre leaves the drivable area | collision with the static layout | 0.65 |
| ``right_of_way`` | every junction or merge lane entered without right of way | running a red light | 0.70 |
| ``blocked`` | the AV stood below 0.1 m/s for more than 3 s (the episode ends) | agent blocked | 1 (ends the route) |
| ``route_timeout`` | the time limit came before the AV's goal | route timeout | 1 (ends the route) |

As on the leaderboard, being blocked and running out of time carry no multiplicative penalty: they
end the route, and the route not driven is what they cost (through the route completion). The road
has no static obstacles, pedestrians, traffic lights or stop signs: leaving the road is scored as
hitting its boundary, and failing to yield as running a red light.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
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
"""Multiplicative Driving Score penalty per infraction (CARLA leaderboard 1.0, Bench2Drive). The simulator has
neither pedestrians, static obstacles, traffic lights nor stop signs; the AV's infractions map onto these
through :data:`AV_INFRACTION_PENALTIES`."""

AV_INFRACTIONS = ("collision_vehicle", "offroad", "right_of_way", "blocked", "route_timeout")
"""The AV's infraction types, in table order (see the module docstring)."""
AV_INFRACTION_SOURCES: Mapping[str, str | None] = MappingProxyType({
    "collision_vehicle": "collision_vehicle",
    "offroad": "collision_static",
    "right_of_way": "red_light",
    "blocked": None,
    "route_timeout": None,
})
"""The leaderboard infraction whose penalty each AV infraction takes (None: it ends the route, no penalty)."""
AV_INFRACTION_PENALTIES: Mapping[str, float] = MappingProxyType({
    name: 1.0 if source is None else INFRACTION_PENALTIES[source] for name, source in AV_INFRACTION_SOURCES.items()})
"""Penalty per AV infraction: 0.6, 0.65, 0.7, 1, 1."""


@dataclass(frozen=True)
class AVInfractions:
    """How often the AV committed each infraction in one episode (see the module docstring)."""

    collision_vehicle: int = 0
    """collisions with other vehicles"""
    offroad: int = 0
    """times its centre left the drivable area"""
    right_of_way: int = 0
    """junction or merge lanes entered without right of way"""
    blocked: int = 0
    """1 when it stood below the blocking speed for longer than the blocking time (the episode ended)"""
    route_timeout: int = 0
    """1 when the time limit came before its goal"""

    def __post_init__(self) -> None:
        for name in AV_INFRACTIONS:
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
                raise ValueError(f"AVInfractions.{name} must be an int >= 0, got {value!r}")
            object.__setattr__(self, name, int(value))

    @classmethod
    def from_events(cls, events: Sequence[str]) -> AVInfractions:
        """The counts of a list of infraction events, e.g. ``["collision_vehicle", "offroad"]``.

        Raises:
            ValueError: for an unknown infraction name.
        """
        unknown = sorted(set(events) - set(AV_INFRACTIONS))
        if unknown:
            raise ValueError(f"unknown AV infraction(s) {unknown}; allowed: {list(AV_INFRACTIONS)}")
        return cls(**{name: sum(1 for e in events if e == name) for name in AV_INFRACTIONS})

    def counts(self) -> dict[str, int]:
        """Infraction -> count, in :data:`AV_INFRACTIONS` order."""
        return {name: getattr(self, name) for name in AV_INFRACTIONS}

    @property
    def total(self) -> int:
        """Infractions of all kinds."""
        return sum(self.counts().values())


def infraction_penalty(infractions: AVInfractions) -> float:
    """The leaderboard's infraction penalty: ``prod_k p_k ** n_k`` over :data:`AV_INFRACTION_PENALTIES`
    (1.0 without infractions)."""
    return float(np.prod([AV_INFRACTION_PENALTIES[k] ** n for k, n in infractions.counts().items()]))


def leaderboard_driving_score(route_completion: float, infractions: AVInfractions) -> float:
    """The AV's driving score [%]: ``clip(route_completion, 0, 100) * infraction_penalty(infractions)``
    (the CARLA leaderboard's, see the module docstring); NaN for a NaN completion."""
    if not np.isfinite(route_completion):
        return float("nan")
    return float(np.clip(route_completion, 0.0, 100.0) * infraction_penalty(infractions))


def uncomfortable(a_long: np.ndarray | float, a_lat: np.ndarray | float, jerk: np.ndarray | float,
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


def blocked_by(speeds: np.ndarray, obstructed: np.ndarray, dt: float, speed_threshold: float = 0.1,
               duration_s: float = 3.0) -> bool:
    """Whether the vehicle was blocked (:func:`is_blocked`) by an obstruction: some run of consecutive
    samples with ``|speed| < speed_threshold`` lasting more than ``duration_s`` holds a sample where
    ``obstructed`` is True.

    Args:
        speeds: ``(T,)`` speeds [m/s], one per step of ``dt`` [s].
        obstructed: ``(T,)`` bool, e.g. a CBV in front of the AV and close at that step.
        dt: time step [s].
        speed_threshold: [m/s] (0.1 by default).
        duration_s: [s] (3 by default).

    Raises:
        ValueError: for arrays of different lengths.
    """
    speeds = np.asarray(speeds, dtype=np.float64).ravel()
    obstructed = np.asarray(obstructed, dtype=bool).ravel()
    if speeds.shape != obstructed.shape:
        raise ValueError(f"speeds and obstructed must have the same length, got {speeds.size} and {obstructed.size}")
    slow = np.abs(speeds) < speed_threshold
    edges = np.diff(np.concatenate([[0], slow.astype(np.int8), [0]]))
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    return any((end - start) * dt > duration_s + 1e-9 and bool(obstructed[start:end].any())
               for start, end in zip(starts, ends, strict=True))
