"""Interaction metrics between two oriented boxes moving at constant velocity: 2D-TTC and ACT.

A *box* is an array ``(..., 5)`` of ``(x, y, heading, length, width)`` [m, m, rad, m, m] (centre of the
rectangle, heading of its length axis); a *velocity* is ``(..., 2)`` [m/s] in the same world frame.
Every function broadcasts over the leading dimensions, so one call handles the AV against all CBVs of
a step (or all steps of an episode). Box ``a`` is the reference vehicle (the AV); box ``b`` the other
(a CBV). Within the prediction both boxes translate at constant velocity and do not rotate.

Definitions (``H`` = half extent, ``u``/``n`` = the unit longitudinal/lateral axes of box ``a``):

* **Overlap**: the oriented rectangles intersect, touching included (the project's one box test,
  :func:`rift_env.sim.geometry.boxes_overlap`: separating-axis test on the four edge directions, boxes
  as closed sets, the rule that decides the simulator's collisions). Overlapping boxes have
  2D-TTC = ACT = 0.
* **Longitudinal and lateral TTC** (:func:`ttc_components`), in box ``a``'s frame. With
  ``p = c_b - c_a`` and ``v = v_b - v_a`` (relative centre and velocity) and, on axis ``k``,
  ``p_k = p . k``, ``v_k = v . k`` and ``H_k`` = half extent of ``a`` on ``k`` plus half extent of
  ``b``'s rectangle projected on ``k`` (``L_b/2 |cos dpsi| + W_b/2 |sin dpsi|`` on ``u``,
  ``L_b/2 |sin dpsi| + W_b/2 |cos dpsi|`` on ``n``, ``dpsi`` the relative heading), the gap on ``k``
  is ``g_k = |p_k| - H_k`` and its closing speed ``r_k = -sign(p_k) v_k``. The TTC on axis ``k`` is
  ``t_k = g_k / r_k``, defined only when ``g_k > 0`` (separated on that axis), ``r_k > 0`` (closing on
  it) and the projections on the other axis ``j`` overlap at that time,
  ``|p_j + v_j t_k| <= H_j``. Otherwise it is NaN. Because the projected extents do not change
  under translation, the defined ``t_k`` is exactly the first time at which ``a`` touches the
  rectangle that bounds ``b`` in ``a``'s axes, and ``k`` says whether that contact is frontal/rear
  (longitudinal) or at the side (lateral).
* **2D-TTC** (:func:`ttc_2d`) = 0 for overlapping boxes, else ``min(t_lon, t_lat)`` over the defined
  components, capped at ``cap`` (5 s); NaN when neither is defined (not closing, or passing clear
  on the other axis). Limitation: a box ``b`` rotated with respect to ``a`` and so close that its
  bounding rectangle already overlaps ``a``'s projections on both axes without touching ``a`` has no
  2D-TTC (NaN); ACT, which uses the exact distance, covers that case.
* **ACT** (:func:`act`) = ``d / r`` with ``d`` the exact shortest distance between the two rectangles
  (minimum over the 32 vertex-edge pairs) and ``r = -dd/dt`` its closing rate at constant velocity.
  For disjoint convex sets the shortest separation vector ``s`` (from ``a`` to ``b``) is unique, and
  because both sets translate, ``dd/dt = (s / d) . (v_b - v_a)`` exactly. Defined only while
  closing (``r > 0``), capped at ``cap``; 0 for overlapping or touching boxes; NaN otherwise.
"""

from __future__ import annotations

import numpy as np

from rift_env.sim.geometry import box_corners, boxes_overlap
from rift_env.sim.geometry import check_boxes as _check_box
from rift_env.sim.kernels import outline_separation

__all__ = ["TTC_CAP", "act", "box_corners", "box_distance", "box_separation", "boxes_overlap", "make_box",
           "ttc_2d", "ttc_components", "velocity"]

TTC_CAP = 5.0
"""[s] 2D-TTC and ACT are capped at this value."""
_EPS = 1e-9


def make_box(center: np.ndarray, heading: np.ndarray, length: np.ndarray, width: np.ndarray) -> np.ndarray:
    """Stack centre ``(..., 2)`` [m], heading ``(...)`` [rad], length and width ``(...)`` [m] into boxes ``(..., 5)``."""
    center = np.asarray(center, dtype=np.float64)
    heading, length, width = (np.asarray(x, dtype=np.float64) for x in (heading, length, width))
    x, y, h, ln, w = np.broadcast_arrays(center[..., 0], center[..., 1], heading, length, width)
    return np.stack([x, y, h, ln, w], axis=-1)


