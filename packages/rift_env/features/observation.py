"""Vehicle-centric observations (SPEC section 5): fixed-size arrays with masks, Pluto-style.

All quantities are in the observed vehicle's frame (origin at its centre, x along its heading):
metres, m/s, radians. Masks are ``float32`` 0/1 arrays so that the whole observation is a
:class:`gymnasium.spaces.Dict` of finite :class:`~gymnasium.spaces.Box` spaces usable by
Stable-Baselines3's ``MultiInputPolicy``.

========================== ====================== ==================================================
key                        shape                  content
========================== ====================== ==================================================
``agent_history``          ``(A, T, 8)``          x, y, cos, sin, vx, vy, length, width per frame;
                                                  row 0 is the observed vehicle, then neighbours
                                                  within ``neighbour_radius`` by distance
``agent_history_mask``     ``(A, T)``             1 where a frame exists
``agent_mask``             ``(A,)``               1 for a real agent row
``agent_category``         ``(A,)``               0 AV, 1 BV, 2 CBV (0 where padded)
``current_state``          ``(4,)``               speed, longitudinal acceleration, steering angle,
                                                  yaw rate of the observed vehicle
``map``                    ``(P, K, 7)``          lane centre-line segments: x, y, cos, sin of the
                                                  direction, lane width, on-route flag, speed limit
``map_mask``               ``(P,)``               1 for a real segment
``reference_lines``        ``(R, N, 4)``          x, y, cos, sin (section 3)
``reference_lines_mask``   ``(R,)``               1 for a real line
``reference_line_points_mask`` ``(R, N)``         1 for a real point
========================== ====================== ==================================================

``A = max_agents``, ``T = history_frames``, ``P = max_polylines``, ``K = polyline_points``,
``R = max_reference_lines``, ``N = reference_line_points``.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field
from functools import lru_cache
from typing import TYPE_CHECKING, cast

import numpy as np
from gymnasium import spaces
from highway_env.road.road import LaneIndex

from rift_env.config import TRAJECTORY_POSITION_BOUND, EnvConfig
from rift_env.features.layout import layout_space, with_active
from rift_env.road.geometry import lane_headings, lane_positions
from rift_env.road.lane_graph import LaneGraph
from rift_env.road.reference_lines import ReferenceLines
from rift_env.sim.geometry import to_frame
from rift_env.sim.kernels import agent_history_rows, segment_distances

AGENT_CHANNELS = 8
MAP_CHANNELS = 7
CATEGORY = {"av": 0, "bv": 1, "cbv": 2}
POSITION_BOUND = 1000.0  # [m] bound of every frame-relative coordinate
SPEED_BOUND = 100.0  # [m/s]
CANDIDATE_BOUND = TRAJECTORY_POSITION_BOUND  # [m] bound of candidate points (the trajectory action's bound)


def flatten_layout(arrays: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The "flat" layout: every array flattened to one dimension (row-major)."""
    return {k: v.reshape(-1) for k, v in arrays.items()}


def space_copy(space: spaces.Space) -> spaces.Space:
    """A space equal to ``space`` with its own random generator (unseeded), sharing the bounds arrays
    (read-only in the spaces of this module)."""
    if isinstance(space, spaces.Dict):
        return spaces.Dict({k: space_copy(s) for k, s in space.spaces.items()})
    out = copy.copy(space)
    out._np_random = None  # type: ignore[assignment]  # gymnasium seeds a generator of None on first use
    return out


def _space_key(cfg: EnvConfig) -> tuple:
    """The settings an agent's observation space depends on."""
    return (cfg.observation, cfg.action.action_type, cfg.num_candidates, cfg.action.trajectory_length, cfg.agent_ids)


