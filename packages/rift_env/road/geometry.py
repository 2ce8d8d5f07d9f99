"""Vectorised lane geometry and paths along lane sequences.

highway-env's lanes evaluate one point at a time; the functions here evaluate arrays of points at once
for its four lane classes, with highway-env's own formulas:

* ``StraightLane``: ``start + s * direction + r * direction_lateral``;
* ``SineLane``: a straight lane whose centre is offset laterally by
  ``amplitude * sin(pulsation * s + phase)``; ``s`` is the coordinate along the straight base line (not
  the arc length) and ``r`` is measured along the base line's normal;
* ``CircularLane``;
* ``PolyLaneFixedWidth`` and ``PolyLane``: the centre line is the polyline through the lane points,
  parametrised by arc length; headings, lateral offsets and local coordinates use the lane's table of
  curve poses 1 m apart (``LinearSpline2D.poses``, see :func:`poly_table`).

Other lane classes fall back to their per-point methods. :class:`LanePath` chains lanes into one curve
parametrised by distance along it, bridging joints where consecutive lanes do not touch.
"""

from __future__ import annotations

import bisect
import math
import weakref
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from highway_env.road.lane import AbstractLane, CircularLane, PolyLaneFixedWidth, SineLane, StraightLane
from scipy.optimize import brentq

from rift_env.sim.geometry import wrap_angle
from rift_env.sim.kernels import (
    SEGMENT_CIRCULAR,
    SEGMENT_STRAIGHT,
    path_equidistant,
    path_poses,
    poly_local_coordinates,
    polyline_chord_walk,
    sine_chord_walk,
)

CONTACT_TOLERANCE = 1e-6  # [m] consecutive lanes closer than this touch (no connector between them)
CONNECTOR_SAMPLES = 64  # arc-length table points of a joint connector


# --- poly lanes ------------------------------------------------------------------------------------
@dataclass(frozen=True)
class PolyTable:
    """Arrays of a poly lane (highway-env ``LinearSpline2D``).

    Attributes:
        poses: ``(P, 5)`` x, y [m], unit direction x, y, arc length s [m] of the curve poses (1 m apart).
        headings: ``(P,)`` heading of each pose [rad].
        knots_s: ``(M,)`` arc length of the lane points [m] (the centre line is the polyline through
            them), None when the spline does not expose them.
        knots_xy: ``(M, 2)`` the lane points [m], or None.
        widths: ``(W,)`` ``PolyLane.width_samples`` [m], empty for a fixed-width lane.
    """

    poses: np.ndarray
    headings: np.ndarray
    knots_s: np.ndarray | None
    knots_xy: np.ndarray | None
    widths: np.ndarray


_POLY_TABLES: weakref.WeakKeyDictionary[AbstractLane, PolyTable] = weakref.WeakKeyDictionary()


def _closure(function: object) -> dict[str, object]:
    code, cells = getattr(function, "__code__", None), getattr(function, "__closure__", None)
    if code is None or cells is None:
        return {}
    return dict(zip(code.co_freevars, (c.cell_contents for c in cells), strict=True))


def poly_table(lane: PolyLaneFixedWidth) -> PolyTable:
    """The arrays of a poly lane (built once per lane object)."""
    table = _POLY_TABLES.get(lane)
    if table is None:
        curve = lane.curve
        poses = np.array([[*p.position, *p.normal, s] for p, s in zip(curve.poses, curve.s_samples, strict=True)],
                         dtype=np.float64)
        headings = np.arctan2(poses[:, 3], poses[:, 2])
        fx, fy = _closure(curve.x_curve), _closure(curve.y_curve)
        knots_s = knots_xy = None
        if {"x", "y"} <= fx.keys() and {"x", "y"} <= fy.keys():
            knots_s = np.asarray(fx["x"], dtype=np.float64)
            knots_xy = np.stack([np.asarray(fx["y"], dtype=np.float64), np.asarray(fy["y"], dtype=np.float64)], axis=1)
        widths = np.asarray(getattr(lane, "width_samples", []), dtype=np.float64)
        table = PolyTable(poses, headings, knots_s, knots_xy, widths)
        _POLY_TABLES[lane] = table
    return table


