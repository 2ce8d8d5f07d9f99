"""CBV selection by route-level interaction analysis (SPEC section 4).

Pure functions over plain data: the AV's route, candidate BVs and the lane graph go in, ranked
:class:`CBVSelection` records come out. The world decides when to call them and which BVs are
candidates (distance to the AV, never a CBV before).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from highway_env.road.road import LaneIndex

from rift_env.road.lane_graph import LaneGraph


@dataclass(frozen=True)
class InteractionPoint:
    """A point of the AV's remaining route.

    Attributes:
        lane, s: where it lies on the lane graph.
        position: ``(2,)`` world position [m].
        av_distance: the AV's route distance to it, ``D_av`` [m].
    """

    lane: LaneIndex
    s: float
    position: np.ndarray
    av_distance: float


@dataclass(frozen=True)
class CBVCandidate:
    """A BV that may be selected: its lane coordinates and pose."""

    vehicle_id: int
    lane: LaneIndex
    s: float
    position: np.ndarray
    heading: float


@dataclass(frozen=True)
class CBVSelection:
    """Why a BV became critical.

    Attributes:
        vehicle_id: the selected vehicle.
        interaction_point: ``(2,)`` world position of the best interaction point [m].
        interaction_lane, interaction_s: where that point lies on the lane graph.
        av_distance: ``D_av``, the AV's route distance to the point [m].
        bv_distance: ``D_bv``, the BV's A* distance to the point [m].
        distance_difference: ``|D_bv - D_av|`` [m].
        distance_to_av: Euclidean distance between the BV and the AV at selection [m].
        route: the CBV's lanes: the A* path to the point, extended along successors.
    """

    vehicle_id: int
    interaction_point: np.ndarray
    interaction_lane: LaneIndex
    interaction_s: float
    av_distance: float
    bv_distance: float
    distance_difference: float
    distance_to_av: float
    route: tuple[LaneIndex, ...]

    def as_info(self) -> dict:
        """The selection as plain Python values, for ``info`` dicts."""
        return {
            "vehicle_id": self.vehicle_id,
            "interaction_point": [float(v) for v in self.interaction_point],
            "interaction_lane": list(self.interaction_lane),
            "interaction_s": float(self.interaction_s),
            "av_distance": float(self.av_distance),
            "bv_distance": float(self.bv_distance),
            "distance_difference": float(self.distance_difference),
            "distance_to_av": float(self.distance_to_av),
            "route": [list(lane) for lane in self.route],
        }


@dataclass(frozen=True)
class InteractionPoints:
    """The AV's interaction points as arrays (what :func:`select_cbvs` reads), one row per point.

    Attributes:
        lanes: the lane of each point.
        s: ``(M,)`` its position along that lane [m].
        positions: ``(M, 2)`` world positions [m].
        av_distance: ``(M,)`` the AV's route distance to each point, ``D_av`` [m].
    """

    lanes: tuple[LaneIndex, ...]
    s: np.ndarray
    positions: np.ndarray
    av_distance: np.ndarray

    def __len__(self) -> int:
        return len(self.lanes)

    def point(self, n: int) -> InteractionPoint:
        """Point ``n`` as an :class:`InteractionPoint`."""
        return InteractionPoint(self.lanes[n], float(self.s[n]), self.positions[n], float(self.av_distance[n]))

    @classmethod
    def of(cls, points: list[InteractionPoint]) -> InteractionPoints:
        """The arrays of a list of points."""
        return cls(tuple(p.lane for p in points), np.array([p.s for p in points], dtype=np.float64),
                   np.array([p.position for p in points], dtype=np.float64).reshape(-1, 2),
                   np.array([p.av_distance for p in points], dtype=np.float64))


def interaction_point_arrays(graph: LaneGraph, av_route: list[LaneIndex], av_s: float, horizon: float,
                             spacing: float) -> InteractionPoints:
    """The AV's remaining route sampled every ``spacing`` metres over the next ``horizon`` metres, as
    arrays; points start one ``spacing`` ahead of the AV and stop at the end of its route."""
    path = graph.path(av_route)
    remaining = path.length - av_s
    distances = np.arange(spacing, min(horizon, remaining) + 1e-9, spacing)
    if distances.size == 0:
        return InteractionPoints((), np.zeros(0), np.zeros((0, 2)), np.zeros(0))
    d = av_s + distances
    lane_no = np.clip(np.searchsorted(path.offsets, d, side="right") - 1, 0, len(av_route) - 1)
    return InteractionPoints(tuple(av_route[k] for k in lane_no), d - np.asarray(path.offsets)[lane_no],
                             path.positions(d), distances)


def interaction_points(graph: LaneGraph, av_route: list[LaneIndex], av_s: float, horizon: float,
                       spacing: float) -> list[InteractionPoint]:
    """:func:`interaction_point_arrays` as a list of :class:`InteractionPoint`."""
    points = interaction_point_arrays(graph, av_route, av_s, horizon, spacing)
    return [points.point(n) for n in range(len(points))]


def select_cbvs(graph: LaneGraph, av_position: np.ndarray, points: list[InteractionPoint] | InteractionPoints,
                candidates: list[CBVCandidate], *, delta: float, max_distance: float, cone_deg: float,
                route_length: float, rng: np.random.Generator,
                limit: int | None = None) -> list[CBVSelection]:
    """Rank the critical candidates.

    For each candidate, the interaction points within ``max_distance`` and inside the ``+-cone_deg``
    cone around its heading are scored by ``|D_bv - D_av|`` (``D_bv``: A* distance from the candidate,
    which may start on a side lane); the best point is kept. Candidates whose best difference is below
    ``delta`` are returned, ranked by that difference and then by distance to the AV.

    Args:
        graph: the lane graph.
        av_position: ``(2,)`` the AV's world position [m] (ranks ties by distance to the AV).
        points: the interaction points of the AV's remaining route.
        candidates: the BVs that may be selected.
        delta: the largest ``|D_bv - D_av|`` of a selected candidate [m].
        max_distance: interaction points farther from a candidate are not considered [m].
        cone_deg: half-angle of the cone around a candidate's heading that holds its points [deg].
        route_length: a selected CBV's route is extended to about this length from its position [m].
        rng: seeds the random choice at forks when a selected CBV's route is extended.
        limit: return at most this many selections.

    Returns:
        The selections, best first (the caller takes as many as it has room for).
    """
    cos_cone = np.cos(np.radians(cone_deg))
    if not isinstance(points, InteractionPoints):
        points = InteractionPoints.of(list(points))
    scored = [(best, cand) for best, cand in zip(_best_points(graph, points, candidates, max_distance, cos_cone),
                                                  candidates, strict=True)
              if best is not None and best[0] < delta]
    scored.sort(key=lambda item: (item[0][0], float(np.linalg.norm(item[1].position - av_position)),
                                  item[1].vehicle_id))
    selections = []
    for (diff, point, d_bv, start), cand in scored[:limit]:
        to_point = graph.shortest_route(start, point.lane, cand.s, point.s)
        assert to_point is not None
        lanes = graph.extend_route(list(to_point.lanes), cand.s, route_length, rng)
        selections.append(CBVSelection(
            vehicle_id=cand.vehicle_id, interaction_point=point.position.copy(), interaction_lane=point.lane,
            interaction_s=point.s, av_distance=point.av_distance, bv_distance=d_bv, distance_difference=diff,
            distance_to_av=float(np.linalg.norm(cand.position - av_position)), route=tuple(lanes)))
    return selections


def _best_points(graph: LaneGraph, points: InteractionPoints, candidates: list[CBVCandidate], max_distance: float,
                 cos_cone: float) -> list[tuple[float, InteractionPoint, float, LaneIndex] | None]:
    """For each candidate, ``(|D_bv - D_av|, point, D_bv, start lane)`` of its best interaction point, or
    None when no point inside its cone is reachable: of every (point, start) pair, the start being its lane
    or a side lane, the first smallest difference in (point, start) order wins, as in a loop over points
    then starts with a strict "<". All pairs of all candidates in one array pass."""
    if not candidates or not len(points):
        return [None] * len(candidates)
    kept = cone_mask(points.positions, np.array([c.position for c in candidates], dtype=np.float64),
                     np.array([[np.cos(c.heading), np.sin(c.heading)] for c in candidates], dtype=np.float64),
                     max_distance, cos_cone)  # (C, M)
    starts = [[c.lane] + graph.side_lanes(c.lane) for c in candidates]
    width = max(len(row) for row in starts)
    start_no = np.zeros((len(candidates), width), dtype=np.int64)
    start_ok = np.zeros((len(candidates), width), dtype=bool)
    for c, row in enumerate(starts):
        start_no[c, :len(row)] = [graph.lane_numbers[lane] for lane in row]
        start_ok[c, :len(row)] = True
    point_no = np.array([graph.lane_numbers[lane] for lane in points.lanes], dtype=np.int64)
    cand_s = np.array([c.s for c in candidates], dtype=np.float64)
    # (candidate, point, start) triples, in that order
    valid = kept[:, :, None] & start_ok[:, None, :]
    c_no, m_no, k_no = np.nonzero(valid)
    d_bv = graph.numbered_route_lengths(start_no[c_no, k_no], cand_s[c_no], point_no[m_no], points.s[m_no])
    diff = np.full(valid.shape, np.inf)
    diff[c_no, m_no, k_no] = np.abs(d_bv - points.av_distance[m_no])
    bv = np.full(valid.shape, np.inf)
    bv[c_no, m_no, k_no] = d_bv
    flat = diff.reshape(len(candidates), -1)
    best_flat = np.argmin(flat, axis=1)
    out: list[tuple[float, InteractionPoint, float, LaneIndex] | None] = []
    for c, f in enumerate(best_flat):
        if not np.isfinite(flat[c, f]):
            out.append(None)
            continue
        m, k = divmod(int(f), width)
        out.append((float(flat[c, f]), points.point(m), float(bv[c, m, k]), starts[c][k]))
    return out


def in_cone(rel: np.ndarray, direction: np.ndarray, max_distance: float, cos_cone: float) -> bool:
    """Whether a point at ``rel`` ``(2,)`` from a candidate counts: within ``max_distance``, not on it,
    inside the cone of its heading ``direction``."""
    dist = float(np.linalg.norm(rel))
    return not (dist > max_distance or dist < 1e-9 or float(rel @ direction) < cos_cone * dist)


def points_in_cones(points: np.ndarray, origins: np.ndarray, directions: np.ndarray, max_distance: float,
                     cos_cone: float) -> list[list[int]]:
    """:func:`cone_mask` as the indices of the points of each origin."""
    return [[int(n) for n in np.flatnonzero(row)] for row in cone_mask(points, origins, directions, max_distance,
                                                                        cos_cone)]


def cone_mask(points: np.ndarray, origins: np.ndarray, directions: np.ndarray, max_distance: float,
              cos_cone: float) -> np.ndarray:
    """For each origin ``(C, 2)`` with heading ``directions`` ``(C, 2)``, which points ``(M, 2)`` pass
    :func:`in_cone`: ``(C, M)`` bool, decided by one vectorised pass over every (origin, point), except
    within 1e-6 m of a bound, where the scalar test itself decides (so that rounding differences of the
    vectorised arithmetic never change the outcome)."""
    rel = points[None, :, :] - origins[:, None, :]
    dist = np.sqrt(rel[..., 0] * rel[..., 0] + rel[..., 1] * rel[..., 1])
    ahead = rel[..., 0] * directions[:, 0, None] + rel[..., 1] * directions[:, 1, None] - cos_cone * dist
    margin = 1e-6
    inside = (dist < max_distance - margin) & (dist > 1e-9 + margin) & (ahead > margin)
    undecided = ~inside & ~((dist > max_distance + margin) | (dist < 1e-9 - margin) | (ahead < -margin))
    for c, n in zip(*np.nonzero(undecided), strict=True):
        inside[c, n] = in_cone(rel[c, n], directions[c], max_distance, cos_cone)
    return inside
