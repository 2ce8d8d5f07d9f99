"""Reference lines (SPEC section 3): lane paths that follow a vehicle's route.

The options of a vehicle, in this order: the lane path that follows the route's roads from the
vehicle's current lane; the same from each other lane of its road, nearest first (lane-change options);
the other branches of a fork the vehicle has just passed while it is still on them; then the branches
of every fork on that first path within the line length, nearest fork first (the path up to the fork,
the other successor, then first successors to the line length). Each is sampled
with points exactly ``spacing`` apart (Euclidean, also across lane joints) from the vehicle's projection
onto the path, each point carrying (x, y, cos heading, sin heading). Near-duplicates (max point distance
over the common prefix below ``merge_distance``) are merged, keeping the longer; at most
``max_lines`` lines, padded with masks.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from highway_env.road.road import LaneIndex

from rift_env.road.lane_graph import LaneGraph
from rift_env.sim.kernels import max_point_distance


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


def fork_branches(graph: LaneGraph, path: list[LaneIndex], s0: float, length: float, *,
                  open_end: bool = False) -> list[list[LaneIndex]]:
    """Lane paths that leave ``path`` at a fork less than ``length`` [m] ahead of ``s0`` on its first lane.

    A fork is a lane of ``path`` with a successor other than the path's next lane. The path's last lane
    is a fork only when ``open_end`` (the path stops short of the route, which goes on from another
    lane): every successor is then an option; where the route ends, the line ends. Each branch is the
    path up to the fork, the other successor, then first successors until it covers ``length`` from
    ``s0`` or a lane has none; nearest fork first, successors in the graph's order.
    """
    branches = []
    start = -s0  # distance from the vehicle to the start of path[i]
    forks = path if open_end else path[:-1]
    for i, lane in enumerate(forks):
        fork = start + graph.lengths[lane]  # the fork is at the end of path[i]
        if fork >= length:
            break
        nxt = path[i + 1] if i + 1 < len(path) else None
        for succ in graph.successors(lane):
            if succ == nxt:
                continue
            branches.append(_continue(graph, list(path[:i + 1]) + [succ], fork + graph.lengths[succ], length))
        start = fork
    return branches


def sibling_branches(graph: LaneGraph, lane: LaneIndex, position: np.ndarray, length: float) -> list[list[LaneIndex]]:
    """The other branches of the fork a vehicle on ``lane`` just passed, while it is still on them.

    A sibling is another successor of a predecessor of ``lane``; it counts while ``position`` lies on it
    (within half its width of its centre, between its ends), which is the case right after the fork,
    where the branches have not yet diverged. Each is continued by first successors to ``length``.
    """
    out: list[list[LaneIndex]] = []
    for pred in graph.predecessors(lane):
        for sib in graph.successors(pred):
            if sib == lane or any(branch[0] == sib for branch in out):
                continue
            s, lateral = graph.lanes[sib].local_coordinates(position)
            if 0.0 <= s <= graph.lengths[sib] and abs(lateral) <= 0.5 * graph.lanes[sib].width_at(s):
                out.append(_continue(graph, [sib], graph.lengths[sib] - s, length))
    return out


def _continue(graph: LaneGraph, lanes: list[LaneIndex], covered: float, length: float) -> list[LaneIndex]:
    """``lanes`` extended by first successors until ``covered`` (the distance from the vehicle to the end
    of the last lane) reaches ``length`` or a lane has none."""
    while covered < length and graph.successors(lanes[-1]):
        lanes.append(graph.successors(lanes[-1])[0])
        covered += graph.lengths[lanes[-1]]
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
    paths = [follow_route(graph, start, route) for start in starts]
    s0 = min(max(float(graph.lanes[lane].local_coordinates(position)[0]), 0.0), graph.lengths[lane])
    open_end = paths[0][-1][:2] != route[-1][:2]  # the route goes on from another lane
    length = (n_points - 1) * spacing
    branches = (sibling_branches(graph, lane, position, length)
                + fork_branches(graph, paths[0], s0, length, open_end=open_end))
    candidates = [(tuple(lanes), _sample(graph, lanes, position, n_points, spacing)) for lanes in paths + branches]
    # A lane-change option must follow the route as far as the current lane's line does.
    own_len = len(candidates[0][1])
    kept = ([candidates[0]] + [c for c in candidates[1:len(paths)] if len(c[1]) >= own_len]
            + candidates[len(paths):])
    # Of near-duplicates the longer line is kept, in the place of the first: a path that ends at a fork
    # gives way to its first branch.
    merged: list[tuple[tuple[LaneIndex, ...], np.ndarray]] = []
    for lanes, line in kept:
        for j, (_, other) in enumerate(merged):
            if max_point_distance(line, other, min(len(line), len(other))) < merge_distance:
                if len(line) > len(other):
                    merged[j] = (lanes, line)
                break
        else:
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


def _sample(graph: LaneGraph, lanes: list[LaneIndex], position: np.ndarray, n_points: int,
            spacing: float) -> np.ndarray:
    """``(K, 4)`` points of the lane path from the projection of ``position`` on its first lane."""
    path = graph.path(lanes)
    start = lanes[0]
    s0 = min(max(float(graph.lanes[start].local_coordinates(position)[0]), 0.0), graph.lengths[start])
    pts, headings, _ = path.sample_poses(s0, n_points, spacing)
    return np.column_stack([pts, np.cos(headings), np.sin(headings)])
