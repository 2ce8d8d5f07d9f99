"""Vectorised lane geometry and paths along lane sequences.

highway-env's lanes evaluate one point at a time; the functions here evaluate arrays of longitudinal
positions at once for its ``StraightLane`` and ``CircularLane`` (other lane classes fall back to the
per-point methods). :class:`LanePath` chains lanes into one curve parametrised by distance along it.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from highway_env.road.lane import AbstractLane, CircularLane, StraightLane
from scipy.optimize import brentq


def lane_positions(lane: AbstractLane, s: np.ndarray, lateral: float | np.ndarray = 0.0) -> np.ndarray:
    """World positions of lane coordinates.

    Args:
        lane: a highway-env lane.
        s: longitudinal coordinates, shape ``(N,)`` [m].
        lateral: lateral offsets, scalar or ``(N,)`` [m].

    Returns:
        ``(N, 2)`` positions [m].
    """
    s = np.asarray(s, dtype=np.float64)
    if isinstance(lane, StraightLane) and type(lane) is StraightLane:
        lat = np.asarray(lateral, dtype=np.float64)
        return lane.start + s[:, None] * lane.direction + np.broadcast_to(lat, s.shape)[:, None] * lane.direction_lateral
    if isinstance(lane, CircularLane):
        phi = lane.direction * s / lane.radius + lane.start_phase
        rad = lane.radius - np.asarray(lateral, dtype=np.float64) * lane.direction
        return lane.center + np.asarray(rad)[..., None] * np.stack([np.cos(phi), np.sin(phi)], axis=-1)
    lat = np.broadcast_to(np.asarray(lateral, dtype=np.float64), s.shape)
    return np.array([lane.position(si, ri) for si, ri in zip(s, lat, strict=True)]).reshape(-1, 2)


def lane_headings(lane: AbstractLane, s: np.ndarray) -> np.ndarray:
    """Lane headings at longitudinal coordinates ``s`` ``(N,)`` [rad]."""
    s = np.asarray(s, dtype=np.float64)
    if isinstance(lane, StraightLane) and type(lane) is StraightLane:
        return np.full(s.shape, lane.heading)
    if isinstance(lane, CircularLane):
        return lane.direction * s / lane.radius + lane.start_phase + np.pi / 2 * lane.direction
    return np.array([lane.heading_at(si) for si in s])


def chord_step(lane: AbstractLane, spacing: float) -> float:
    """Arc length between two points of ``lane`` whose Euclidean distance is ``spacing`` [m].

    Exact for straight and circular lanes (constant curvature); for other lanes the arc length.
    """
    if isinstance(lane, CircularLane) and spacing < 2 * lane.radius:
        return 2.0 * lane.radius * float(np.arcsin(spacing / (2.0 * lane.radius)))
    return spacing


class LanePath:
    """A chain of consecutive lanes seen as one curve, parametrised by distance ``d`` along it.

    ``d = 0`` is the start of the first lane. Lanes must be geometrically continuous.
    """

    def __init__(self, lanes: Sequence[AbstractLane]) -> None:
        if not lanes:
            raise ValueError("a LanePath needs at least one lane")
        self.lanes = list(lanes)
        lengths = np.array([lane.length for lane in self.lanes], dtype=np.float64)
        self.offsets = np.concatenate([[0.0], np.cumsum(lengths)])  # [L+1]
        self.length = float(self.offsets[-1])

    def _split(self, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        j = np.clip(np.searchsorted(self.offsets, d, side="right") - 1, 0, len(self.lanes) - 1)
        return j, d - self.offsets[j]

    def positions(self, d: np.ndarray) -> np.ndarray:
        """``(N, 2)`` points at distances ``d`` ``(N,)``; beyond the ends the end lanes are extended."""
        d = np.asarray(d, dtype=np.float64).reshape(-1)
        j, s = self._split(d)
        out = np.empty((d.size, 2))
        for lane_no in np.unique(j):
            sel = j == lane_no
            out[sel] = lane_positions(self.lanes[lane_no], s[sel])
        return out

    def headings(self, d: np.ndarray) -> np.ndarray:
        d = np.asarray(d, dtype=np.float64).reshape(-1)
        j, s = self._split(d)
        out = np.empty(d.size)
        for lane_no in np.unique(j):
            sel = j == lane_no
            out[sel] = lane_headings(self.lanes[lane_no], s[sel])
        return out

    def sample_equidistant(self, d0: float, n: int, spacing: float) -> tuple[np.ndarray, np.ndarray]:
        """Up to ``n`` points from ``d0`` on, consecutive points exactly ``spacing`` apart (Euclidean).

        Within a straight or circular lane the step is the exact chord step; across a lane joint the
        next point is found by root finding on the distance to the previous point.

        Returns:
            ``(points (K, 2), distances (K,))`` with ``K <= n`` (fewer where the path ends).
        """
        d0 = float(np.clip(d0, 0.0, self.length))
        ds = [d0]
        j = int(self._split(np.array([d0]))[0][0])
        while len(ds) < n:
            lane_end = self.offsets[j + 1]
            step = chord_step(self.lanes[j], spacing)
            room = int(np.floor((lane_end - ds[-1]) / step + 1e-12))
            if room > 0:
                k = min(room, n - len(ds))
                ds.extend(ds[-1] + step * np.arange(1, k + 1))
                continue
            # Next point lies beyond this lane's end: solve |P(d) - P(d_prev)| = spacing.
            prev_d = ds[-1]
            prev = self.positions(np.array([prev_d]))[0]

            def gap(d: float, prev: np.ndarray = prev) -> float:
                return float(np.linalg.norm(self.positions(np.array([d]))[0] - prev)) - spacing

            hi = min(prev_d + 1.6 * spacing, self.length)
            if hi <= prev_d or gap(hi) < 0.0:
                break
            d_next = brentq(gap, prev_d, hi, xtol=1e-13, rtol=1e-15, maxiter=200)
            ds.append(d_next)
            j = int(self._split(np.array([d_next]))[0][0])
        d = np.asarray(ds[:n])
        return self.positions(d), d

    def project(self, point: np.ndarray, lane_no: int, s_on_lane: float) -> float:
        """Distance along the path of a point known to be at ``s_on_lane`` on lane ``lane_no``."""
        return float(self.offsets[lane_no] + np.clip(s_on_lane, 0.0, self.lanes[lane_no].length))
