"""The kinematic bicycle model of highway-env's ``Vehicle.step``: one compiled kernel and its array form.

highway-env integrates, with the *old* speed and heading (explicit Euler)::

    beta     = arctan(tan(delta) / 2)                 # slip angle at the centre
    x       += v cos(psi + beta) dt
    y       += v sin(psi + beta) dt
    psi     += v sin(beta) / (L / 2) dt
    v       += a dt

with the acceleration limited so that ``|v|`` does not grow past ``MAX_SPEED`` (40 m/s), nor below
``MIN_SPEED``. :func:`bicycle_scalar` is that step for one vehicle, compiled (numba); it is the only
implementation: the compiled traffic core, the tracking rollouts and the neighbour forecasts of the
forward simulation call it, and :func:`bicycle_step` (the world's CBVs) applies it to arrays.
"""

from __future__ import annotations

import math
from typing import cast

import numba
import numpy as np
from numpy.typing import ArrayLike

VEHICLE_LENGTH = 5.0  # [m] highway-env Vehicle.LENGTH
VEHICLE_WIDTH = 2.0  # [m] highway-env Vehicle.WIDTH
MAX_SPEED = 40.0  # [m/s] highway-env Vehicle.MAX_SPEED
MIN_SPEED = -40.0  # [m/s] highway-env Vehicle.MIN_SPEED


@numba.njit(cache=True, inline="always")
def limit_acceleration_scalar(v: float, acc: float) -> float:
    """highway-env's ``clip_actions`` speed limiting of the acceleration command of one vehicle."""
    if v > MAX_SPEED:
        return min(acc, MAX_SPEED - v)
    if v < MIN_SPEED:
        return max(acc, MIN_SPEED - v)
    return acc


@numba.njit(cache=True)
def bicycle_scalar(x: float, y: float, h: float, v: float, acc: float, steer: float, dt: float,
                   length: float) -> tuple[float, float, float, float]:
    """One explicit-Euler step of highway-env's ``Vehicle.step`` for one vehicle (module docstring):
    ``(x, y, heading, speed)`` after ``dt`` [s] with ``acc`` [m/s2] and front-wheel angle ``steer``
    [rad]; a compiled kernel."""
    acc = limit_acceleration_scalar(v, acc)
    beta = math.atan(0.5 * math.tan(steer))
    x_new = x + v * math.cos(h + beta) * dt
    y_new = y + v * math.sin(h + beta) * dt
    h_new = h + v * math.sin(beta) / (0.5 * length) * dt
    return x_new, y_new, h_new, v + acc * dt


@numba.njit(cache=True)
def _bicycle_rows(state: np.ndarray, acc: np.ndarray, steer: np.ndarray, length: np.ndarray, dt: float) -> np.ndarray:
    out = np.empty_like(state)
    for k in range(state.shape[0]):
        out[k, 0], out[k, 1], out[k, 2], out[k, 3] = bicycle_scalar(
            state[k, 0], state[k, 1], state[k, 2], state[k, 3], acc[k], steer[k], dt, length[k])
    return out


def limit_acceleration(speed: ArrayLike, acceleration: ArrayLike) -> np.ndarray:
    """highway-env's ``clip_actions`` speed limiting of the acceleration command, elementwise."""
    speed, acceleration = np.asarray(speed, dtype=np.float64), np.asarray(acceleration, dtype=np.float64)
    acceleration = np.where(speed > MAX_SPEED, np.minimum(acceleration, MAX_SPEED - speed), acceleration)
    return np.where(speed < MIN_SPEED, np.maximum(acceleration, MIN_SPEED - speed), acceleration)


def bicycle_step(x: ArrayLike, y: ArrayLike, heading: ArrayLike, speed: ArrayLike,
                 acceleration: ArrayLike, steering: ArrayLike, dt: float,
                 length: float | ArrayLike = VEHICLE_LENGTH
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`bicycle_scalar` elementwise over arrays.

    Args:
        x: centre position x [m], an array of the shape of ``y``, ``heading`` and ``speed``.
        y: centre position y [m].
        heading: heading [rad].
        speed: speed [m/s].
        acceleration: acceleration [m/s2], broadcastable to that shape.
        steering: front-wheel angle [rad], broadcastable to that shape.
        dt: time step [s].
        length: vehicle length [m], broadcastable too.

    Returns:
        ``(x, y, heading, speed)`` after the step, float64 arrays of the broadcast shape.
    """
    arrays = [np.asarray(a, dtype=np.float64) for a in (x, y, heading, speed, acceleration, steering, length)]
    shape = np.broadcast_shapes(*(a.shape for a in arrays))
    flat = [np.array(np.broadcast_to(a, shape), dtype=np.float64).reshape(-1) for a in arrays]  # writable copies
    out = _bicycle_rows(np.stack(flat[:4], axis=-1), flat[4], flat[5], flat[6], float(dt))
    return cast("tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]",
                tuple(out[:, k].reshape(shape) for k in range(4)))