def velocity(speed: np.ndarray, heading: np.ndarray) -> np.ndarray:
    """Velocity vectors ``(..., 2)`` [m/s] of vehicles moving along their heading at ``speed``."""
    speed, heading = np.broadcast_arrays(np.asarray(speed, dtype=np.float64), np.asarray(heading, dtype=np.float64))
    return np.stack([speed * np.cos(heading), speed * np.sin(heading)], axis=-1)


def _check_velocity(name: str, vel: np.ndarray) -> np.ndarray:
    vel = np.asarray(vel, dtype=np.float64)
    if vel.ndim < 1 or vel.shape[-1] != 2:
        raise ValueError(f"{name} must have shape (..., 2) = (vx, vy), got {vel.shape}")
    return vel


def _point_segment(p: np.ndarray, s: np.ndarray, e: np.ndarray) -> np.ndarray:
    """Closest points on segments ``s -> e`` to points ``p`` (broadcast shapes, last axis 2)."""
    d = e - s
    t = np.sum((p - s) * d, axis=-1) / np.maximum(np.sum(d * d, axis=-1), _EPS)
    return s + np.clip(t, 0.0, 1.0)[..., None] * d


def box_separation(box_a: np.ndarray, box_b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Shortest distance between the outlines of two boxes and the vector that realises it.

    Exact for rectangles: the minimum over the 16 pairs (vertex of ``a``, edge of ``b``) and the 16
    pairs (vertex of ``b``, edge of ``a``).

    Args:
        box_a: boxes ``(..., 5)``.
        box_b: boxes ``(..., 5)``, broadcastable with ``box_a``.

    Returns:
        ``(distance (...), separation (..., 2))``: distance [m] between the outlines and the vector
        from the closest point of ``a`` to the closest point of ``b`` [m]. For overlapping boxes the
        outline distance is 0 (crossing edges) or the gap to the enclosing outline (containment); use
        :func:`boxes_overlap` (or :func:`box_distance`) to tell.
    """
    ca, cb = box_corners(box_a), box_corners(box_b)
    ca, cb = np.broadcast_arrays(ca, cb)
    lead = ca.shape[:-2]
    if np.all(np.isfinite(ca)) and np.all(np.isfinite(cb)):  # one compiled pass, the same floats
        # (copies: the broadcast views are read-only)
        dist, sep = outline_separation(np.array(ca.reshape(-1, 4, 2)), np.array(cb.reshape(-1, 4, 2)), _EPS)
        return dist.reshape(lead), sep.reshape(*lead, 2)
    # vertices of a (..., 4, 1, 2) against edges of b (..., 1, 4, 2): separation = q_b - p_a
    qa_b = _point_segment(ca[..., :, None, :], cb[..., None, :, :], np.roll(cb, -1, axis=-2)[..., None, :, :])
    sep_ab = (qa_b - ca[..., :, None, :]).reshape(*lead, 16, 2)
    qb_a = _point_segment(cb[..., :, None, :], ca[..., None, :, :], np.roll(ca, -1, axis=-2)[..., None, :, :])
    sep_ba = (cb[..., :, None, :] - qb_a).reshape(*lead, 16, 2)
    seps = np.concatenate([sep_ab, sep_ba], axis=-2)  # (..., 32, 2)
    dist = np.linalg.norm(seps, axis=-1)
    k = np.argmin(dist, axis=-1)
    best = np.take_along_axis(seps, k[..., None, None], axis=-2)[..., 0, :]
    return np.take_along_axis(dist, k[..., None], axis=-1)[..., 0], best


def box_distance(box_a: np.ndarray, box_b: np.ndarray) -> np.ndarray:
    """Shortest distance [m] between two boxes ``(..., 5)``; 0 where they overlap."""
    dist, _ = box_separation(box_a, box_b)
    return np.where(boxes_overlap(box_a, box_b), 0.0, dist)


def ttc_components(box_a: np.ndarray, velocity_a: np.ndarray, box_b: np.ndarray,
                   velocity_b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Longitudinal and lateral time to collision in box ``a``'s frame (module docstring), uncapped.

    Args:
        box_a: reference boxes ``(..., 5)`` (the AV).
        velocity_a: their velocities ``(..., 2)`` [m/s].
        box_b: other boxes ``(..., 5)`` (CBVs).
        velocity_b: their velocities ``(..., 2)`` [m/s].

    Returns:
        ``(t_lon, t_lat)`` [s], arrays of the broadcast leading shape, NaN where undefined (already
        overlapping on that axis, not closing on it, or clear of each other on the other axis when
        the gap would close). Overlap of the boxes themselves is not checked here.
    """
    box_a, box_b = _check_box("box_a", box_a), _check_box("box_b", box_b)
    velocity_a, velocity_b = _check_velocity("velocity_a", velocity_a), _check_velocity("velocity_b", velocity_b)
    ha = box_a[..., 2]
    u = np.stack([np.cos(ha), np.sin(ha)], axis=-1)
    n = np.stack([-np.sin(ha), np.cos(ha)], axis=-1)
    p = box_b[..., :2] - box_a[..., :2]
    v = velocity_b - velocity_a
    dpsi = box_b[..., 2] - ha
    cd, sd = np.abs(np.cos(dpsi)), np.abs(np.sin(dpsi))
    h_lon = 0.5 * box_a[..., 3] + 0.5 * box_b[..., 3] * cd + 0.5 * box_b[..., 4] * sd
    h_lat = 0.5 * box_a[..., 4] + 0.5 * box_b[..., 3] * sd + 0.5 * box_b[..., 4] * cd
    p_lon, p_lat = np.sum(p * u, axis=-1), np.sum(p * n, axis=-1)
    v_lon, v_lat = np.sum(v * u, axis=-1), np.sum(v * n, axis=-1)

    def axis_ttc(p_k, v_k, h_k, p_j, v_j, h_j):
        gap = np.abs(p_k) - h_k
        rate = -np.sign(p_k) * v_k
        ok = (gap > 0.0) & (rate > _EPS)
        t = np.where(ok, gap / np.where(ok, rate, 1.0), np.nan)
        other = np.abs(p_j + v_j * np.where(ok, t, 0.0))
        return np.where(ok & (other <= h_j + _EPS), t, np.nan)

    t_lon = axis_ttc(p_lon, v_lon, h_lon, p_lat, v_lat, h_lat)
    t_lat = axis_ttc(p_lat, v_lat, h_lat, p_lon, v_lon, h_lon)
    return t_lon, t_lat


def ttc_2d(box_a: np.ndarray, velocity_a: np.ndarray, box_b: np.ndarray, velocity_b: np.ndarray,
           cap: float = TTC_CAP) -> np.ndarray:
    """2D time to collision: the smaller of the longitudinal and lateral TTC (module docstring).

    Args:
        box_a: reference boxes ``(..., 5)`` = (x, y, heading, length, width) (the AV).
        velocity_a: their velocities ``(..., 2)`` [m/s].
        box_b: other boxes ``(..., 5)`` (CBVs).
        velocity_b: their velocities ``(..., 2)`` [m/s].
        cap: upper bound of the result [s].

    Returns:
        2D-TTC [s] of the broadcast leading shape: 0 where the boxes overlap, ``min(t_lon, t_lat, cap)``
        where a component is defined, NaN where neither is (not on a collision course).
    """
    t_lon, t_lat = ttc_components(box_a, velocity_a, box_b, velocity_b)
    ttc = np.minimum(np.fmin(t_lon, t_lat), cap)
    return np.where(boxes_overlap(box_a, box_b), 0.0, ttc)


def act(box_a: np.ndarray, velocity_a: np.ndarray, box_b: np.ndarray, velocity_b: np.ndarray,
        cap: float = TTC_CAP) -> np.ndarray:
    """Anticipated collision time: shortest box distance over its closing rate (module docstring).

    Args:
        box_a: reference boxes ``(..., 5)`` = (x, y, heading, length, width) (the AV).
        velocity_a: their velocities ``(..., 2)`` [m/s].
        box_b: other boxes ``(..., 5)`` (CBVs).
        velocity_b: their velocities ``(..., 2)`` [m/s].
        cap: upper bound of the result [s].

    Returns:
        ACT [s] of the broadcast leading shape: 0 where the boxes overlap or touch,
        ``min(d / r, cap)`` where the distance ``d`` closes at rate ``r > 0``, NaN where it does not.
    """
    box_a, box_b = _check_box("box_a", box_a), _check_box("box_b", box_b)
    velocity_a, velocity_b = _check_velocity("velocity_a", velocity_a), _check_velocity("velocity_b", velocity_b)
    dist, sep = box_separation(box_a, box_b)
    direction = sep / np.maximum(dist, _EPS)[..., None]
    rate = -np.sum(direction * (velocity_b - velocity_a), axis=-1)
    closing = rate > _EPS
    value = np.where(closing, np.minimum(dist / np.where(closing, rate, 1.0), cap), np.nan)
    contact = boxes_overlap(box_a, box_b) | (dist <= 1e-9)
    return np.where(contact, 0.0, value)