def _pose_index(table: PolyTable, s: np.ndarray) -> np.ndarray:
    """highway-env's ``LinearSpline2D._get_idx_segment_for_lon``: the last pose at or before ``s``."""
    return np.clip(np.searchsorted(table.poses[:, 4], s, side="right") - 1, 0, len(table.poses) - 1)


# --- vectorised lane functions -------------------------------------------------------------------------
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
    if type(lane) is StraightLane:
        if isinstance(lateral, float):  # the same sums as the array case, without the broadcast
            return lane.start + s[:, None] * lane.direction + lateral * lane.direction_lateral
        lat = np.asarray(lateral, dtype=np.float64)
        return lane.start + s[:, None] * lane.direction + np.broadcast_to(lat, s.shape)[:, None] * lane.direction_lateral
    if isinstance(lane, CircularLane):
        phi = lane.direction * s / lane.radius + lane.start_phase
        rad = lane.radius - np.asarray(lateral, dtype=np.float64) * lane.direction
        return lane.center + np.asarray(rad)[..., None] * np.stack([np.cos(phi), np.sin(phi)], axis=-1)
    lat = np.broadcast_to(np.asarray(lateral, dtype=np.float64), s.shape)
    if type(lane) is SineLane:
        offset = lat + lane.amplitude * np.sin(lane.pulsation * s + lane.phase)
        return lane.start + s[:, None] * lane.direction + offset[:, None] * lane.direction_lateral
    if isinstance(lane, PolyLaneFixedWidth):
        yaw = poly_table(lane).headings[_pose_index(poly_table(lane), s)]
        x = np.asarray(lane.curve.x_curve(s), dtype=np.float64).reshape(s.shape)
        y = np.asarray(lane.curve.y_curve(s), dtype=np.float64).reshape(s.shape)
        return np.stack([x - np.sin(yaw) * lat, y + np.cos(yaw) * lat], axis=-1).reshape(-1, 2)
    return np.array([lane.position(si, ri) for si, ri in zip(s, lat, strict=True)]).reshape(-1, 2)


def lane_headings(lane: AbstractLane, s: np.ndarray) -> np.ndarray:
    """Lane headings at longitudinal coordinates ``s`` ``(N,)`` [rad]."""
    s = np.asarray(s, dtype=np.float64)
    if isinstance(lane, StraightLane) and type(lane) is StraightLane:
        return np.full(s.shape, lane.heading)
    if isinstance(lane, CircularLane):
        return lane.direction * s / lane.radius + lane.start_phase + np.pi / 2 * lane.direction
    if type(lane) is SineLane:
        return lane.heading + np.arctan(lane.amplitude * lane.pulsation * np.cos(lane.pulsation * s + lane.phase))
    if isinstance(lane, PolyLaneFixedWidth):
        table = poly_table(lane)
        return table.headings[_pose_index(table, s)]
    return np.array([lane.heading_at(si) for si in s])


