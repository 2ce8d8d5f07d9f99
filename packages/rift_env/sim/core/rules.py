"""The road's traffic rules compiled into arrays: junction right of way and destination routes.

:class:`JunctionTables` holds the structure :class:`rift_env.sim.junction.JunctionManager` derives from
the lane graph (its docstring states the rule): the reserved lanes, the first-come-first-served
conflicts (``mutual``), the yield relations with the start of each pair's conflict zone, and for each
major lane the lanes that yield to it. Lists are CSR arrays over lane ids.

:class:`GoalTables` holds, for every goal (exit lane) of a scenario whose background vehicles change
lanes towards destinations (``Scenario.lane_change_goals``), the lanes it is reachable from along
successors and the shortest route (:meth:`LaneGraph.shortest_route`) from each of them to it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rift_env.scenario.base import Scenario
from rift_env.sim.core.lanes import CompiledLanes
from rift_env.sim.junction import JunctionManager


@dataclass(frozen=True)
class JunctionTables:
    """Junction right of way over lane ids.

    Attributes:
        reserved: ``(L,)`` bool: the reserved lanes (``JunctionManager.lanes``).
        mutual_ptr, mutual: the lanes conflicting first-come-first-served with lane ``l``.
        minors_ptr, minors: the lanes that yield to major lane ``l``.
        yields_ptr, yields: the major lanes lane ``l`` yields to, with
        zones: ``(Y, 2)`` where their conflict zone starts: s on the yielding lane, s on the major lane [m].
    """

    reserved: np.ndarray
    mutual_ptr: np.ndarray
    mutual: np.ndarray
    minors_ptr: np.ndarray
    minors: np.ndarray
    yields_ptr: np.ndarray
    yields: np.ndarray
    zones: np.ndarray


def _csr(lists: list[list[int]]) -> tuple[np.ndarray, np.ndarray]:
    ptr = np.zeros(len(lists) + 1, dtype=np.int64)
    ptr[1:] = np.cumsum([len(x) for x in lists])
    return ptr, np.array([v for x in lists for v in x], dtype=np.int64)


def compile_junctions(manager: JunctionManager, lanes: CompiledLanes) -> JunctionTables:
    """The tables of a :class:`JunctionManager`'s structure (its holders and requests are state)."""
    ids, order = lanes.ids, lanes.indices
    reserved = np.array([idx in manager.lanes for idx in order], dtype=np.bool_)
    mutual_ptr, mutual = _csr([sorted(ids[o] for o in manager.mutual.get(idx, ())) for idx in order])
    minors_ptr, minors = _csr([sorted(ids[o] for o in manager.minors.get(idx, ())) for idx in order])
    majors = [sorted(manager.yields.get(idx, ()), key=ids.__getitem__) for idx in order]
    yields_ptr, yields = _csr([[ids[m] for m in ms] for ms in majors])
    zones = np.array([manager._zones[(idx, m)] for idx, ms in zip(order, majors, strict=True) for m in ms],
                     dtype=np.float64).reshape(-1, 2)
    return JunctionTables(reserved, mutual_ptr, mutual, minors_ptr, minors, yields_ptr, yields, zones)


@dataclass(frozen=True)
class GoalTables:
    """Destinations over lane ids.

    Attributes:
        reach: ``(L, L)`` bool: ``reach[g, l]``: goal lane ``g`` is reachable from lane ``l`` along
            successors (``Scenario.goal_lanes``; all False for lanes that are no goal).
        route_ptr: ``(L, L)`` int64: the shortest route from ``l`` to ``g`` is
            ``routes[route_ptr[g, l]:route_ptr[g, l] + route_len[g, l]]`` (``route_len`` 0: none).
        route_len: ``(L, L)`` int64; routes: ``(M,)`` int64 lane ids.
    """

    reach: np.ndarray
    route_ptr: np.ndarray
    route_len: np.ndarray
    routes: np.ndarray


def compile_goals(scenario: Scenario, lanes: CompiledLanes) -> GoalTables:
    """The goal tables of a scenario (empty unless ``scenario.lane_change_goals``)."""
    count = lanes.count
    reach = np.zeros((count, count), dtype=np.bool_)
    route_ptr = np.zeros((count, count), dtype=np.int64)
    route_len = np.zeros((count, count), dtype=np.int64)
    flat: list[int] = []
    if scenario.lane_change_goals:
        for goal in scenario.exit_lanes:
            g = lanes.ids[goal]
            for lane in scenario.goal_lanes(goal):
                k = lanes.ids[lane]
                reach[g, k] = True
                route = scenario.graph.shortest_route(lane, goal)
                if route is not None:
                    route_ptr[g, k], route_len[g, k] = len(flat), len(route.lanes)
                    flat.extend(lanes.ids[x] for x in route.lanes)
    return GoalTables(reach, route_ptr, route_len, np.array(flat, dtype=np.int64))
