"""Junctions with any subset of four arms, placed anywhere, with two lanes per direction on every arm
(roundabouts: :func:`rift_env.scenario.roundabout.add_roundabout`).

Arm ``k`` of a junction (``k = 0..3``, counter-clockwise from the arm on the +y side) is the arm
frame rotated by ``90 k`` degrees: in it, incoming lanes run towards the centre at ``x = 0.5 w, 1.5 w``
(lane 0 inner) and end at ``y = half``, outgoing lanes leave at ``x = -0.5 w, -1.5 w``. Movements, as
on the Intersection: straight from both lanes to the opposite arm, left from the inner lane, right
from the outer lane (the Intersection and the Town's junctions are built with it). Node names are
``f"{prefix}in{k}"`` (where incoming lanes end) and ``f"{prefix}out{k}"`` (where outgoing lanes start)
unless ``node_names`` says otherwise.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from highway_env.road.lane import CircularLane, LineType, StraightLane
from highway_env.road.road import RoadNetwork


@dataclass(frozen=True)
class JunctionGeometry:
    """Sizes of a junction: lane width and turn radii."""

    lane_width: float = 4.0
    """[m]"""
    right_turn_radius: float = 10.0
    """Radius of the right turns from the outer lane [m]."""
    left_turn_speed_limit: float = 9.0
    """[m/s]"""
    right_turn_speed_limit: float = 7.0
    """[m/s]"""

    @property
    def half(self) -> float:
        """Distance from the centre to where the arms' lanes end [m]."""
        return self.right_turn_radius + 1.5 * self.lane_width


def rotation(angle: float) -> np.ndarray:
    """``(2, 2)`` matrix of a rotation by ``angle`` [rad] (counter-clockwise)."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s], [s, c]])


def arm_end(centre: np.ndarray, k: int, geometry: JunctionGeometry, incoming: bool, lane: int,
            distance: float | None = None) -> np.ndarray:
    """World position of lane ``lane`` of arm ``k``'s incoming (or outgoing) side, ``distance`` from the
    centre along the arm (default: the junction's edge)."""
    w = geometry.lane_width
    x = (0.5 + lane) * w * (1.0 if incoming else -1.0)
    y = geometry.half if distance is None else distance
    return np.asarray(centre, dtype=np.float64) + rotation(np.radians(90.0 * k)) @ np.array([x, y])


def add_junction(net: RoadNetwork, prefix: str, centre, arms: tuple[int, ...], geometry: JunctionGeometry,
                 priorities: dict[int, int], speed_limit: float, *, sources: tuple[int, ...] | None = None,
                 node_names: tuple[str, str] = ("in", "out")) -> None:
    """Add the movements of a junction with ``arms`` (a subset of 0..3) to ``net``.

    Args:
        net: the road network the lanes are added to.
        prefix: start of the junction's node names (``f"{prefix}in{k}"``, see the module docstring).
        centre: ``(2,)`` world position of the junction's centre [m].
        arms: the junction's arms (see the module docstring); movements lead only to these.
        geometry: lane width and turn radii.
        priorities: lane priority of each arm's movements (left turns one less), as highway-env's.
        speed_limit: of the straight movements [m/s].
        sources: the arms whose movements to add (default: all ``arms``).
        node_names: the names of the incoming and outgoing nodes after ``prefix`` (then the arm).
    """
    incoming, outgoing = node_names
    n = LineType.NONE
    w, r_right, half = geometry.lane_width, geometry.right_turn_radius, geometry.half
    r_left = half + 0.5 * w
    centre = np.asarray(centre, dtype=np.float64)
    for k in arms if sources is None else sources:
        angle = np.radians(90 * k)
        rot = rotation(angle)
        priority = priorities[k]
        opp, nxt, prv = (k + 2) % 4, (k + 1) % 4, (k - 1) % 4
        if opp in arms:
            for offset in (0.5 * w, 1.5 * w):
                net.add_lane(f"{prefix}{incoming}{k}", f"{prefix}{outgoing}{opp}", StraightLane(
                    centre + rot @ np.array([offset, half]), centre + rot @ np.array([offset, -half]), width=w,
                    line_types=[n, n], priority=priority, speed_limit=speed_limit))
        if nxt in arms:
            net.add_lane(f"{prefix}{incoming}{k}", f"{prefix}{outgoing}{nxt}", CircularLane(
                centre + rot @ np.array([0.5 * w - r_left, half]), r_left, angle, angle - np.pi / 2, clockwise=False,
                width=w, line_types=[n, n], priority=priority - 1, speed_limit=geometry.left_turn_speed_limit))
        if prv in arms:
            net.add_lane(f"{prefix}{incoming}{k}", f"{prefix}{outgoing}{prv}", CircularLane(
                centre + rot @ np.array([half, half]), r_right, angle + np.pi, angle + 1.5 * np.pi, width=w,
                line_types=[n, n], priority=priority, speed_limit=geometry.right_turn_speed_limit))

