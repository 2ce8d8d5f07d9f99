"""Reference lines (SPEC section 3): lane paths that follow a vehicle's route.

One line per distinct lane path that follows the route's roads, starting from the vehicle's current
lane and from each other lane of its road, nearest first (lane-change options); sampled with points exactly
``spacing`` apart (Euclidean, also across lane joints) from the vehicle's projection onto the path,
each point carrying (x, y, cos heading, sin heading). Near-duplicates (max point distance over the
common prefix below ``merge_distance``) are merged; at most ``max_lines`` lines, padded with masks.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from highway_env.road.road import LaneIndex

from rift_env.road.lane_graph import LaneGraph


@dataclass(frozen=True)
class ReferenceLines:
    """Reference lines of one vehicle, world frame.

    Attributes:
        points: ``(R, P, 4)`` float64: x, y [m], cos and sin of the heading; zeros where padded.
        mask: ``(R,)`` bool, True for a real line.
        point_mask: ``(R, P)`` bool, True for a real point (lines end early where their path ends).
        lanes: the lane path of each real line.
    """

    points: np.ndarray
    mask: np.ndarray
    point_mask: np.ndarray
    lanes: tuple[tuple[LaneIndex, ...], ...]


def follow_route(graph: LaneGraph, start: LaneIndex, route: list[LaneIndex]) -> list[LaneIndex]:
    """The lanes from ``start`` that follow the roads of ``route`` after ``start``'s road.

    ``start`` must lie on a road of ``route`` (the route's lane or a side lane of it); the path stops
    where no successor continues the route's next road.
    """
    roads = [lane[:2] for lane in route]
    position = roads.index(start[:2]) if start[:2] in roads else len(roads) - 1
    lanes = [start]
    for road in roads[position + 1:]:
        options = [c for c in graph.successors(lanes[-1]) if c[:2] == road]
        if not options:
            break
        lanes.append(options[0])
    return lanes


def reference_lines(graph: LaneGraph, lane: LaneIndex, position: np.ndarray, route: list[LaneIndex], *,
                    max_lines: int, n_points: int, spacing: float, merge_distance: float) -> ReferenceLines:
    """Reference lines of a vehicle on ``lane`` at ``position`` with lane route ``route``.

    Returns:
        :class:`ReferenceLines` with ``max_lines`` rows of ``n_points`` points.
    """
    a, b, own = lane
    road_lanes = len(graph.network.graph[a][b])
    others = sorted((i for i in range(road_lanes) if i != own), key=lambda i: (abs(i - own), i))
    starts = [lane] + [(a, b, i) for i in others]  # own lane first, then the nearest lanes of the road
    candidates = []
    for start in starts:
        lanes = follow_route(graph, start, route)
        path = graph.path(lanes)
        s0 = float(np.clip(graph.lanes[start].local_coordinates(position)[0], 0.0, graph.lengths[start]))
        pts, d = path.sample_equidistant(s0, n_points, spacing)
        headings = path.headings(d)
        candidates.append((tuple(lanes), np.column_stack([pts, np.cos(headings), np.sin(headings)])))
    # A lane-change option must follow the route as far as the current lane's line does.
    own_len = len(candidates[0][1])
    kept = [candidates[0]] + [c for c in candidates[1:] if len(c[1]) >= own_len]
    merged: list[tuple[tuple[LaneIndex, ...], np.ndarray]] = []
    for lanes, line in kept:
        duplicate = False
        for _, other in merged:
            k = min(len(line), len(other))
            if float(np.max(np.linalg.norm(line[:k, :2] - other[:k, :2], axis=1))) < merge_distance:
                duplicate = True
                break
        if not duplicate:
            merged.append((lanes, line))
    merged = merged[:max_lines]
    points = np.zeros((max_lines, n_points, 4))
    mask = np.zeros(max_lines, dtype=bool)
    point_mask = np.zeros((max_lines, n_points), dtype=bool)
    for r, (_, line) in enumerate(merged):
        points[r, :len(line)] = line
        mask[r] = True
        point_mask[r, :len(line)] = True
    return ReferenceLines(points, mask, point_mask, tuple(lanes for lanes, _ in merged))
