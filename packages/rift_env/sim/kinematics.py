"""The kinematic bicycle model of highway-env's ``Vehicle.step``, vectorised over vehicles.

highway-env integrates, with the *old* speed and heading (explicit Euler)::

    beta     = arctan(tan(delta) / 2)                 # slip angle at the centre
    x       += v cos(psi + beta) dt
    y       += v sin(psi + beta) dt
    psi     += v sin(beta) / (L / 2) dt
    v       += a dt

with the acceleration limited so that ``|v|`` does not grow past ``MAX_SPEED`` (40 m/s).
:func:`bicycle_step` computes exactly that for arrays of any shape.
"""

from __future__ import annotations

import numpy as np

VEHICLE_LENGTH = 5.0  # [m] highway-env Vehicle.LENGTH
VEHICLE_WIDTH = 2.0  # [m] highway-env Vehicle.WIDTH
MAX_SPEED = 40.0  # [m/s] highway-env Vehicle.MAX_SPEED
MIN_SPEED = -40.0  # [m/s] highway-env Vehicle.MIN_SPEED


def limit_acceleration(speed: np.ndarray, acceleration: np.ndarray) -> np.ndarray:
    """highway-env's ``clip_actions`` speed limiting of the acceleration command."""
    acceleration = np.where(speed > MAX_SPEED, np.minimum(acceleration, MAX_SPEED - speed), acceleration)
    return np.where(speed < MIN_SPEED, np.maximum(acceleration, MIN_SPEED - speed), acceleration)


def bicycle_step(x: np.ndarray, y: np.ndarray, heading: np.ndarray, speed: np.ndarray,
                 acceleration: np.ndarray, steering: np.ndarray, dt: float,
                 length: float | np.ndarray = VEHICLE_LENGTH
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """One explicit-Euler step of highway-env's bicycle model.

    Args:
        x, y: centre position [m]; heading [rad]; speed [m/s]: arrays of one shape.
        acceleration: [m/s2] and steering: front-wheel angle [rad], broadcastable to that shape.
        dt: time step [s].
        length: vehicle length [m].

    Returns:
        ``(x, y, heading, speed)`` after the step.
    """
    acceleration = limit_acceleration(speed, acceleration)
    beta = np.arctan(0.5 * np.tan(steering))
    direction = heading + beta
    x_new = x + speed * np.cos(direction) * dt
    y_new = y + speed * np.sin(direction) * dt
    heading_new = heading + speed * np.sin(beta) / (0.5 * length) * dt
    speed_new = speed + acceleration * dt
    return x_new, y_new, heading_new, speed_new
