"""What a CBV step means for the AV: the numbers behind the adversarial CBV rewards (numpy only).

The adversarial baselines (``rift_agents.adversarial``: PPO with an adversarial reward, FPPO-RS and
FREA) reward a CBV for closing in on the AV and for hitting it, and judge the AV's *feasibility*
from its surroundings. Per CBV step the collection records an :class:`AVContext` from the world before
and after the step:

* ``features`` / ``next_features``: :func:`av_features`, a fixed-size vector of the AV's situation
  (its own speed, acceleration and steering; the CBV of the step, then the ``NEIGHBOURS`` nearest other
  vehicles within ``RADIUS`` of the AV, each as presence, position and heading in the AV's frame,
  velocity relative to the AV in that frame, and the box gap to the AV), scaled to order one;
* ``distance`` / ``next_distance``: the CBV's centre distance to the AV [m] (``inf`` once it has left);
* ``collision``: the CBV's box touched the AV's in this step;
* ``gap`` / ``next_gap``: the AV's smallest box gap to any other vehicle [m], at most ``RADIUS``
  (the constraint of the AV's feasibility value).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rift_env.metrics.interaction import box_distance, make_box
from rift_env.sim.world import AV_ID, World

NEIGHBOURS = 4
"""Other vehicles in :func:`av_features` besides the CBV of the step."""
RADIUS = 50.0
"""[m] vehicles farther from the AV are left out; gaps are capped here; positions are scaled by it."""
SPEED_SCALE = 20.0
"""[m/s] speeds are divided by this."""
ACCELERATION_SCALE = 5.0
"""[m/s2] the AV's acceleration is divided by this."""
SLOT_WIDTH = 8
"""Numbers per vehicle slot: present, x, y, cos, sin of the relative heading, vx, vy, gap."""
FEATURE_SIZE = 3 + (1 + NEIGHBOURS) * SLOT_WIDTH
"""Length of :func:`av_features`."""


@dataclass(frozen=True)
class AVContext:
    """One CBV step seen from the AV (module docstring)."""

    features: np.ndarray
    next_features: np.ndarray
    distance: float
    next_distance: float
    collision: bool
    gap: float
    next_gap: float


def _boxes(vehicles) -> np.ndarray:
    return make_box(np.array([v.position for v in vehicles], dtype=np.float64).reshape(-1, 2),
                    np.array([v.heading for v in vehicles], dtype=np.float64),
                    np.array([v.LENGTH for v in vehicles], dtype=np.float64),
                    np.array([v.WIDTH for v in vehicles], dtype=np.float64))


@dataclass(frozen=True)
class AVScene:
    """The other vehicles of one moment as the AV sees them (:func:`av_scene`), computed once and read
    for every CBV of the step.

    Attributes:
        own: ``(3,)`` the AV's speed, acceleration and steering, scaled.
        ids: ``(n,)`` vehicle ids of the others on the road (crashed CBVs still observed included).
        distance: ``(n,)`` centre distances to the AV [m].
        gap: ``(n,)`` box gaps to the AV [m] (0 when touching), capped at :data:`RADIUS`.
        slots: ``(n, SLOT_WIDTH)`` each vehicle's slot of :func:`features`.
    """

    own: np.ndarray
    ids: np.ndarray
    distance: np.ndarray
    gap: np.ndarray
    slots: np.ndarray

    def index_of(self, vehicle_id: int | None) -> int | None:
        """The row of ``vehicle_id`` in :attr:`ids` (None for None or a vehicle not in the scene)."""
        if vehicle_id is None:
            return None
        hits = np.flatnonzero(self.ids == vehicle_id)
        return int(hits[0]) if len(hits) else None


