"""Trajectory tracking: a PID speed controller and pure pursuit on an aim point, vectorised.

One function, :func:`track`, turns planned trajectories (world frame, 0.1 s spacing, starting one step
after the vehicle's current state) into acceleration and steering commands for the bicycle model of
:mod:`rift_env.sim.kinematics`. The same function drives CBVs in closed loop and in forward simulation.

* Speed: the reference is the mean speed over the first ``speed_horizon_s`` of the trajectory (its
  path length over that time, or the mean norm of its velocity channels when given); a PID on the
  speed error gives the acceleration, limited to ``+-max_acceleration`` and never reversing the
  vehicle (``a >= -v / dt``).
* Steering: the aim point lies on the trajectory polyline at ``clip(0.5 v + 2.5, 5, 8)`` m of path
  length from the vehicle. Pure pursuit asks for the circle through the vehicle's centre, tangent to
  its velocity (heading + slip angle beta), through the aim point. With bearing ``u`` of the aim point
  in the vehicle frame and distance ``l_a``, the bicycle model's path curvature ``2 sin(beta) / L``
  equals the pursuit curvature ``2 sin(u - beta) / l_a`` for ``beta = atan2(k sin u, 1 + k cos u)``,
  ``k = L / l_a``; the steering angle is ``arctan(2 tan beta)``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from rift_env.sim.kinematics import VEHICLE_LENGTH


@dataclass(frozen=True)
class TrackingGains:
    """Gains and limits of the tracking controller."""

    speed_kp: float = 2.0
    """Proportional gain on the speed error [1/s]."""
    speed_ki: float = 0.3
    """Integral gain [1/s2]."""
    speed_kd: float = 0.0
    """Derivative gain [-]."""
    integral_limit: float = 3.0
    """Anti-windup bound on the integrated speed error [m]."""
    integral_band: float = 1.0
    """The speed error is integrated only while below this [m/s] (conditional anti-windup)."""
    speed_horizon_s: float = 1.0
    """The speed reference is the trajectory's mean speed over this first segment [s]."""
    aim_gain: float = 0.5
    """Aim distance = clip(aim_gain * v + aim_offset, aim_min, aim_max) [s] ..."""
    aim_offset: float = 2.5
    """[m]"""
    aim_min: float = 5.0
    """[m]"""
    aim_max: float = 8.0
    """[m]"""
    max_acceleration: float = 5.0
    """|acceleration| limit [m/s2]."""
    max_steering: float = np.pi / 4
    """|steering| limit [rad]."""


@dataclass
class TrackingState:
    """PID memory of the speed loop, one entry per tracked vehicle."""

    integral: np.ndarray = field(default_factory=lambda: np.zeros(0))
    """Integrated speed error [m], shape ``(N,)``."""
    previous_error: np.ndarray = field(default_factory=lambda: np.zeros(0))
    """Speed error of the previous step [m/s] (NaN before the first step), shape ``(N,)``."""

    @classmethod
    def zeros(cls, n: int) -> TrackingState:
        return cls(np.zeros(n), np.full(n, np.nan))

    def copy(self) -> TrackingState:
        return TrackingState(self.integral.copy(), self.previous_error.copy())


def speed_reference(trajectory: np.ndarray, origin: np.ndarray, dt: float, horizon_s: float) -> np.ndarray:
    """Mean speed over the first ``horizon_s`` of trajectories.

    Args:
        trajectory: ``(N, T, C)`` world-frame trajectories, ``C`` 2 (x, y) or 6 (x, y, cos, sin, vx, vy).
        origin: ``(N, 2)`` current positions.

    Returns:
        ``(N,)`` reference speeds [m/s].
    """
    k = max(1, min(trajectory.shape[1], int(round(horizon_s / dt))))
    if trajectory.shape[2] >= 6:
        return np.linalg.norm(trajectory[:, :k, 4:6], axis=-1).mean(axis=1)
    pts = np.concatenate([origin[:, None, :], trajectory[:, :k, :2]], axis=1)
    return np.linalg.norm(np.diff(pts, axis=1), axis=-1).sum(axis=1) / (k * dt)


