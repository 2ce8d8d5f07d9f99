"""The drivable area of a road network (SPEC section 7: off-road checks).

A point is drivable when it lies on a lane: ``0 <= s <= length`` and ``|r| <= width / 2`` in the lane's
exact coordinates (straight and circular lanes in closed form, others point by point). A raster of
0.25 m cells, built once per road network, answers most queries with one array index; the cells an
edge may cross defer to the exact test, so answers are exact.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from highway_env.road.lane import AbstractLane, CircularLane, StraightLane

from rift_env.road.geometry import lane_positions
from rift_env.road.lane_graph import LaneGraph
from rift_env.sim.kernels import lane_table_margin

DEFAULT_CELL = 0.25  # [m]


def lane_local_coordinates(lane: AbstractLane, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Vectorised ``lane.local_coordinates`` for points ``(N, 2)``: ``(s (N,), r (N,))``."""
    if type(lane) is StraightLane:
        d = xy - lane.start
        return d @ lane.direction, d @ lane.direction_lateral
    if isinstance(lane, CircularLane):
        delta = xy - lane.center
        phi = np.arctan2(delta[:, 1], delta[:, 0])
        phi = lane.start_phase + (phi - lane.start_phase + np.pi) % (2 * np.pi) - np.pi
        r = np.linalg.norm(delta, axis=1)
        return lane.direction * (phi - lane.start_phase) * lane.radius, lane.direction * (lane.radius - r)
    out = np.array([lane.local_coordinates(p) for p in xy]).reshape(-1, 2)
    return out[:, 0], out[:, 1]


def lane_margin(lane: AbstractLane, xy: np.ndarray) -> np.ndarray:
    """Signed margin of points ``(N, 2)`` inside the lane surface [m]: ``min(s, length - s, w/2 - |r|)``,
    non-negative exactly on the lane."""
    s, r = lane_local_coordinates(lane, xy)
    return np.minimum(np.minimum(s, lane.length - s), lane.width_at(0.0) / 2.0 - np.abs(r))


def lane_table(lanes: tuple[AbstractLane, ...]) -> tuple[np.ndarray | None, np.ndarray | None]:
    """Straight and circular lanes as arrays for :func:`rift_env.sim.kernels.lane_table_margin`;
    ``(None, None)`` when another lane class is present."""
    kind = np.zeros(len(lanes), dtype=np.int64)
    params = np.zeros((len(lanes), 7))
    for i, lane in enumerate(lanes):
        half = lane.width_at(0.0) / 2.0
        if type(lane) is StraightLane:
            params[i, :6] = [*lane.start, *lane.direction, lane.length, half]
        elif isinstance(lane, CircularLane):
            kind[i] = 1
            params[i] = [*lane.center, lane.radius, lane.start_phase, lane.direction, lane.length, half]
        else:
            return None, None
    return kind, params


UNKNOWN = 2  # raster value of cells whose centre is too close to an edge to decide for the whole cell
LIPSCHITZ = 1.5  # bound on how fast the margin changes per metre (arc length stretches inside turns)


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
    """``(L,)`` 0 straight, 1 circular, for the compiled exact test (None: lanes of other classes)."""
    lane_params: np.ndarray | None = None
    """``(L, 7)`` parameters of that test."""

    @classmethod
    def build(cls, graph: LaneGraph, cell: float = DEFAULT_CELL, margin: float = 5.0) -> DrivableArea:
        if not 0.0 < cell <= DEFAULT_CELL:
            raise ValueError(f"cell must be in (0, {DEFAULT_CELL}] m, got {cell!r}")
        lanes = tuple(graph.lanes[i] for i in graph.lane_indices)
        pts = np.concatenate([np.stack([graph.start_point(i), graph.end_point(i)]) for i in graph.lane_indices])
        lo = pts.min(axis=0) - margin
        hi = pts.max(axis=0) + margin
        nx, ny = (np.ceil((hi - lo) / cell)).astype(int)
        best = np.full((ny, nx), -np.inf, dtype=np.float64)  # max over lanes of the margin at cell centres
        for lane in lanes:
            s = np.linspace(0.0, lane.length, max(2, int(lane.length) + 2))
            half = lane.width_at(0.0) / 2.0
            edge = np.concatenate([lane_positions(lane, s, -half), lane_positions(lane, s, half)])
            b_lo = np.maximum(np.floor((edge.min(axis=0) - lo) / cell).astype(int) - 2, 0)
            b_hi = np.minimum(np.ceil((edge.max(axis=0) - lo) / cell).astype(int) + 2, [nx, ny])
            jj, ii = np.meshgrid(np.arange(b_lo[0], b_hi[0]), np.arange(b_lo[1], b_hi[1]))
            centres = lo + (np.stack([jj.ravel(), ii.ravel()], axis=1) + 0.5) * cell
            m = lane_margin(lane, centres)
            np.maximum.at(best, (ii.ravel(), jj.ravel()), m)
        grid = (best >= 0.0).astype(np.int8)
        grid[np.abs(best) < LIPSCHITZ * cell * np.sqrt(0.5)] = UNKNOWN
        kind, params = lane_table(lanes)
        return cls(grid=grid, origin=lo, cell=float(cell), lanes=lanes, lane_kind=kind, lane_params=params)

    def exact(self, xy: np.ndarray) -> np.ndarray:
        """Exact test of points ``(N, 2)`` against every lane."""
        if self.lane_kind is not None:
            return lane_table_margin(np.ascontiguousarray(xy, dtype=np.float64), self.lane_kind, self.lane_params) >= 0.0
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
