"""The drivable area of a road network (SPEC section 7: off-road checks).

A point is drivable when it lies on a lane: ``0 <= s <= length`` and ``|r| <= w(s) / 2`` in the lane's
own coordinates, those of highway-env's ``lane.local_coordinates``: closed form for straight,
circular and sine lanes (a sine lane's ``s`` is along its base line, ``r`` along the base line's
normal, from the offset centre), and for poly lanes highway-env's scan of the lane's curve poses 1 m
apart (the last pose the point is not behind gives ``s`` and ``r``). ``w`` is the lane width
(``PolyLane``: its width samples at ``s``). All four lane classes are compiled into one table
(:func:`rift_env.sim.kernels.lane_margins`) that reproduces highway-env's arithmetic, so the test
agrees with ``local_coordinates`` to rounding (about 1e-12 m).

A raster of 0.25 m cells, built once per road network, answers most queries with one array index. A
cell is marked drivable (1) or not (0) only when a bound of the margin over the whole cell proves it;
the others are ``UNKNOWN`` and defer to the exact test, so answers are exact:

* straight and circular lanes: the margin at the cell centre plus or minus ``LIPSCHITZ`` times the
  half diagonal;
* sine lanes: plus or minus ``sqrt(1 + (amplitude * pulsation)^2)`` times the half diagonal (the
  Lipschitz constant of their lateral coordinate);
* poly lanes: bounds over every pose highway-env may pick inside the cell
  (:func:`rift_env.sim.kernels.poly_margin_bounds`), since the picked pose changes across a cell;
* other lane classes: every cell of their bounding box is ``UNKNOWN`` (exact test point by point).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from highway_env.road.lane import AbstractLane, CircularLane, PolyLaneFixedWidth, SineLane, StraightLane

from rift_env.road.geometry import lane_half_widths, lane_local_coordinates, lane_positions, poly_table
from rift_env.road.lane_graph import LaneGraph
from rift_env.sim.kernels import (
    KIND_CIRCULAR,
    KIND_POLY,
    KIND_SINE,
    KIND_STRAIGHT,
    LANE_PARAMS,
    on_any_lane,
    poly_margin_bounds,
)

__all__ = ["BOX_SLACK", "DEFAULT_CELL", "LIPSCHITZ", "UNKNOWN", "DrivableArea", "lane_boxes", "lane_local_coordinates",
           "lane_margin", "lane_table", "poly_region"]

DEFAULT_CELL = 0.25  # [m]


def lane_margin(lane: AbstractLane, xy: np.ndarray) -> np.ndarray:
    """Signed margin of points ``(N, 2)`` inside the lane surface [m]: ``min(s, length - s, w(s)/2 - |r|)``,
    non-negative exactly on the lane."""
    s, r = lane_local_coordinates(lane, xy)
    return np.minimum(np.minimum(s, lane.length - s), lane_half_widths(lane, s) - np.abs(r))


def poly_region(lane: PolyLaneFixedWidth) -> tuple[np.ndarray, np.ndarray]:
    """Bounding box ``(lo (2,), hi (2,))`` [m] of every point a poly lane's coordinates put on it.

    highway-env gives a point the coordinates of pose ``k`` only when the point is not behind pose
    ``k`` and behind pose ``k + 1``; with ``0 <= s <= length`` and ``|r| <= w / 2`` that confines it to a
    rectangle ahead of each pose, whose corners bound the box.
    """
    table = poly_table(lane)
    poses = table.poses
    half = float(table.widths.max()) / 2.0 if table.widths.size else lane.width_at(0.0) / 2.0
    corners = []
    for k in range(len(poses)):
        p, n = poses[k, :2], poses[k, 2:4]
        o = np.array([-n[1], n[0]])
        a_max = lane.length - poses[k, 4]
        if k + 1 < len(poses):
            n_next = poses[k + 1, 2:4]
            c = float(n_next @ n)
            if c > 0.0:
                a_max = min(a_max, (float(n_next @ (poses[k + 1, :2] - p)) + half * abs(float(n_next @ o))) / c)
        if a_max < 0.0:
            continue
        for a in (0.0, a_max):
            for b in (-half, half):
                corners.append(p + a * n + b * o)
    pts = np.array(corners) if corners else poses[:, :2]
    return pts.min(axis=0), pts.max(axis=0)


def lane_table(lanes: tuple[AbstractLane, ...]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None:
    """The lanes as arrays for :func:`rift_env.sim.kernels.lane_margins`: ``(kind (L,), params
    (L, LANE_PARAMS), poses (P, 5), widths (W,))``; None when a lane of another class is present."""
    kind = np.zeros(len(lanes), dtype=np.int64)
    params = np.zeros((len(lanes), LANE_PARAMS))
    poses, widths = [np.zeros((0, 5))], [np.zeros(0)]
    n_poses = n_widths = 0
    for i, lane in enumerate(lanes):
        half = lane.width_at(0.0) / 2.0
        if type(lane) is StraightLane:
            kind[i] = KIND_STRAIGHT
            params[i, :6] = [*lane.start, *lane.direction, lane.length, half]
        elif isinstance(lane, CircularLane):
            kind[i] = KIND_CIRCULAR
            params[i, :7] = [*lane.center, lane.radius, lane.start_phase, lane.direction, lane.length, half]
        elif type(lane) is SineLane:
            kind[i] = KIND_SINE
            params[i, :9] = [*lane.start, *lane.direction, lane.length, half, lane.amplitude, lane.pulsation,
                             lane.phase]
        elif isinstance(lane, PolyLaneFixedWidth):
            table = poly_table(lane)
            lo, hi = poly_region(lane)
            kind[i] = KIND_POLY
            params[i] = [n_poses, len(table.poses), lane.length, n_widths, table.widths.size, half, *lo, *hi]
            poses.append(table.poses)
            widths.append(table.widths)
            n_poses += len(table.poses)
            n_widths += table.widths.size
        else:
            return None
    return kind, params, np.ascontiguousarray(np.concatenate(poses)), np.concatenate(widths)


BOX_SLACK = 1.0
"""[m] how far :func:`lane_boxes` widens each box beyond the lane's surface: far more than any rounding
of the margins, so that a point outside a box has a negative margin on that lane."""


def lane_boxes(kind: np.ndarray, params: np.ndarray) -> np.ndarray:
    """``(L, 4)`` boxes (x min, y min, x max, y max [m]) around the surface of each lane of
    :func:`lane_table`'s arrays, widened by ``BOX_SLACK``: a straight lane's rectangle, a circular
    lane's whole annulus, a sine lane's base rectangle widened by its amplitude, a poly lane's region."""
    boxes = np.empty((len(kind), 4))
    for i, (k, p) in enumerate(zip(kind, params, strict=True)):
        if k == KIND_CIRCULAR:
            reach = p[2] + p[6]
            lo, hi = p[:2] - reach, p[:2] + reach
        elif k in (KIND_STRAIGHT, KIND_SINE):
            start, direction, length = p[:2], p[2:4], p[4]
            half = p[5] + (abs(p[6]) if k == KIND_SINE else 0.0)
            normal = np.array([-direction[1], direction[0]])
            corners = np.array([start + s * direction + r * normal for s in (0.0, length) for r in (-half, half)])
            lo, hi = corners.min(axis=0), corners.max(axis=0)
        else:  # poly: the region its params hold
            lo, hi = p[6:8], p[8:10]
        boxes[i, :2], boxes[i, 2:] = lo - BOX_SLACK, hi + BOX_SLACK
    return boxes


