"""Vehicle geometry, each piece written once: the angle wrap, the vehicle-frame transform and the
oriented-box overlap test.

The simulator (both traffic backends), the forward simulation, the observations and the metrics all
use these. Where compiled loops need a piece it is a numba kernel on scalars (``cache=True``), and the
numpy function for arrays calls that kernel, so both give the same bits.

**Angle wrap.** :func:`wrap_to_pi` (kernel) and :func:`wrap_angle` (arrays) map an angle to
``[-pi, pi)`` as highway-env's ``utils.wrap_to_pi`` does: ``((x + pi) mod 2 pi) - pi``, with the
floored modulo of Python (the result takes the divisor's sign).

**Frame transform.** A vehicle frame has its origin at the vehicle's centre and its x axis along the
heading ``psi``. :func:`to_frame` maps world points into it, ``p' = R(-psi) (p - o)``;
:func:`from_frame` maps frame points back, ``p = R(psi) p' + o``; :func:`rotate` turns direction and
velocity vectors by ``psi`` (``R(psi)``, no origin). Written as explicit products and sums (not a
matrix product, whose rounding depends on the BLAS kernel of the machine).

**Oriented boxes.** A box is ``(x, y, heading, length, width)`` [m, m, rad, m, m]: the centre of the
rectangle and the heading of its length axis. :func:`boxes_separated` (kernel) and
:func:`boxes_overlap` (arrays of boxes ``(..., 5)``) are the separating-axis test on the four edge
normals of the two boxes: the boxes are separated iff, on one of those axes, the distance between the
projections of the centres exceeds the sum of the projected half extents.

*Touching rule*: boxes are closed sets, so **touching boxes overlap** (a shared point of the outlines
is enough; equality of the distance and the summed half extents is not a separation). This is
highway-env's rule (``utils.are_polygons_intersecting`` separates only on a positive interval
distance) and shapely's ``intersects``. It decides vehicle collisions of both traffic backends, the
forward simulation's collision test, and, in :mod:`rift_env.metrics.interaction`, where 2D-TTC and ACT
are 0.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numpy.typing import ArrayLike

BOX_FIELDS = ("x", "y", "heading", "length", "width")


# --- angle wrap -------------------------------------------------------------------------------------
@numba.njit(cache=True, inline="always")
def wrap_to_pi(x: float) -> float:
    """``x`` [rad] wrapped to ``[-pi, pi)`` (highway-env's ``utils.wrap_to_pi``); a compiled kernel."""
    return ((x + math.pi) % (2.0 * math.pi)) - math.pi


@numba.vectorize(["float64(float64)"], cache=True)
def _wrap_ufunc(x: float) -> float:
    return wrap_to_pi(x)


def wrap_angle(x: ArrayLike) -> np.ndarray:
    """Angles [rad] wrapped to ``[-pi, pi)``, elementwise (:func:`wrap_to_pi`); a float64 array (0-d
    for a scalar)."""
    return np.asarray(_wrap_ufunc(np.asarray(x, dtype=np.float64)))


# --- frame transform --------------------------------------------------------------------------------
@numba.njit(cache=True)
def _to_frame_rows(xy, ox, oy, c, s):
    out = np.empty_like(xy)
    for n in range(xy.shape[0]):
        dx, dy = xy[n, 0] - ox, xy[n, 1] - oy
        out[n, 0] = c * dx + s * dy
        out[n, 1] = (-s) * dx + c * dy
    return out


def to_frame(xy: ArrayLike, origin: ArrayLike, heading: float) -> np.ndarray:
    """World points ``(..., 2)`` [m] in the frame at ``origin`` ``(2,)`` [m] with its x axis along
    ``heading`` [rad]: ``R(-heading) (xy - origin)``, ``(c dx + s dy, -s dx + c dy)`` per point (one
    compiled pass; ``c``, ``s`` numpy's cosine and sine of ``heading``)."""
    xy = np.asarray(xy, dtype=np.float64)
    origin = np.asarray(origin, dtype=np.float64)
    c, s = np.cos(heading), np.sin(heading)
    if xy.shape[-1:] != (2,) or origin.shape != (2,) or np.ndim(c) != 0:
        d = xy - origin
        return np.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]], axis=-1)
    rows = _to_frame_rows(xy.reshape(-1, 2), float(origin[0]), float(origin[1]), float(c), float(s))
    return rows.reshape(xy.shape)