@lru_cache(maxsize=64)
def _spaces_of(key: tuple) -> tuple[spaces.Dict, spaces.Space]:
    """The nested space and the layout's space of the settings ``key`` (:func:`_space_key`), built once:
    gymnasium's ``Box`` formats its bounds into strings when it is made, which took most of an env's
    construction. Their bounds are made read-only; callers get :func:`space_copy` copies."""
    observation, action_type, num_candidates, trajectory_length, agent_ids = key
    nested = _nested_space(observation)
    if action_type == "candidates":
        nested = spaces.Dict({**nested.spaces,
                              "candidates": spaces.Box(-CANDIDATE_BOUND, CANDIDATE_BOUND,
                                                       (num_candidates, trajectory_length, 2), np.float32),
                              "candidates_mask": spaces.Box(0.0, 1.0, (num_candidates,), np.float32)})
    if agent_ids == "slots":
        nested = with_active(nested)
    laid_out = layout_space(observation.observation_layout, nested)
    parts = [*nested.spaces.values(), *(laid_out.spaces.values() if isinstance(laid_out, spaces.Dict) else [laid_out])]
    for box in cast("list[spaces.Box]", parts):
        box.low.setflags(write=False)
        box.high.setflags(write=False)
    return nested, laid_out


def agent_nested_space(cfg: EnvConfig) -> spaces.Dict:
    """An agent's observation space in the "nested" layout: :func:`nested_observation_space`, with
    ``action_type="candidates"`` also ``candidates`` ``(G, T, 2)`` (x, y of each candidate in the CBV
    frame) and ``candidates_mask`` ``(G,)``, and with ``agent_ids="slots"`` the ``active`` flag. A new
    space object on every call (bounds shared, read-only)."""
    return cast(spaces.Dict, space_copy(_spaces_of(_space_key(cfg))[0]))


def observation_space(cfg: EnvConfig) -> spaces.Space:
    """An agent's observation space for a config, in its ``observation_layout``
    (:mod:`rift_env.features.layout`). A new space object on every call, with its own random generator
    (bounds shared, read-only)."""
    return space_copy(_spaces_of(_space_key(cfg))[1])


def nested_observation_space(cfg: EnvConfig) -> spaces.Dict:
    """The observation space in the "nested" layout of SPEC section 5."""
    return _nested_space(cfg.observation)


def _nested_space(obs) -> spaces.Dict:
    a, t, p, k = obs.max_agents, obs.history_frames, obs.max_polylines, obs.polyline_points
    r, n = obs.max_reference_lines, obs.reference_line_points
    f32 = np.float32

    def box(low, high, shape):
        return spaces.Box(np.full(shape, low, f32), np.full(shape, high, f32), dtype=f32)

    agent_low = np.array([-POSITION_BOUND, -POSITION_BOUND, -1, -1, -SPEED_BOUND, -SPEED_BOUND, 0, 0], f32)
    agent_high = np.array([POSITION_BOUND, POSITION_BOUND, 1, 1, SPEED_BOUND, SPEED_BOUND, 50, 50], f32)
    map_low = np.array([-POSITION_BOUND, -POSITION_BOUND, -1, -1, 0, 0, 0], f32)
    map_high = np.array([POSITION_BOUND, POSITION_BOUND, 1, 1, 50, 1, SPEED_BOUND], f32)
    ref_low = np.array([-POSITION_BOUND, -POSITION_BOUND, -1, -1], f32)
    ref_high = np.array([POSITION_BOUND, POSITION_BOUND, 1, 1], f32)
    return spaces.Dict({
        "agent_history": spaces.Box(np.broadcast_to(agent_low, (a, t, AGENT_CHANNELS)).copy(),
                                    np.broadcast_to(agent_high, (a, t, AGENT_CHANNELS)).copy(), dtype=f32),
        "agent_history_mask": box(0, 1, (a, t)),
        "agent_mask": box(0, 1, (a,)),
        "agent_category": box(0, 2, (a,)),
        "current_state": spaces.Box(np.array([-SPEED_BOUND, -50, -np.pi / 2, -20], f32),
                                    np.array([SPEED_BOUND, 50, np.pi / 2, 20], f32), dtype=f32),
        "map": spaces.Box(np.broadcast_to(map_low, (p, k, MAP_CHANNELS)).copy(),
                          np.broadcast_to(map_high, (p, k, MAP_CHANNELS)).copy(), dtype=f32),
        "map_mask": box(0, 1, (p,)),
        "reference_lines": spaces.Box(np.broadcast_to(ref_low, (r, n, 4)).copy(),
                                      np.broadcast_to(ref_high, (r, n, 4)).copy(), dtype=f32),
        "reference_lines_mask": box(0, 1, (r,)),
        "reference_line_points_mask": box(0, 1, (r, n)),
    })