def aim_points(trajectory: np.ndarray, origin: np.ndarray, aim_distance: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Points at path length ``aim_distance`` along the polylines ``[origin, trajectory...]``.

    Beyond the end of a polyline the last segment is extended.

    Returns:
        ``(points (N, 2), valid (N,))``; ``valid`` is False where the polyline has no length.
    """
    pts = np.concatenate([origin[:, None, :], trajectory[:, :, :2]], axis=1)  # [N, T+1, 2]
    seg = np.diff(pts, axis=1)  # [N, T, 2]
    seg_len = np.linalg.norm(seg, axis=-1)  # [N, T]
    cum = np.concatenate([np.zeros((pts.shape[0], 1)), np.cumsum(seg_len, axis=1)], axis=1)  # [N, T+1]
    total = cum[:, -1]
    target = np.minimum(aim_distance, total)
    idx = np.clip((cum < target[:, None]).sum(axis=1) - 1, 0, seg.shape[1] - 1)  # segment holding target
    rows = np.arange(pts.shape[0])
    frac = np.where(seg_len[rows, idx] > 1e-9, (target - cum[rows, idx]) / np.maximum(seg_len[rows, idx], 1e-9), 0.0)
    point = pts[rows, idx] + frac[:, None] * seg[rows, idx]
    # Extend past the end along the last non-degenerate direction.
    overshoot = aim_distance - target
    last_dir = pts[:, -1] - pts[rows, idx]
    norm = np.linalg.norm(last_dir, axis=-1)
    unit = np.where(norm[:, None] > 1e-9, last_dir / np.maximum(norm, 1e-9)[:, None], 0.0)
    point = point + np.where((overshoot > 0)[:, None], overshoot[:, None] * unit, 0.0)
    return point, total > 0.5


def track(x: np.ndarray, y: np.ndarray, heading: np.ndarray, speed: np.ndarray,
          trajectory: np.ndarray, state: TrackingState, dt: float,
          gains: TrackingGains = TrackingGains(), length: float = VEHICLE_LENGTH,
          ) -> tuple[np.ndarray, np.ndarray, TrackingState]:
    """Acceleration and steering commands that follow world-frame trajectories.

    Args:
        x, y, heading, speed: ``(N,)`` current states.
        trajectory: ``(N, T, C)`` planned points in the world frame, point ``t`` at time ``(t + 1) dt``.
        state: PID memory (not modified).
        dt: time step [s].

    Returns:
        ``(acceleration (N,), steering (N,), new_state)``.
    """
    origin = np.stack([x, y], axis=-1)
    v_ref = speed_reference(trajectory, origin, dt, gains.speed_horizon_s)
    error = v_ref - speed
    integrating = np.abs(error) < gains.integral_band
    integral = np.where(integrating, state.integral + error * dt, state.integral)
    integral = np.clip(integral, -gains.integral_limit, gains.integral_limit)
    derivative = np.where(np.isnan(state.previous_error), 0.0, (error - np.nan_to_num(state.previous_error)) / dt)
    acc = gains.speed_kp * error + gains.speed_ki * integral + gains.speed_kd * derivative
    acc = np.clip(acc, -gains.max_acceleration, gains.max_acceleration)
    acc = np.maximum(acc, -np.maximum(speed, 0.0) / dt)  # brake to a stop, never reverse

    aim_distance = np.clip(gains.aim_gain * np.maximum(speed, 0.0) + gains.aim_offset, gains.aim_min, gains.aim_max)
    aim, valid = aim_points(trajectory, origin, aim_distance)
    rel = aim - origin
    dist = np.linalg.norm(rel, axis=-1)
    bearing = np.arctan2(rel[:, 1], rel[:, 0]) - heading
    k = length / np.maximum(dist, 1e-6)
    beta = np.arctan2(k * np.sin(bearing), 1.0 + k * np.cos(bearing))
    steering = np.arctan(2.0 * np.tan(np.clip(beta, -np.pi / 2 + 1e-3, np.pi / 2 - 1e-3)))
    steering = np.where(valid & (dist > 1e-6), steering, 0.0)
    steering = np.clip(steering, -gains.max_steering, gains.max_steering)
    return acc, steering, TrackingState(integral, error)