def lane_local_coordinates(lane: AbstractLane, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Vectorised ``lane.local_coordinates`` for points ``(N, 2)``: ``(s (N,), r (N,))`` [m]."""
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    if type(lane) is StraightLane:
        d = xy - lane.start
        return d @ lane.direction, d @ lane.direction_lateral
    if isinstance(lane, CircularLane):
        delta = xy - lane.center
        phi = np.arctan2(delta[:, 1], delta[:, 0])
        phi = lane.start_phase + wrap_angle(phi - lane.start_phase)
        r = np.linalg.norm(delta, axis=1)
        return lane.direction * (phi - lane.start_phase) * lane.radius, lane.direction * (lane.radius - r)
    if type(lane) is SineLane:
        d = xy - lane.start
        s = d @ lane.direction
        return s, d @ lane.direction_lateral - lane.amplitude * np.sin(lane.pulsation * s + lane.phase)
    if isinstance(lane, PolyLaneFixedWidth):
        return poly_local_coordinates(np.ascontiguousarray(xy), poly_table(lane).poses)
    out = np.array([lane.local_coordinates(p) for p in xy]).reshape(-1, 2)
    return out[:, 0], out[:, 1]


def lane_half_widths(lane: AbstractLane, s: np.ndarray) -> np.ndarray:
    """Half widths at longitudinal coordinates ``s`` ``(N,)`` [m] (``PolyLane`` widths vary with ``s``,
    other lanes use their width at ``s = 0``)."""
    s = np.asarray(s, dtype=np.float64)
    if isinstance(lane, PolyLaneFixedWidth):
        widths = poly_table(lane).widths
        if widths.size:
            return widths[np.clip(np.floor(s), 0, widths.size - 1).astype(np.int64)] / 2.0  # width_at
    return np.full(s.shape, lane.width_at(0.0) / 2.0)


# --- equidistant points along one lane --------------------------------------------------------------
def chord_step(lane: AbstractLane, spacing: float, s: float = 0.0) -> float:
    """Longitudinal step from ``s`` to the next centre-line point exactly ``spacing`` away [m].

    Closed form for straight and circular lanes (constant curvature, the same step at every ``s``);
    for sine and poly lanes the step depends on ``s`` and comes from :func:`lane_chord_walk` (``inf``
    when the lane ends less than ``spacing`` after ``s``).
    """
    if type(lane) is StraightLane:
        return spacing
    if isinstance(lane, CircularLane):
        if spacing < 2 * lane.radius:
            return 2.0 * lane.radius * float(np.arcsin(spacing / (2.0 * lane.radius)))
        return spacing
    steps = lane_chord_walk(lane, s, np.inf, spacing, 1)
    return float(steps[0] - s) if steps.size else float("inf")


def _generic_chord_walk(position, s0: float, s_end: float, spacing: float, n: int) -> np.ndarray:
    """:func:`lane_chord_walk` for any curve ``position(s) -> (2,)`` by bracketing and Brent's method."""
    out: list[float] = []
    s = s0
    while len(out) < n:
        q = position(s)

        def gap(x: float, q: np.ndarray = q) -> float:
            return float(np.linalg.norm(position(x) - q)) - spacing

        lo, hi = s, s + 0.5 * spacing
        while gap(hi) < 0.0:
            lo, hi = hi, hi + 0.5 * spacing
            if lo >= s_end or hi - s > 100.0 * spacing:
                return np.asarray(out)
        s_next = brentq(gap, lo, hi, xtol=1e-13, rtol=4 * np.finfo(float).eps, maxiter=200)
        if s_next > s_end:
            break
        out.append(s_next)
        s = s_next
    return np.asarray(out)


def lane_chord_walk(lane: AbstractLane, s0: float, s_end: float, spacing: float, n: int) -> np.ndarray:
    """Up to ``n`` longitudinal coordinates after ``s0``, each centre-line point exactly ``spacing``
    (Euclidean) from the previous one, none beyond ``s_end`` [m]: ``(K,)``.

    Straight and circular lanes step by :func:`chord_step`; sine lanes solve each step by a compiled
    safeguarded Newton iteration (:func:`rift_env.sim.kernels.sine_chord_walk`); poly lanes intersect
    their polyline with a circle (:func:`rift_env.sim.kernels.polyline_chord_walk`); other lanes use
    Brent's method on their ``position``.
    """
    if n <= 0:
        return np.zeros(0)
    if type(lane) is StraightLane or isinstance(lane, CircularLane):
        step = chord_step(lane, spacing)
        room = int(np.floor((s_end - s0) / step + 1e-12)) if np.isfinite(s_end) else n
        return s0 + step * np.arange(1, min(room, n) + 1)
    if type(lane) is SineLane:
        return sine_chord_walk(float(s0), float(s_end), float(spacing), int(n), float(lane.amplitude),
                               float(lane.pulsation), float(lane.phase))
    if isinstance(lane, PolyLaneFixedWidth):
        table = poly_table(lane)
        if table.knots_s is not None and s0 >= 0.0:
            return polyline_chord_walk(table.knots_s, table.knots_xy, float(s0),
                                       float(min(s_end, lane.length)), float(spacing), int(n))
    return _generic_chord_walk(lambda x: lane_positions(lane, np.array([x]))[0], s0, s_end, spacing, n)


_LANE_ENDS: weakref.WeakKeyDictionary[AbstractLane, tuple[np.ndarray, float, np.ndarray, float]] = \
    weakref.WeakKeyDictionary()


def _lane_ends(lane: AbstractLane) -> tuple[np.ndarray, float, np.ndarray, float]:
    """``(start (2,), start heading, end (2,), end heading)`` of a lane's centre line [m], [rad]."""
    ends = _LANE_ENDS.get(lane)
    if ends is None:
        pts = lane_positions(lane, np.array([0.0, lane.length]))
        headings = lane_headings(lane, np.array([0.0, lane.length]))
        ends = (pts[0], float(headings[0]), pts[1], float(headings[1]))
        _LANE_ENDS[lane] = ends
    return ends


# --- joint connectors ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class Connector:
    """A cubic Hermite curve bridging the gap of a lane joint, parametrised by arc length ``u``.

    It leaves ``p0`` along heading ``h0`` and arrives at ``p1`` along ``h1`` (tangent lengths equal
    to the chord), so a path through it is continuous with continuous heading.

    Attributes:
        p0, p1: ``(2,)`` end points [m].
        m0, m1: ``(2,)`` Hermite tangents [m].
        t_table: ``(CONNECTOR_SAMPLES,)`` curve parameter of ...
        u_table: ``(CONNECTOR_SAMPLES,)`` ... its arc length (chords of the samples) [m].
    """

    p0: np.ndarray
    p1: np.ndarray
    m0: np.ndarray
    m1: np.ndarray
    t_table: np.ndarray
    u_table: np.ndarray

    @classmethod
    def between(cls, p0: np.ndarray, h0: float, p1: np.ndarray, h1: float) -> Connector:
        """The connector from ``p0`` along heading ``h0`` [rad] to ``p1`` along ``h1``."""
        chord = float(np.linalg.norm(p1 - p0))
        m0 = chord * np.array([np.cos(h0), np.sin(h0)])
        m1 = chord * np.array([np.cos(h1), np.sin(h1)])
        t = np.linspace(0.0, 1.0, CONNECTOR_SAMPLES)
        pts = cls._curve(p0, p1, m0, m1, t)
        u = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
        return cls(np.asarray(p0, dtype=np.float64), np.asarray(p1, dtype=np.float64), m0, m1, t, u)

    @staticmethod
    def _curve(p0, p1, m0, m1, t):
        t = t[:, None]
        t2, t3 = t * t, t * t * t
        return (2 * t3 - 3 * t2 + 1) * p0 + (t3 - 2 * t2 + t) * m0 + (-2 * t3 + 3 * t2) * p1 + (t3 - t2) * m1

    @property
    def length(self) -> float:
        """Arc length [m]."""
        return float(self.u_table[-1])

    def _t(self, u: np.ndarray) -> np.ndarray:
        return np.interp(u, self.u_table, self.t_table)

    def positions(self, u: np.ndarray) -> np.ndarray:
        """``(N, 2)`` points at arc lengths ``u`` ``(N,)`` [m]."""
        return self._curve(self.p0, self.p1, self.m0, self.m1, self._t(np.asarray(u, dtype=np.float64)))

    def headings(self, u: np.ndarray) -> np.ndarray:
        """``(N,)`` headings [rad] at arc lengths ``u`` ``(N,)`` [m]."""
        t = self._t(np.asarray(u, dtype=np.float64))[:, None]
        t2 = t * t
        d = ((6 * t2 - 6 * t) * self.p0 + (3 * t2 - 4 * t + 1) * self.m0 + (-6 * t2 + 6 * t) * self.p1
             + (3 * t2 - 2 * t) * self.m1)
        return np.arctan2(d[:, 1], d[:, 0])


@dataclass(frozen=True)
class _Segment:
    """A piece of a :class:`LanePath`: lane ``lane`` from ``s_from`` to ``s_to``, or a connector."""

    lane: AbstractLane | None
    connector: Connector | None
    s_from: float
    s_to: float

    @property
    def length(self) -> float:
        return self.s_to - self.s_from

    def positions(self, u: np.ndarray) -> np.ndarray:
        if self.lane is not None:
            return lane_positions(self.lane, u)
        assert self.connector is not None  # a segment is a lane or a connector
        return self.connector.positions(u)

    def headings(self, u: np.ndarray) -> np.ndarray:
        if self.lane is not None:
            return lane_headings(self.lane, u)
        assert self.connector is not None  # a segment is a lane or a connector
        return self.connector.headings(u)


def _segment_exit(seg: _Segment, q: np.ndarray, spacing: float, u_from: float) -> float | None:
    """The first coordinate of segment ``seg`` after ``u_from`` (whose point lies within ``spacing``
    of ``q``) at exactly ``spacing`` from ``q`` (``(2,)`` [m]), or None when the rest of the segment
    stays within.

    Line-circle and circle-circle intersections for straight and circular lanes; Brent's method on a
    bracket found in steps of half the spacing for the others.
    """
    lane, lo, hi = seg.lane, u_from, seg.s_to
    if lane is not None and type(lane) is StraightLane:
        a = lane.start + lo * lane.direction - q
        b = float(a @ lane.direction)
        c = float(a @ a) - spacing * spacing
        t = -b + float(np.sqrt(max(b * b - c, 0.0)))
        return lo + t if lo + t <= hi else None
    if lane is not None and isinstance(lane, CircularLane):
        delta = lane.center - q
        dist = float(np.linalg.norm(delta))
        if dist <= 0.0:
            return None
        kappa = (spacing * spacing - lane.radius ** 2 - dist * dist) / (2.0 * lane.radius * dist)
        if abs(kappa) > 1.0:
            return None
        psi, half = math.atan2(float(delta[1]), float(delta[0])), math.acos(kappa)  # libm's, as the kernel's
        phi0 = lane.direction * lo / lane.radius + lane.start_phase
        turns = [(lane.direction * (psi + sign * half - phi0)) % (2 * np.pi) for sign in (1.0, -1.0)]
        s = lo + min(turns) * lane.radius
        return s if s <= hi else None

    def gap(u: float) -> float:
        return float(np.linalg.norm(seg.positions(np.array([u]))[0] - q)) - spacing

    a, b = lo, min(lo + 0.5 * spacing, hi)
    while gap(b) < 0.0:
        if b >= hi:
            return None
        a, b = b, min(b + 0.5 * spacing, hi)
    return float(brentq(gap, a, b, xtol=1e-13, rtol=4 * np.finfo(float).eps, maxiter=200))


@dataclass(frozen=True)
class _SegmentArrays:
    """A path of straight and circular lanes as the arrays of the compiled path kernels
    (:func:`rift_env.sim.kernels.path_equidistant`, :func:`~rift_env.sim.kernels.path_poses`), one row per
    segment (their docstrings describe the fields)."""

    kind: np.ndarray
    s_from: np.ndarray
    s_to: np.ndarray
    starts: np.ndarray
    origin: np.ndarray
    direction: np.ndarray
    lateral: np.ndarray
    radius: np.ndarray
    turn: np.ndarray
    phase: np.ndarray
    heading: np.ndarray

    @classmethod
    def of(cls, segments: Sequence[_Segment], s_from: np.ndarray, starts: np.ndarray) -> _SegmentArrays | None:
        """The arrays of ``segments`` (None unless each is a straight or circular lane)."""
        lanes = [seg.lane for seg in segments]
        if not all(lane is not None and (type(lane) is StraightLane or isinstance(lane, CircularLane))
                   for lane in lanes):
            return None
        count = len(lanes)
        kind = np.zeros(count, dtype=np.int64)
        origin, direction, lateral = np.zeros((count, 2)), np.zeros((count, 2)), np.zeros((count, 2))
        radius, turn, phase, heading = np.ones(count), np.zeros(count), np.zeros(count), np.zeros(count)
        for k, lane in enumerate(lanes):
            if isinstance(lane, CircularLane):
                kind[k] = SEGMENT_CIRCULAR
                origin[k], radius[k], turn[k], phase[k] = lane.center, lane.radius, lane.direction, lane.start_phase
            else:
                assert isinstance(lane, StraightLane)
                kind[k] = SEGMENT_STRAIGHT
                origin[k], direction[k], lateral[k] = lane.start, lane.direction, lane.direction_lateral
                heading[k] = lane.heading
        return cls(kind, np.asarray(s_from, dtype=np.float64), np.array([seg.s_to for seg in segments], dtype=np.float64),
                   np.asarray(starts, dtype=np.float64), origin, direction, lateral, radius, turn, phase, heading)

    def poses(self, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Points ``(N, 2)`` and headings ``(N,)`` at path distances ``d`` ``(N,)``."""
        return path_poses(self.kind, self.s_from, self.starts, self.origin, self.direction, self.lateral, self.radius,
                          self.turn, self.phase, self.heading, d)

    def equidistant(self, steps: np.ndarray, d0: float, n: int,
                    spacing: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Distances, points and headings of up to ``n`` points ``spacing`` apart from ``d0`` (``steps``:
        each segment's chord step)."""
        return path_equidistant(self.kind, self.s_from, self.s_to, self.starts, self.origin, self.direction,
                                self.lateral, self.radius, self.turn, self.phase, self.heading, steps, float(d0), int(n),
                                float(spacing))


class LanePath:
    """A chain of consecutive lanes seen as one curve, parametrised by distance ``d`` along it.

    ``d = 0`` is the start of the first lane. Where a lane does not end where the next one starts
    (a joint with a gap, e.g. highway-env's roundabout entries), a :class:`Connector` bridges the gap;
    where the next lane starts behind the end of the previous one (overlapping lanes), it is entered at
    the projection of that end. Within a lane, ``d - offsets[k]`` is the lane's own longitudinal
    coordinate (for sine lanes the base-line coordinate, so ``d`` is not exactly arc length there).

    Attributes:
        lanes: the lanes.
        offsets: ``(L+1,)``: on lane ``k``, ``s = d - offsets[k]``; ``offsets[L]`` is the path length [m].
        length: the path length [m].
    """

    def __init__(self, lanes: Sequence[AbstractLane]) -> None:
        if not lanes:
            raise ValueError("a LanePath needs at least one lane")
        self.lanes = list(lanes)
        segments: list[_Segment] = []
        lane_segment: list[int] = []
        for k, lane in enumerate(self.lanes):
            s_from = 0.0
            if k > 0:
                end, end_heading = _lane_ends(self.lanes[k - 1])[2:]
                start = _lane_ends(lane)[0]
                if np.linalg.norm(start - end) > CONTACT_TOLERANCE:
                    if (start - end) @ np.array([np.cos(end_heading), np.sin(end_heading)]) < 0.0:
                        s_from = float(np.clip(lane_local_coordinates(lane, end[None])[0][0], 0.0, lane.length))
                        start = lane_positions(lane, np.array([s_from]))[0]
                    if np.linalg.norm(start - end) > CONTACT_TOLERANCE:
                        start_heading = float(lane_headings(lane, np.array([s_from]))[0])
                        connector = Connector.between(end, end_heading, start, start_heading)
                        segments.append(_Segment(None, connector, 0.0, connector.length))
            lane_segment.append(len(segments))
            segments.append(_Segment(lane, None, s_from, float(lane.length)))
        self._segments = segments
        lengths = np.array([seg.length for seg in segments], dtype=np.float64)
        self._starts = np.concatenate([[0.0], np.cumsum(lengths)])  # [S+1] d at each segment start
        self._starts_list = self._starts.tolist()
        self._lane_segment = np.array(lane_segment)
        self.offsets = np.concatenate([self._starts[self._lane_segment]
                                       - np.array([segments[j].s_from for j in lane_segment]), [self._starts[-1]]])
        self.length = float(self._starts[-1])
        self._from = np.array([seg.s_from for seg in segments])
        self._arrays: _SegmentArrays | None | bool = False  # False: not built yet
        self._steps: dict[float, np.ndarray] = {}  # chord steps of each segment per spacing

    def _split(self, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Segment of each distance and the coordinate on it (lane ``s`` or connector arc length)."""
        j = np.minimum(np.maximum(np.searchsorted(self._starts, d, side="right") - 1, 0), len(self._segments) - 1)
        return j, d - self._starts[j] + self._from[j]

    def _segment_of(self, d: float) -> int:
        """:meth:`_split`'s segment of one distance."""
        return min(max(bisect.bisect_right(self._starts_list, d) - 1, 0), len(self._segments) - 1)

    def _by_segment(self, d: np.ndarray, method: str, out: np.ndarray) -> np.ndarray:
        """``out[n]`` = the ``method`` ("positions" or "headings") of the segment of ``d[n]`` at its
        coordinate there, one call per segment."""
        if d.size == 1:
            k = self._segment_of(float(d[0]))
            out[:] = getattr(self._segments[k], method)(d - self._starts[k] + self._from[k])
            return out
        j, s = self._split(d)
        if j.size and bool(np.all(j[1:] >= j[:-1])):  # sorted: runs of one segment
            edges = np.concatenate([[0], np.flatnonzero(j[1:] != j[:-1]) + 1, [j.size]])
            for a, b in zip(edges[:-1], edges[1:], strict=True):
                out[a:b] = getattr(self._segments[j[a]], method)(s[a:b])
            return out
        for seg_no in np.unique(j):
            sel = j == seg_no
            out[sel] = getattr(self._segments[seg_no], method)(s[sel])
        return out

    def positions(self, d: np.ndarray) -> np.ndarray:
        """``(N, 2)`` points at distances ``d`` ``(N,)``; beyond the ends the end lanes are extended."""
        d = np.asarray(d, dtype=np.float64).reshape(-1)
        arrays = self._segment_arrays()
        if arrays is not None:
            return arrays.poses(d)[0]
        return self._by_segment(d, "positions", np.empty((d.size, 2)))

    def headings(self, d: np.ndarray) -> np.ndarray:
        """``(N,)`` headings [rad] at distances ``d`` ``(N,)``."""
        d = np.asarray(d, dtype=np.float64).reshape(-1)
        arrays = self._segment_arrays()
        if arrays is not None:
            return arrays.poses(d)[1]
        return self._by_segment(d, "headings", np.empty(d.size))

    def poses(self, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`positions` and :meth:`headings` of distances ``d`` ``(N,)`` in one pass over the segments."""
        d = np.asarray(d, dtype=np.float64).reshape(-1)
        arrays = self._segment_arrays()
        if arrays is not None:
            return arrays.poses(d)
        positions, headings = np.empty((d.size, 2)), np.empty(d.size)
        if d.size == 1:
            k = self._segment_of(float(d[0]))
            u = d - self._starts[k] + self._from[k]
            positions[:], headings[:] = self._segments[k].positions(u), self._segments[k].headings(u)
            return positions, headings
        j, s = self._split(d)
        if j.size and bool(np.all(j[1:] >= j[:-1])):  # sorted: runs of one segment
            edges = np.concatenate([[0], np.flatnonzero(j[1:] != j[:-1]) + 1, [j.size]])
            for a, b in zip(edges[:-1], edges[1:], strict=True):
                segment = self._segments[j[a]]
                positions[a:b], headings[a:b] = segment.positions(s[a:b]), segment.headings(s[a:b])
            return positions, headings
        return self._by_segment(d, "positions", positions), self._by_segment(d, "headings", headings)

    def sample_poses(self, d0: float, n: int, spacing: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`sample_equidistant` with the headings: ``(points (K, 2), headings (K,), distances (K,))``.

        On a path of straight and circular lanes one compiled call computes them
        (:func:`rift_env.sim.kernels.path_equidistant`, the same floats as the loop over segments)."""
        arrays = self._segment_arrays()
        if arrays is not None and n > 0:
            steps = self._steps.get(spacing)
            if steps is None:
                steps = self._steps[spacing] = np.array([chord_step(seg.lane, spacing) for seg in self._segments])
            d, points, headings = arrays.equidistant(steps, d0, n, spacing)
            return points, headings, d
        d = self._equidistant(d0, n, spacing)
        points, headings = self.poses(d)
        return points, headings, d

    def _segment_arrays(self) -> _SegmentArrays | None:
        """The path as the arrays of the compiled path kernels (built once), or None unless every segment
        is a straight or circular lane."""
        if self._arrays is False:
            self._arrays = _SegmentArrays.of(self._segments, self._from, self._starts)
        return self._arrays if isinstance(self._arrays, _SegmentArrays) else None

    def sample_equidistant(self, d0: float, n: int, spacing: float) -> tuple[np.ndarray, np.ndarray]:
        """Up to ``n`` points from ``d0`` on, consecutive points exactly ``spacing`` apart (Euclidean).

        Within a lane the steps come from :func:`lane_chord_walk` (closed form or compiled root
        finding); where the next point lies beyond the current lane or connector it is the first point
        of a later one where the path leaves the circle of radius ``spacing`` around the previous point
        (closed form on straight and circular lanes, Brent's method otherwise).

        Returns:
            ``(points (K, 2), distances (K,))`` with ``K <= n`` (fewer where the path ends).
        """
        d = self._equidistant(d0, n, spacing)
        return self.positions(d), d

    def _equidistant(self, d0: float, n: int, spacing: float) -> np.ndarray:
        """The distances of :meth:`sample_equidistant`'s points ``(K,)``."""
        d0 = min(max(float(d0), 0.0), self.length)
        ds = [d0]
        j = self._segment_of(d0)
        while len(ds) < n:
            seg = self._segments[j]
            seg_end = self._starts[j + 1]
            if seg.lane is not None and (type(seg.lane) is StraightLane or isinstance(seg.lane, CircularLane)):
                step = chord_step(seg.lane, spacing)
                room = int(np.floor((seg_end - ds[-1]) / step + 1e-12))
                if room > 0:
                    k = min(room, n - len(ds))
                    ds.extend(ds[-1] + step * np.arange(1, k + 1))
                    continue
            elif seg.lane is not None:
                base = self._starts[j] - seg.s_from
                s_new = lane_chord_walk(seg.lane, ds[-1] - base, seg.s_to, spacing, n - len(ds))
                if s_new.size:
                    ds.extend(base + s_new)
                    continue
            # The next point lies beyond this lane (or on a connector): the first later point where the
            # path leaves the circle of radius ``spacing`` around the previous point.
            prev = self.positions(np.array([ds[-1]]))[0]
            d_next = None
            for k in range(j, len(self._segments)):
                u_from = ds[-1] - self._starts[j] + seg.s_from if k == j else self._segments[k].s_from
                u = _segment_exit(self._segments[k], prev, spacing, u_from)
                if u is not None:
                    d_next = float(self._starts[k] + u - self._segments[k].s_from)
                    j = k
                    break
            if d_next is None:
                break
            ds.append(d_next)
        return np.asarray(ds[:n])

    def project(self, point: np.ndarray, lane_no: int, s_on_lane: float) -> float:
        """Distance along the path of a point known to be at ``s_on_lane`` on lane ``lane_no``."""
        seg = self._segments[self._lane_segment[lane_no]]
        return float(self.offsets[lane_no] + np.clip(s_on_lane, seg.s_from, self.lanes[lane_no].length))