@dataclass(frozen=True)
class MapPolylines:
    """Every lane cut into segments of at most ``polyline_length`` m with ``K`` points each (world frame).

    Attributes:
        points: ``(P, K, 2)``; headings: ``(P, K)``; widths, speed_limits: ``(P,)``;
        lanes: the lane of each segment.
    """

    points: np.ndarray
    headings: np.ndarray
    widths: np.ndarray
    speed_limits: np.ndarray
    lanes: tuple[LaneIndex, ...]
    if TYPE_CHECKING:  # set by __post_init__ (not dataclass fields at run time)
        _centres: np.ndarray = field(init=False)
        _radii: np.ndarray = field(init=False)

    @classmethod
    def build(cls, graph: LaneGraph, segment_length: float, n_points: int) -> MapPolylines:
        """The segments of every lane of ``graph``, at most ``segment_length`` m long with ``n_points``
        points each."""
        points, headings, widths, limits, lanes = [], [], [], [], []
        for idx in graph.lane_indices:
            lane = graph.lanes[idx]
            n_seg = max(1, int(np.ceil(lane.length / segment_length - 1e-9)))
            edges = np.linspace(0.0, lane.length, n_seg + 1)
            for a, b in zip(edges[:-1], edges[1:], strict=True):
                s = np.linspace(a, b, n_points)
                points.append(lane_positions(lane, s))
                headings.append(lane_headings(lane, s))
                widths.append(lane.width_at(a))
                limits.append(lane.speed_limit)
                lanes.append(idx)
        return cls(np.stack(points), np.stack(headings), np.array(widths), np.array(limits), tuple(lanes))

    def __post_init__(self) -> None:
        # bounding circles of the segments, to skip the far ones in :meth:`near`
        centres = 0.5 * (self.points.min(axis=1) + self.points.max(axis=1))
        object.__setattr__(self, "_centres", centres)
        object.__setattr__(self, "_radii", np.linalg.norm(self.points - centres[:, None], axis=-1).max(axis=1))

    def near(self, origin: np.ndarray, radius: float, limit: int) -> np.ndarray:
        """Indices of the segments with a point within ``radius`` [m] of ``origin``, nearest point first
        (ties in segment order), at most ``limit``."""
        # nearest-point distance of every segment whose bounding circle is within reach (inf: farther)
        d_poly = segment_distances(self.points, self._centres, self._radii,
                                   np.asarray(origin, dtype=np.float64), float(radius))
        near = np.flatnonzero(d_poly <= radius)
        return near[np.argsort(d_poly[near], kind="stable")][:limit]


