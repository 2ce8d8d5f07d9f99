"""Trajectory tracking: a PID speed controller and pure pursuit on an aim point, vectorised.

One function, :func:`track` (compiled in :mod:`rift_env.sim.kernels`), turns planned trajectories (world frame, 0.1 s spacing, starting one step
after the vehicle's current state) into acceleration and steering commands for the bicycle model of
:mod:`rift_env.sim.kinematics`. The same function drives CBVs in closed loop and in forward simulation.

* Speed: the reference is the mean speed over the first ``speed_horizon_s`` of the trajectory (its
  path length over that time, or the mean norm of its velocity channels when given); a PID on the
  speed error (integrating only while the error is below ``integral_band``) gives the acceleration,
  limited to ``+-max_acceleration`` and never reversing the vehicle (``a >= -v / dt``).
* Steering: the aim point lies on the trajectory polyline at ``clip(0.5 v + 2.5, 5, 8)`` m of path
  length from the vehicle. Pure pursuit asks for the circle through the vehicle's centre, tangent to
  its velocity (heading + slip angle beta), through the aim point. With bearing ``u`` of the aim point
  in the vehicle frame and distance ``l_a``, the bicycle model's path curvature ``2 sin(beta) / L``
  equals the pursuit curvature ``2 sin(u - beta) / l_a`` for ``beta = atan2(k sin u, 1 + k cos u)``,
  ``k = L / l_a``; the steering angle is ``arctan(2 tan beta)``. Planned points less than 0.5 m ahead
  of the vehicle (along its heading) are skipped, so that a vehicle ahead of its plan never aims
  backwards; beyond the trajectory's end the last segment is extended; a path shorter than 0.5 m (a
  stop) gives zero steering.
* Forward simulation re-reads a fixed plan from where time has come (``traj[t:]`` at step ``t``); its
  speed reference then starts from the plan's point of the current time, plus ``position_gain`` times
  how far that point lies ahead of the vehicle (negative when the vehicle is ahead of its plan); when
  every planned point is behind the vehicle, it aims straight ahead.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from rift_env.sim.kernels import GAIN_FIELDS, track_batch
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
    position_gain: float = 0.5
    """Re-read plans (forward simulation): speed added per metre the plan's current point lies ahead
    of the vehicle [1/s]; a fresh plan starts at the vehicle, so the closed loop is unaffected."""


@dataclass
class TrackingState:
    """PID memory of the speed loop, one entry per tracked vehicle."""

    integral: np.ndarray = field(default_factory=lambda: np.zeros(0))
    """Integrated speed error [m], shape ``(N,)``."""
    previous_error: np.ndarray = field(default_factory=lambda: np.zeros(0))
    """Speed error of the previous step [m/s] (NaN before the first step), shape ``(N,)``."""

    @classmethod
    def zeros(cls, n: int) -> TrackingState:
        """The state of ``n`` vehicles before their first step."""
        return cls(np.zeros(n), np.full(n, np.nan))

    def copy(self) -> TrackingState:
        """An independent copy."""
        return TrackingState(self.integral.copy(), self.previous_error.copy())


def gains_array(gains: TrackingGains) -> np.ndarray:
    """The gains as the float64 array the compiled kernels take (order: ``kernels.GAIN_FIELDS``)."""
    return np.array([getattr(gains, name) for name in GAIN_FIELDS], dtype=np.float64)


def track(x: np.ndarray, y: np.ndarray, heading: np.ndarray, speed: np.ndarray,
          trajectory: np.ndarray, state: TrackingState, dt: float,
          gains: TrackingGains | None = None, length: float = VEHICLE_LENGTH,
          ) -> tuple[np.ndarray, np.ndarray, TrackingState]:
    """Acceleration and steering commands that follow world-frame trajectories.

    Args:
        x: ``(N,)`` current x positions [m].
        y: ``(N,)`` current y positions [m].
        heading: ``(N,)`` current headings [rad].
        speed: ``(N,)`` current speeds [m/s].
        trajectory: ``(N, T, C)`` planned points in the world frame, point ``t`` at time ``(t + 1) dt``;
            ``C`` is 2 (x, y) or 6 (x, y, cos, sin, vx, vy: the velocities give the speed reference).
        state: PID memory (not modified).
        dt: time step [s].
        gains: controller gains and limits (default :class:`TrackingGains`).
        length: vehicle length of the bicycle model [m].

    Returns:
        ``(acceleration (N,), steering (N,), new_state)``.
    """
    gains = gains if gains is not None else TrackingGains()
    acc, steer, integral, error = track_batch(
        np.ascontiguousarray(x, dtype=np.float64), np.ascontiguousarray(y, dtype=np.float64),
        np.ascontiguousarray(heading, dtype=np.float64), np.ascontiguousarray(speed, dtype=np.float64),
        np.ascontiguousarray(trajectory, dtype=np.float64), np.ascontiguousarray(state.integral, dtype=np.float64),
        np.ascontiguousarray(state.previous_error, dtype=np.float64), float(dt), gains_array(gains), float(length))
    return acc, steer, TrackingState(integral, error)