def rotate(vectors: ArrayLike, heading: float) -> np.ndarray:
    """Vectors ``(..., 2)`` turned by ``heading`` [rad] (``R(heading) v``): frame directions and
    velocities in the world."""
    v = np.asarray(vectors, dtype=np.float64)
    c, s = np.cos(heading), np.sin(heading)
    return np.stack([c * v[..., 0] - s * v[..., 1], s * v[..., 0] + c * v[..., 1]], axis=-1)


def from_frame(xy: ArrayLike, origin: ArrayLike, heading: float) -> np.ndarray:
    """Points ``(..., 2)`` [m] of the frame at ``origin`` with its x axis along ``heading`` in the world:
    ``R(heading) xy + origin`` (the inverse of :func:`to_frame`)."""
    return rotate(xy, heading) + np.asarray(origin, dtype=np.float64)


# --- oriented boxes ---------------------------------------------------------------------------------
@numba.njit(cache=True)
def boxes_separated(x1: float, y1: float, h1: float, l1: float, w1: float,
                    x2: float, y2: float, h2: float, l2: float, w2: float) -> bool:
    """Whether two oriented boxes are separated (module docstring; touching boxes are not); a
    compiled kernel."""
    dx, dy = x2 - x1, y2 - y1
    c1, s1, c2, s2 = math.cos(h1), math.sin(h1), math.cos(h2), math.sin(h2)
    axes = ((c1, s1), (-s1, c1), (c2, s2), (-s2, c2))
    for ax, ay in axes:
        dist = abs(dx * ax + dy * ay)
        reach = (abs(c1 * ax + s1 * ay) * l1 + abs(-s1 * ax + c1 * ay) * w1
                 + abs(c2 * ax + s2 * ay) * l2 + abs(-s2 * ax + c2 * ay) * w2) / 2.0
        if dist > reach:
            return True
    return False


@numba.njit(cache=True)
def _overlap_rows(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    out = np.empty(a.shape[0], dtype=np.bool_)
    for k in range(a.shape[0]):
        out[k] = not boxes_separated(a[k, 0], a[k, 1], a[k, 2], a[k, 3], a[k, 4],
                                     b[k, 0], b[k, 1], b[k, 2], b[k, 3], b[k, 4])
    return out


def check_boxes(name: str, box: ArrayLike) -> np.ndarray:
    """``box`` as a float64 array ``(..., 5)``.

    Raises:
        ValueError: when its last axis is not 5 long.
    """
    box = np.asarray(box, dtype=np.float64)
    if box.ndim < 1 or box.shape[-1] != 5:
        raise ValueError(f"{name} must have shape (..., 5) = (x, y, heading, length, width), got {box.shape}")
    return box


def boxes_overlap(box_a: ArrayLike, box_b: ArrayLike) -> np.ndarray:
    """Whether oriented boxes overlap, touching included (module docstring), elementwise.

    Args:
        box_a: boxes ``(..., 5)`` = (x, y, heading, length, width).
        box_b: boxes ``(..., 5)``, broadcastable with ``box_a``.

    Returns:
        Boolean array of the broadcast leading shape.
    """
    a, b = check_boxes("box_a", box_a), check_boxes("box_b", box_b)
    shape = np.broadcast_shapes(a.shape, b.shape)
    rows = [np.array(np.broadcast_to(x, shape), dtype=np.float64).reshape(-1, 5) for x in (a, b)]  # writable copies
    return _overlap_rows(rows[0], rows[1]).reshape(shape[:-1])


def box_corners(box: ArrayLike) -> np.ndarray:
    """Corners ``(..., 4, 2)`` [m] of boxes ``(..., 5)``, counter-clockwise from front-left."""
    box = check_boxes("box", box)
    c, s = np.cos(box[..., 2]), np.sin(box[..., 2])
    hl, hw = 0.5 * box[..., 3], 0.5 * box[..., 4]
    lx = np.stack([hl, -hl, -hl, hl], axis=-1)
    ly = np.stack([hw, hw, -hw, -hw], axis=-1)
    x = box[..., 0, None] + c[..., None] * lx - s[..., None] * ly
    y = box[..., 1, None] + s[..., None] * lx + c[..., None] * ly
    return np.stack([x, y], axis=-1)
