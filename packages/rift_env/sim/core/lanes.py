"""Lanes of a road network compiled once into arrays, and compiled lane functions.

Every lane of a :class:`~rift_env.road.lane_graph.LaneGraph` gets a global id ``0 .. L-1`` (the order of
``graph.lane_indices``, so the lanes of one road have consecutive ids). Per lane:

* ``params`` ``(L, LANE_PARAMS)``: the lane class (``KIND_*``) and its parameters, from which
  :func:`lane_position`, :func:`lane_heading`, :func:`lane_local` and :func:`lane_width` evaluate
  highway-env's own formulas (``StraightLane``, ``CircularLane``, ``SineLane``; for
  ``PolyLaneFixedWidth`` and ``PolyLane`` the polyline through the lane points, its 1 m curve poses
  ``poses`` and its width samples ``widths``, as ``LinearSpline2D`` does);
* a polyline of the centre line with an arc-length table (``line_ptr``, ``line_xy``, ``line_arc``,
  ``line_s``): exact for straight and poly lanes, a chord every ``POLYLINE_STEP`` of the lane
  coordinate on circular and sine lanes (their deviation from the curve is the sagitta, under
  ``POLYLINE_STEP**2 / (8 * radius)``); :func:`arc_to_s` maps arc length to the lane coordinate
  (on sine lanes ``s`` is the base-line coordinate, not the arc length);
* the topology: successors and predecessors (CSR), the road of each lane and its lanes, so that a
  lane's side lanes are ``road_first + index +- 1``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np
from highway_env.road.lane import AbstractLane, CircularLane, PolyLaneFixedWidth, SineLane, StraightLane

from rift_env.road.geometry import poly_table
from rift_env.road.lane_graph import LaneGraph
from rift_env.sim.geometry import wrap_to_pi
from rift_env.sim.kernels import poly_frenet

KIND_STRAIGHT, KIND_CIRCULAR, KIND_SINE, KIND_POLY = 0, 1, 2, 3
# columns of ``params``
P_KIND, P_LENGTH, P_WIDTH, P_SPEED_LIMIT, P_PRIORITY, P_FORBIDDEN = 0, 1, 2, 3, 4, 5
# straight and sine: start x, y; direction x, y; heading; (sine) amplitude, pulsation, phase
P_X0, P_Y0, P_DX, P_DY, P_HEADING, P_AMPLITUDE, P_PULSATION, P_PHASE = 6, 7, 8, 9, 10, 11, 12, 13
# circular: centre x, y; radius; start phase; direction (+1 clockwise in highway-env's sense, -1)
P_CX, P_CY, P_RADIUS, P_START_PHASE, P_DIRECTION = 6, 7, 8, 9, 10
# poly: first pose, pose count, first knot, knot count, first width sample, width sample count (0: fixed)
P_POSE0, P_POSES, P_KNOT0, P_KNOTS, P_WIDTH0, P_WIDTHS = 6, 7, 8, 9, 10, 11
LANE_PARAMS = 14
POLYLINE_STEP = 0.5  # [m] lane-coordinate step of the polylines of circular and sine lanes


@dataclass(frozen=True)
class CompiledLanes:
    """The lanes of one network as arrays (see the module docstring).

    Attributes:
        indices: the highway-env lane index of each id, ``(L,)`` tuples.
        ids: lane index -> id.
        params: ``(L, LANE_PARAMS)`` float64, columns ``P_*`` (lengths [m], speed limits [m/s],
            angles [rad]).
        poses: ``(P, 5)`` poly lanes' curve poses: x, y [m], unit direction x, y, s [m].
        knots: ``(K, 3)`` poly lanes' points: s [m] along the polyline, x, y [m].
        widths: ``(W,)`` ``PolyLane`` width samples [m] (1 m apart).
        road: ``(L,)`` int64 road id (lanes with the same ``from`` and ``to`` nodes).
        road_index: ``(L,)`` int64 lane number within its road (highway-env's ``lane_index[2]``).
        road_first: ``(L,)`` int64 id of lane 0 of its road; road_count: ``(L,)`` lanes of its road.
        succ_ptr, succ: successors of lane ``l`` are ``succ[succ_ptr[l]:succ_ptr[l + 1]]`` (the graph's order).
        pred_ptr, pred: predecessors, likewise.
        line_ptr: ``(L+1,)`` the polyline of lane ``l`` is rows ``line_ptr[l]:line_ptr[l + 1]`` of
        line_xy: ``(Q, 2)`` points [m], line_arc: ``(Q,)`` arc length from the lane start [m] and
        line_s: ``(Q,)`` the lane coordinate of each point [m].
    """

    indices: tuple
    ids: dict
    params: np.ndarray
    poses: np.ndarray
    knots: np.ndarray
    widths: np.ndarray
    road: np.ndarray
    road_index: np.ndarray
    road_first: np.ndarray
    road_count: np.ndarray
    succ_ptr: np.ndarray
    succ: np.ndarray
    pred_ptr: np.ndarray
    pred: np.ndarray
    line_ptr: np.ndarray
    line_xy: np.ndarray
    line_arc: np.ndarray
    line_s: np.ndarray

    @property
    def count(self) -> int:
        """Number of lanes ``L``."""
        return len(self.indices)

    @property
    def lengths(self) -> np.ndarray:
        """``(L,)`` lane lengths [m]."""
        return self.params[:, P_LENGTH]

    def successors(self, lane: int) -> np.ndarray:
        """Ids of the lanes that continue lane ``lane`` (the graph's order)."""
        return self.succ[self.succ_ptr[lane]:self.succ_ptr[lane + 1]]

    def polyline(self, lane: int) -> tuple[np.ndarray, np.ndarray]:
        """``(points (Q, 2), arc lengths (Q,))`` of a lane's centre line [m]."""
        a, b = self.line_ptr[lane], self.line_ptr[lane + 1]
        return self.line_xy[a:b], self.line_arc[a:b]


def _lane_row(lane: AbstractLane, poses: list, knots: list, widths: list) -> np.ndarray:
    row = np.zeros(LANE_PARAMS)
    row[P_LENGTH] = float(lane.length)
    row[P_SPEED_LIMIT] = float(lane.speed_limit) if lane.speed_limit is not None else np.inf
    row[P_PRIORITY] = float(getattr(lane, "priority", 0))
    row[P_FORBIDDEN] = float(bool(getattr(lane, "forbidden", False)))
    if type(lane) in (StraightLane, SineLane):
        row[P_KIND] = KIND_STRAIGHT if type(lane) is StraightLane else KIND_SINE
        row[P_WIDTH] = float(lane.width)
        row[P_X0], row[P_Y0] = lane.start
        row[P_DX], row[P_DY] = lane.direction
        row[P_HEADING] = float(lane.heading)
        if type(lane) is SineLane:
            row[P_AMPLITUDE], row[P_PULSATION], row[P_PHASE] = lane.amplitude, lane.pulsation, lane.phase
    elif type(lane) is CircularLane:
        row[P_KIND] = KIND_CIRCULAR
        row[P_WIDTH] = float(lane.width)
        row[P_CX], row[P_CY] = lane.center
        row[P_RADIUS], row[P_START_PHASE], row[P_DIRECTION] = lane.radius, lane.start_phase, lane.direction
    elif isinstance(lane, PolyLaneFixedWidth):
        table = poly_table(lane)
        if table.knots_s is None:
            raise ValueError("a poly lane whose spline does not expose its points cannot be compiled")
        assert table.knots_xy is not None  # set together with knots_s
        row[P_KIND] = KIND_POLY
        row[P_WIDTH] = float(getattr(lane, "width", 0.0) or 0.0)
        row[P_POSE0], row[P_POSES] = sum(len(p) for p in poses), len(table.poses)
        row[P_KNOT0], row[P_KNOTS] = sum(len(k) for k in knots), len(table.knots_s)
        row[P_WIDTH0], row[P_WIDTHS] = sum(len(w) for w in widths), table.widths.size
        poses.append(table.poses)
        knots.append(np.column_stack([table.knots_s, table.knots_xy]))
        widths.append(table.widths)
    else:
        raise ValueError(f"lane class {type(lane).__name__} is not supported by the traffic core")
    return row


def _csr(lists: list[list[int]]) -> tuple[np.ndarray, np.ndarray]:
    ptr = np.zeros(len(lists) + 1, dtype=np.int64)
    ptr[1:] = np.cumsum([len(x) for x in lists])
    flat = np.array([v for x in lists for v in x], dtype=np.int64)
    return ptr, flat


def compile_lanes(graph: LaneGraph) -> CompiledLanes:
    """Compile the lanes and topology of ``graph`` (once per network)."""
    indices = tuple(graph.lane_indices)
    ids = {idx: k for k, idx in enumerate(indices)}
    poses: list = []
    knots: list = []
    widths: list = []
    params = np.array([_lane_row(graph.lanes[idx], poses, knots, widths) for idx in indices])
    roads: dict = {}
    road = np.array([roads.setdefault(idx[:2], len(roads)) for idx in indices], dtype=np.int64)
    road_index = np.array([idx[2] for idx in indices], dtype=np.int64)
    road_first = np.array([ids[(idx[0], idx[1], 0)] for idx in indices], dtype=np.int64)
    road_count = np.array([len(graph.network.graph[idx[0]][idx[1]]) for idx in indices], dtype=np.int64)
    succ_ptr, succ = _csr([[ids[s] for s in graph.successors(idx)] for idx in indices])
    pred_ptr, pred = _csr([[ids[p] for p in graph.predecessors(idx)] for idx in indices])
    out_poses = np.concatenate(poses) if poses else np.zeros((0, 5))
    out_knots = np.concatenate(knots) if knots else np.zeros((0, 3))
    out_widths = np.concatenate(widths) if widths else np.zeros(0)
    # polylines with arc-length tables
    line_s_parts = []
    for k in range(len(indices)):
        kind, length = int(params[k, P_KIND]), params[k, P_LENGTH]
        if kind == KIND_STRAIGHT:
            s = np.array([0.0, length])
        elif kind == KIND_POLY:
            a, n = int(params[k, P_KNOT0]), int(params[k, P_KNOTS])
            s = out_knots[a:a + n, 0].copy()
        else:
            s = np.linspace(0.0, length, max(2, int(np.ceil(length / POLYLINE_STEP)) + 1))
        line_s_parts.append(s)
    line_ptr = np.zeros(len(indices) + 1, dtype=np.int64)
    line_ptr[1:] = np.cumsum([s.size for s in line_s_parts])
    line_s = np.concatenate(line_s_parts)
    lane_of = np.repeat(np.arange(len(indices)), [s.size for s in line_s_parts])
    line_xy = lane_positions(params, out_poses, out_knots, lane_of, line_s, np.zeros_like(line_s))
    line_arc = np.zeros_like(line_s)
    for k in range(len(indices)):
        a, b = line_ptr[k], line_ptr[k + 1]
        line_arc[a + 1:b] = np.cumsum(np.hypot(*np.diff(line_xy[a:b], axis=0).T))
    return CompiledLanes(indices, ids, params, out_poses, out_knots, out_widths, road, road_index, road_first,
                         road_count, succ_ptr, succ, pred_ptr, pred, line_ptr, line_xy, line_arc, line_s)


# --- compiled lane functions -----------------------------------------------------------------------------
@numba.njit(cache=True)
def _interp_extrapolate(s, knots, first, count, column):
    """highway-env's ``numpy_interp1d`` (``np.interp``, extrapolated linearly beyond the ends) of knot
    column ``column`` at ``s``."""
    last = first + count - 1
    if s < knots[first, 0]:
        slope = (knots[first + 1, column] - knots[first, column]) / (knots[first + 1, 0] - knots[first, 0])
        return knots[first, column] + slope * (s - knots[first, 0])
    if s > knots[last, 0]:
        slope = (knots[last, column] - knots[last - 1, column]) / (knots[last, 0] - knots[last - 1, 0])
        return knots[last, column] + slope * (s - knots[last, 0])
    if s == knots[last, 0]:
        return knots[last, column]
    lo, hi = first, last
    while hi - lo > 1:  # the last knot at or before s
        mid = (lo + hi) // 2
        if knots[mid, 0] <= s:
            lo = mid
        else:
            hi = mid
    slope = (knots[lo + 1, column] - knots[lo, column]) / (knots[lo + 1, 0] - knots[lo, 0])
    return slope * (s - knots[lo, 0]) + knots[lo, column]


@numba.njit(cache=True, inline="always")
def _pose_at(s, poses, first, count):
    """highway-env's ``LinearSpline2D._get_idx_segment_for_lon``: the last pose at or before ``s``."""
    k = int(math.floor(s)) if s >= 0.0 else 0  # poses are 1 m apart from s = 0
    if k > count - 1:
        k = count - 1
    while k > 0 and poses[first + k, 4] > s:
        k -= 1
    while k < count - 1 and poses[first + k + 1, 4] <= s:
        k += 1
    return first + k


@numba.njit(cache=True)
def lane_heading(p, poses, s):
    """highway-env's ``lane.heading_at(s)`` [rad] of the lane with parameter row ``p``."""
    kind = int(p[P_KIND])
    if kind == KIND_STRAIGHT:
        return p[P_HEADING]
    if kind == KIND_CIRCULAR:
        phi = p[P_DIRECTION] * s / p[P_RADIUS] + p[P_START_PHASE]
        return phi + math.pi / 2 * p[P_DIRECTION]
    if kind == KIND_SINE:
        return p[P_HEADING] + math.atan(p[P_AMPLITUDE] * p[P_PULSATION] * math.cos(p[P_PULSATION] * s + p[P_PHASE]))
    q = _pose_at(s, poses, int(p[P_POSE0]), int(p[P_POSES]))
    return math.atan2(poses[q, 3], poses[q, 2])


@numba.njit(cache=True)
def lane_position(p, poses, knots, s, r):
    """highway-env's ``lane.position(s, r)``: ``(x, y)`` [m]."""
    kind = int(p[P_KIND])
    if kind == KIND_CIRCULAR:
        phi = p[P_DIRECTION] * s / p[P_RADIUS] + p[P_START_PHASE]
        rad = p[P_RADIUS] - r * p[P_DIRECTION]
        return p[P_CX] + rad * math.cos(phi), p[P_CY] + rad * math.sin(phi)
    if kind == KIND_POLY:
        first, count = int(p[P_KNOT0]), int(p[P_KNOTS])
        x = _interp_extrapolate(s, knots, first, count, 1)
        y = _interp_extrapolate(s, knots, first, count, 2)
        yaw = lane_heading(p, poses, s)
        return x - math.sin(yaw) * r, y + math.cos(yaw) * r
    if kind == KIND_SINE:
        r = r + p[P_AMPLITUDE] * math.sin(p[P_PULSATION] * s + p[P_PHASE])
    # direction_lateral = (-dy, dx)
    return p[P_X0] + s * p[P_DX] + r * -p[P_DY], p[P_Y0] + s * p[P_DY] + r * p[P_DX]


@numba.njit(cache=True)
def lane_local(p, poses, x, y):
    """highway-env's ``lane.local_coordinates((x, y))``: ``(s, r)`` [m]."""
    kind = int(p[P_KIND])
    if kind == KIND_CIRCULAR:
        dx, dy = x - p[P_CX], y - p[P_CY]
        phi = math.atan2(dy, dx)
        phi = p[P_START_PHASE] + wrap_to_pi(phi - p[P_START_PHASE])
        dist = math.sqrt(dx * dx + dy * dy)
        return p[P_DIRECTION] * (phi - p[P_START_PHASE]) * p[P_RADIUS], p[P_DIRECTION] * (p[P_RADIUS] - dist)
    if kind == KIND_POLY:
        return poly_frenet(x, y, poses, int(p[P_POSE0]), int(p[P_POSES]))
    dx, dy = x - p[P_X0], y - p[P_Y0]
    s = dx * p[P_DX] + dy * p[P_DY]
    r = dx * -p[P_DY] + dy * p[P_DX]
    if kind == KIND_SINE:
        r = r - p[P_AMPLITUDE] * math.sin(p[P_PULSATION] * s + p[P_PHASE])
    return s, r


@numba.njit(cache=True)
def lane_width(p, widths, s):
    """highway-env's ``lane.width_at(s)`` [m]."""
    if int(p[P_KIND]) == KIND_POLY and int(p[P_WIDTHS]) > 0:
        first, count = int(p[P_WIDTH0]), int(p[P_WIDTHS])
        if s < 0.0:
            return widths[first]
        if s > count - 1:
            return widths[first + count - 1]
        return widths[first + int(s)]
    return p[P_WIDTH]


@numba.njit(cache=True)
def distance_with_heading(p, poses, x, y, heading):
    """highway-env's ``lane.distance_with_heading(position, heading)`` (heading weight 1) [m + rad]."""
    s, r = lane_local(p, poses, x, y)
    angle = abs(wrap_to_pi(heading - lane_heading(p, poses, s)))
    return abs(r) + max(s - p[P_LENGTH], 0.0) + max(0.0 - s, 0.0) + angle


@numba.njit(cache=True)
def lane_positions(params, poses, knots, lane, s, r):
    """:func:`lane_position` of lanes ``lane`` ``(N,)`` at ``(s, r)`` ``(N,)``: ``(N, 2)`` [m]."""
    out = np.empty((lane.shape[0], 2))
    for i in range(lane.shape[0]):
        out[i, 0], out[i, 1] = lane_position(params[lane[i]], poses, knots, s[i], r[i])
    return out


@numba.njit(cache=True)
def lane_headings(params, poses, lane, s):
    """:func:`lane_heading` of lanes ``lane`` ``(N,)`` at ``s`` ``(N,)``: ``(N,)`` [rad]."""
    out = np.empty(lane.shape[0])
    for i in range(lane.shape[0]):
        out[i] = lane_heading(params[lane[i]], poses, s[i])
    return out


@numba.njit(cache=True)
def lane_locals(params, poses, lane, xy):
    """:func:`lane_local` of points ``xy`` ``(N, 2)`` on lanes ``lane`` ``(N,)``: ``(s (N,), r (N,))`` [m]."""
    s = np.empty(lane.shape[0])
    r = np.empty(lane.shape[0])
    for i in range(lane.shape[0]):
        s[i], r[i] = lane_local(params[lane[i]], poses, xy[i, 0], xy[i, 1])
    return s, r


@numba.njit(cache=True)
def arc_to_s(line_ptr, line_arc, line_s, lane, arc):
    """The lane coordinate ``s`` [m] at arc length ``arc`` [m] along lane ``lane``'s polyline (linear
    between table points, clamped to the lane)."""
    a, b = line_ptr[lane], line_ptr[lane + 1]
    if arc <= line_arc[a]:
        return line_s[a]
    if arc >= line_arc[b - 1]:
        return line_s[b - 1]
    lo, hi = a, b - 1
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if line_arc[mid] <= arc:
            lo = mid
        else:
            hi = mid
    t = (arc - line_arc[lo]) / (line_arc[lo + 1] - line_arc[lo])
    return line_s[lo] + t * (line_s[lo + 1] - line_s[lo])