def av_scene(world: World) -> AVScene:
    """One vectorised pass over the road: every other vehicle's distance, box gap and slot."""
    av = world.av
    others = [v for v in world.road.vehicles if v.vehicle_id != AV_ID]
    own = np.array([av.speed / SPEED_SCALE, float(av.action["acceleration"]) / ACCELERATION_SCALE,
                    float(av.action["steering"])])
    n = len(others)
    if n == 0:
        empty = np.zeros(0)
        return AVScene(own, np.zeros(0, dtype=np.int64), empty, empty, np.zeros((0, SLOT_WIDTH)))
    ids = np.array([v.vehicle_id for v in others], dtype=np.int64)
    position = np.array([v.position for v in others], dtype=np.float64)
    heading = np.array([v.heading for v in others], dtype=np.float64)
    speed = np.array([v.speed for v in others], dtype=np.float64)
    d = position - np.asarray(av.position, dtype=np.float64)
    distance = np.hypot(d[:, 0], d[:, 1])
    gap = np.full(n, RADIUS)
    near = np.flatnonzero(distance <= RADIUS + 10.0)
    if len(near):
        gap[near] = np.minimum(box_distance(_boxes([av]), _boxes([others[i] for i in near])), RADIUS)
    c, s = np.cos(av.heading), np.sin(av.heading)
    rel_v = speed[:, None] * np.stack([np.cos(heading), np.sin(heading)], axis=1) - av.speed * np.array([c, s])
    dh = heading - av.heading
    slots = np.stack([np.ones(n), (c * d[:, 0] + s * d[:, 1]) / RADIUS, (-s * d[:, 0] + c * d[:, 1]) / RADIUS,
                      np.cos(dh), np.sin(dh), (c * rel_v[:, 0] + s * rel_v[:, 1]) / SPEED_SCALE,
                      (-s * rel_v[:, 0] + c * rel_v[:, 1]) / SPEED_SCALE, gap / RADIUS], axis=1)
    return AVScene(own, ids, distance, gap, slots)


def features(scene: AVScene, cbv_id: int | None) -> np.ndarray:
    """``(FEATURE_SIZE,)`` float32: the AV's situation with the CBV ``cbv_id`` in the first slot (zeros
    when it is not on the road) and the nearest other vehicles within :data:`RADIUS` after it."""
    out = np.zeros(FEATURE_SIZE, dtype=np.float64)
    out[:3] = scene.own
    k = scene.index_of(cbv_id)
    if k is not None:
        out[3:3 + SLOT_WIDTH] = scene.slots[k]
    order = [i for i in np.argsort(scene.distance, kind="stable") if i != k and scene.distance[i] <= RADIUS]
    for j, i in enumerate(order[:NEIGHBOURS]):
        start = 3 + (1 + j) * SLOT_WIDTH
        out[start:start + SLOT_WIDTH] = scene.slots[i]
    return out.astype(np.float32)


def smallest_gap(scene: AVScene) -> float:
    """The AV's smallest box gap to any other vehicle [m], at most :data:`RADIUS`."""
    return float(scene.gap.min()) if len(scene.gap) else RADIUS


def distance_to(scene: AVScene, cbv_id: int) -> float:
    """Centre distance [m] from the vehicle to the AV; ``inf`` when it is not on the road."""
    k = scene.index_of(cbv_id)
    return float("inf") if k is None else float(scene.distance[k])


def touching(scene: AVScene, cbv_id: int) -> bool:
    """Whether the vehicle's box overlaps (or touches) the AV's: the simulator's collision test."""
    k = scene.index_of(cbv_id)
    return k is not None and float(scene.gap[k]) <= 0.0


def av_features(world: World, cbv_id: int | None) -> np.ndarray:
    """:func:`features` of the world as it is now."""
    return features(av_scene(world), cbv_id)


def av_gap(world: World) -> float:
    """:func:`smallest_gap` of the world as it is now."""
    return smallest_gap(av_scene(world))


def cbv_distance(world: World, cbv_id: int) -> float:
    """:func:`distance_to` of the world as it is now."""
    return distance_to(av_scene(world), cbv_id)


def touches_av(world: World, cbv_id: int) -> bool:
    """:func:`touching` of the world as it is now."""
    return touching(av_scene(world), cbv_id)