def observe(world, vehicle_id: int, lines: ReferenceLines, polylines: MapPolylines) -> dict[str, np.ndarray]:
    """The observation of one vehicle (a CBV, or the AV for ``av_policy``).

    Args:
        world: the :class:`~rift_env.sim.world.World`.
        vehicle_id: the observed vehicle.
        lines: its reference lines (world frame).
        polylines: the scenario's map segments.

    Returns:
        A dict matching :func:`nested_observation_space` (the envs flatten it for the "flat" layout).
    """
    cfg: EnvConfig = world.config
    obs_cfg = cfg.observation
    ego = world.vehicle(vehicle_id)
    origin, h0 = ego.position.copy(), float(ego.heading)
    a_max, t_max = obs_cfg.max_agents, obs_cfg.history_frames

    # --- agents -------------------------------------------------------------------------------
    others = [v for v in world.road.vehicles if v is not ego]
    if others:
        delta = np.array([v.position for v in others], dtype=np.float64) - origin
        dists = np.sqrt(delta[:, 0] * delta[:, 0] + delta[:, 1] * delta[:, 1])  # = np.linalg.norm per row
    else:
        dists = np.zeros(0)
    order = np.argsort(dists, kind="stable")
    agents = [ego] + [others[i] for i in order if dists[i] <= obs_cfg.neighbour_radius][: a_max - 1]
    history = np.zeros((a_max, t_max, AGENT_CHANNELS), np.float32)
    history_mask = np.zeros((a_max, t_max), np.float32)
    agent_mask = np.zeros(a_max, np.float32)
    category = np.zeros(a_max, np.float32)
    now = world.step_count
    # every agent's frames in one array: [F, 7] step, x, y, h, v, a, steer, with the row of each
    tracks = [world.history_array(v.vehicle_id) for v in agents]
    frames = np.concatenate(tracks)
    rows = np.repeat(np.arange(len(agents)), [len(track) for track in tracks])
    agent_history_rows(frames, rows, now, t_max, float(origin[0]), float(origin[1]), h0, float(np.cos(h0)),
                       float(np.sin(h0)), np.array([v.LENGTH for v in agents], dtype=np.float64),
                       np.array([v.WIDTH for v in agents], dtype=np.float64), history, history_mask)
    agent_mask[:len(agents)] = 1.0
    category[:len(agents)] = [CATEGORY[v.role] for v in agents]

    # --- current state ------------------------------------------------------------------------
    frames = world.history[vehicle_id]
    yaw_rate = (frames[-1][3] - frames[-2][3]) / cfg.episode.dt if len(frames) > 1 else 0.0
    current = np.array([ego.speed, ego.action["acceleration"], ego.action["steering"], yaw_rate], np.float32)

    # --- map ----------------------------------------------------------------------------------
    p_max, k = obs_cfg.max_polylines, obs_cfg.polyline_points
    near = polylines.near(origin, obs_cfg.map_radius, p_max)
    route = set(ego.route)
    map_arr = np.zeros((p_max, k, MAP_CHANNELS), np.float32)
    map_mask = np.zeros(p_max, np.float32)
    if near.size:
        rel_h = polylines.headings[near] - h0
        map_arr[: near.size, :, 0:2] = to_frame(polylines.points[near], origin, h0)
        map_arr[: near.size, :, 2] = np.cos(rel_h)
        map_arr[: near.size, :, 3] = np.sin(rel_h)
        map_arr[: near.size, :, 4] = polylines.widths[near, None]
        map_arr[: near.size, :, 5] = np.array([polylines.lanes[i] in route for i in near], np.float32)[:, None]
        map_arr[: near.size, :, 6] = polylines.speed_limits[near, None]
        map_mask[: near.size] = 1.0

    # --- reference lines ----------------------------------------------------------------------
    ref = np.zeros(lines.points.shape, np.float32)
    valid = lines.point_mask
    ref_xy = to_frame(lines.points[..., :2], origin, h0)
    ref_h = np.arctan2(lines.points[..., 3], lines.points[..., 2]) - h0
    ref[..., 0:2] = ref_xy
    ref[..., 2] = np.cos(ref_h)
    ref[..., 3] = np.sin(ref_h)
    ref[~valid] = 0.0
    clip = np.float32(POSITION_BOUND)  # never reached on the scenarios' maps; keeps the space's promise
    out = {
        "agent_history": np.clip(history, -clip, clip),
        "agent_history_mask": history_mask,
        "agent_mask": agent_mask,
        "agent_category": category,
        "current_state": np.clip(current, [-SPEED_BOUND, -50, -np.pi / 2, -20],
                                 [SPEED_BOUND, 50, np.pi / 2, 20]).astype(np.float32),
        "map": map_arr,
        "map_mask": map_mask,
        "reference_lines": ref,
        "reference_lines_mask": lines.mask.astype(np.float32),
        "reference_line_points_mask": valid.astype(np.float32),
    }
    return out