UNKNOWN = 2  # raster value of cells whose centre is too close to an edge to decide for the whole cell
LIPSCHITZ = 1.5  # bound on how fast the margin changes per metre (arc length stretches inside turns)


def _edge_box(lane: AbstractLane) -> tuple[np.ndarray, np.ndarray]:
    """Bounding box of a lane's two edges sampled every metre [m]."""
    s = np.linspace(0.0, lane.length, max(2, int(lane.length) + 2))
    half = lane_half_widths(lane, s)
    edge = np.concatenate([lane_positions(lane, s, -half), lane_positions(lane, s, half)])
    return edge.min(axis=0), edge.max(axis=0)


@dataclass(frozen=True)
class DrivableArea:
    """Raster of the drivable area, exact at every query point.

    Cells are 1 (drivable), 0 (not) or ``UNKNOWN`` when an edge may cross the cell; points in unknown
    cells are decided by the exact lane geometry, so every answer equals the exact test.

    Attributes:
        grid: ``(ny, nx)`` int8; cell ``(i, j)`` covers ``origin + [j, j+1) x [i, i+1) * cell``.
        origin: ``(2,)`` world position of the grid's lower-left corner [m].
        cell: cell size [m].
        lanes: the lanes, for the exact test.
    """

    grid: np.ndarray
    origin: np.ndarray
    cell: float
    lanes: tuple[AbstractLane, ...]
    lane_kind: np.ndarray | None = None
    """``(L,)`` lane kinds of the compiled exact test (None: a lane of another class, tested in Python)."""
    lane_params: np.ndarray | None = None
    """``(L, LANE_PARAMS)`` parameters of that test."""
    lane_poses: np.ndarray | None = None
    """``(P, 5)`` curve poses of its poly lanes."""
    lane_widths: np.ndarray | None = None
    """``(W,)`` width samples of its ``PolyLane`` lanes [m]."""
    lane_boxes: np.ndarray | None = None
    """``(L, 4)`` a box around each lane's surface (x min, y min, x max, y max [m], widened by
    ``BOX_SLACK``): the exact test skips the lanes whose box excludes a point."""

    @classmethod
    def build(cls, graph: LaneGraph, cell: float = DEFAULT_CELL, margin: float = 5.0) -> DrivableArea:
        """The raster of ``graph``'s lanes, cells of ``cell`` m, covering the lanes plus ``margin`` m.

        Raises:
            ValueError: ``cell`` outside ``(0, DEFAULT_CELL]``.
        """
        if not 0.0 < cell <= DEFAULT_CELL:
            raise ValueError(f"cell must be in (0, {DEFAULT_CELL}] m, got {cell!r}")
        lanes = tuple(graph.lanes[i] for i in graph.lane_indices)
        pts = np.concatenate([np.stack([graph.start_point(i), graph.end_point(i)]) for i in graph.lane_indices])
        lo = pts.min(axis=0) - margin
        hi = pts.max(axis=0) + margin
        boxes = [poly_region(lane) if isinstance(lane, PolyLaneFixedWidth) else _edge_box(lane) for lane in lanes]
        pad = 3 * cell
        lo = np.minimum(lo, np.min([b[0] for b in boxes], axis=0) - pad)  # curved lanes may bulge out
        hi = np.maximum(hi, np.max([b[1] for b in boxes], axis=0) + pad)
        nx, ny = (np.ceil((hi - lo) / cell)).astype(int)
        h = cell * np.sqrt(0.5)  # half diagonal of a cell [m]

        def cells_of(box: tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
            b_lo = np.maximum(np.floor((box[0] - lo) / cell).astype(int) - 2, 0)
            b_hi = np.minimum(np.ceil((box[1] - lo) / cell).astype(int) + 2, [nx, ny])
            jj, ii = np.meshgrid(np.arange(b_lo[0], b_hi[0]), np.arange(b_lo[1], b_hi[1]))
            centres = lo + (np.stack([jj.ravel(), ii.ravel()], axis=1) + 0.5) * cell
            return ii.ravel(), jj.ravel(), centres

        best = np.full((ny, nx), -np.inf, dtype=np.float64)  # max over lanes of the margin at cell centres
        others = []
        for lane, box in zip(lanes, boxes, strict=True):
            if type(lane) is StraightLane or isinstance(lane, CircularLane):
                ii, jj, centres = cells_of(box)
                np.maximum.at(best, (ii, jj), lane_margin(lane, centres))
            else:
                others.append((lane, box))
        grid = (best >= 0.0).astype(np.int8)
        grid[np.abs(best) < LIPSCHITZ * h] = UNKNOWN
        for lane, box in others:
            ii, jj, centres = cells_of(box)
            if type(lane) is SineLane:
                m = lane_margin(lane, centres)
                band = float(np.hypot(1.0, lane.amplitude * lane.pulsation)) * h
                low, high = m - band, m + band
            elif isinstance(lane, PolyLaneFixedWidth):
                table = poly_table(lane)
                low, high = poly_margin_bounds(np.ascontiguousarray(centres), h, table.poses, float(lane.length),
                                               table.widths, lane.width_at(0.0) / 2.0)
            else:
                low, high = np.full(len(centres), -np.inf), np.full(len(centres), np.inf)
            sure = low >= 0.0
            grid[ii[sure], jj[sure]] = 1
            maybe = ~sure & (high >= 0.0) & (grid[ii, jj] == 0)
            grid[ii[maybe], jj[maybe]] = UNKNOWN
        table = lane_table(lanes)
        kind, params, poses, widths = table if table is not None else (None, None, None, None)
        boxes = lane_boxes(kind, params) if kind is not None and params is not None else None
        return cls(grid=grid, origin=lo, cell=float(cell), lanes=lanes, lane_kind=kind, lane_params=params,
                   lane_poses=poses, lane_widths=widths, lane_boxes=boxes)

    def exact(self, xy: np.ndarray) -> np.ndarray:
        """Exact test of points ``(N, 2)`` against every lane."""
        if self.lane_kind is not None:
            assert self.lane_boxes is not None  # build() makes them with the lane table
            return on_any_lane(np.ascontiguousarray(xy, dtype=np.float64), self.lane_kind, self.lane_params,
                               self.lane_poses, self.lane_widths, self.lane_boxes)
        out = np.zeros(len(xy), dtype=bool)
        for lane in self.lanes:
            out |= lane_margin(lane, xy) >= 0.0
        return out

    def is_drivable(self, xy: np.ndarray) -> np.ndarray:
        """Whether points ``(..., 2)`` are on a lane (points outside the raster are not)."""
        xy = np.asarray(xy, dtype=np.float64)
        j = np.floor((xy[..., 0] - self.origin[0]) / self.cell).astype(np.int64)
        i = np.floor((xy[..., 1] - self.origin[1]) / self.cell).astype(np.int64)
        ny, nx = self.grid.shape
        inside = (i >= 0) & (i < ny) & (j >= 0) & (j < nx)
        value = np.zeros(xy.shape[:-1], dtype=np.int8)
        value[inside] = self.grid[i[inside], j[inside]]
        out = value == 1
        unknown = value == UNKNOWN
        if np.any(unknown):
            out[unknown] = self.exact(xy[unknown])
        return out
