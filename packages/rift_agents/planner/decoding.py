"""From the trajectory head's outputs to planned trajectories ``(..., T, 6)`` (x, y, cos, sin, vx, vy).

Two decodings (:attr:`rift_agents.planner.config.PlannerConfig.decoding`):

* ``"absolute"`` (Pluto's): the head regresses the 80 x 6 channels directly in the vehicle frame. The
  plan's speed over its first second need not match the vehicle's speed: a planner that does not see
  its own speed (the state token is hidden at random during training) asks for 11 m/s from a
  standstill, and the tracking controller saturates.
* ``"path"``: the head regresses the path as Pluto does (80 (x, y) points, read as a polyline from
  the vehicle) and, per step, a longitudinal acceleration; :func:`follow_path` drives along that
  polyline at the speed profile rolled out from the vehicle's own speed. The path's geometry is
  learned exactly as in the absolute decoding; the timing along it starts at the vehicle's speed.
* ``"anchored"``: the absolute decoding's path and timing, re-timed by :func:`anchor_speed` so that the
  plan starts at the vehicle's speed and still ends where the head put it: the arc length along the
  path becomes ``L(t) + e g(t)``, with ``e`` the vehicle's speed minus the plan's mean speed over its
  first second and ``g(t) = t (1 - t / T)^2`` (``g(0) = 0``, ``g'(0) = 1``, ``g(T) = g'(T) = 0``). A
  planned stop stays where it was planned. Parameter-free: it applies to any absolute checkpoint.
* ``"kinematic"``: the head gives, per step, a longitudinal acceleration and a path curvature, each
  squashed by ``tanh`` into its bound; :func:`integrate_kinematic` rolls them out from the vehicle's
  own state (speed ``v0``, heading 0 at the origin of its frame). Every plan then starts at the
  vehicle's speed, its accelerations are the planned ones, and position, heading and velocity
  channels agree with each other by construction.
"""

from __future__ import annotations

import torch

MAX_PLANNED_ACCELERATION = 6.0
"""|a| bound of a kinematic plan [m/s2] (beyond the tracking controller's 5, so the bound itself is
never what a plan asks for)."""
MAX_PLANNED_CURVATURE = 0.25
"""|curvature| bound of a kinematic plan [1/m] (a 4 m radius: tighter than any lane of the scenarios)."""
KINEMATIC_CHANNELS = 2
"""Head outputs per step of the kinematic decoding: acceleration and curvature (before squashing)."""
PATH_CHANNELS = 3
"""Head outputs per step of the path decoding: path x, y (in units of :data:`PATH_SCALE`) and the
acceleration (before squashing)."""
PATH_SCALE = 20.0
"""[m] scale of the path decoding's unit outputs (the absolute decoding's position scale)."""


def integrate_kinematic(acceleration: torch.Tensor, curvature: torch.Tensor, speed0: torch.Tensor,
                        dt: float = 0.1) -> torch.Tensor:
    """Roll out per-step accelerations and curvatures from the vehicle's state, in its own frame.

    Step ``k`` (``k = 1 .. T``, time ``k dt``): ``v_k = max(v0 + dt (a_1 + .. + a_k), 0)``; the heading
    turns by ``kappa_k`` times the distance ``d_k = dt (v_{k-1} + v_k) / 2`` driven in the step; the
    position advances by ``d_k`` along the heading at mid-step (``theta_{k-1} + kappa_k d_k / 2``), the
    midpoint rule that is exact for a constant curvature's arc length and second-order accurate in
    position. Starting state: origin, heading 0, speed ``v0``.

    Args:
        acceleration: ``(..., T)`` [m/s2].
        curvature: ``(..., T)`` [1/m], positive to the left.
        speed0: the vehicles' speeds, broadcastable to ``(...)`` [m/s].
        dt: time step [s].

    Returns:
        ``(..., T, 6)``: x, y [m], cos, sin of the heading, vx, vy [m/s] (velocity along the heading).
    """
    speed, travelled = speed_profile(acceleration, speed0, dt)  # [..., T]
    distance = torch.diff(travelled, dim=-1, prepend=torch.zeros_like(travelled[..., :1]))
    turn = curvature * distance
    heading = torch.cumsum(turn, dim=-1)
    mid = heading - 0.5 * turn
    x = torch.cumsum(distance * torch.cos(mid), dim=-1)
    y = torch.cumsum(distance * torch.sin(mid), dim=-1)
    c, s = torch.cos(heading), torch.sin(heading)
    return torch.stack([x, y, c, s, speed * c, speed * s], dim=-1)


def decode_kinematic(raw: torch.Tensor, speed0: torch.Tensor, dt: float = 0.1) -> torch.Tensor:
    """Head outputs ``(..., T, 2)`` (unbounded) -> trajectories ``(..., T, 6)`` by
    :func:`integrate_kinematic` from speeds ``speed0`` broadcastable to ``(...)``."""
    acceleration = MAX_PLANNED_ACCELERATION * torch.tanh(raw[..., 0])
    curvature = MAX_PLANNED_CURVATURE * torch.tanh(raw[..., 1])
    return integrate_kinematic(acceleration, curvature, speed0, dt)


def speed_profile(acceleration: torch.Tensor, speed0: torch.Tensor, dt: float = 0.1
                  ) -> tuple[torch.Tensor, torch.Tensor]:
    """Speeds ``v_k = max(v0 + dt (a_1 + .. + a_k), 0)`` and distances driven ``s_k`` (trapezoidal)
    for accelerations ``(..., T)`` from speeds ``speed0`` broadcastable to ``(...)``: ``((..., T), (..., T))``."""
    v0 = torch.as_tensor(speed0, dtype=acceleration.dtype).clamp(min=0.0)
    v0 = v0.expand(acceleration.shape[:-1])[..., None]
    speed = (v0 + torch.cumsum(acceleration, dim=-1) * dt).clamp(min=0.0)
    previous = torch.cat([v0, speed[..., :-1]], dim=-1)
    return speed, torch.cumsum(0.5 * (previous + speed) * dt, dim=-1)


def follow_path(path: torch.Tensor, speed: torch.Tensor, distance: torch.Tensor) -> torch.Tensor:
    """Points at arc lengths ``distance`` along the polyline origin -> ``path``.

    Args:
        path: ``(..., P, 2)`` points [m]; the polyline starts at the origin (the vehicle).
        speed: ``(..., T)`` speeds at the points [m/s].
        distance: ``(..., T)`` non-decreasing arc lengths [m]; beyond the polyline's end it is extended
            along its last segment.

    Returns:
        ``(..., T, 6)``: x, y, cos, sin of the segment's direction, vx, vy (speed along it). Positions are
        differentiable in ``path`` and ``distance``.
    """
    origin = torch.zeros_like(path[..., :1, :])
    points = torch.cat([origin, path], dim=-2)  # [..., P+1, 2]
    segment = torch.diff(points, dim=-2)  # [..., P, 2]
    length = torch.linalg.norm(segment, dim=-1).clamp(min=1e-6)
    cum = torch.cumsum(length, dim=-1)  # arc length at the end of each segment [..., P]
    start = cum - length
    k = torch.searchsorted(cum.detach().contiguous(), distance.detach().contiguous()).clamp(max=path.shape[-2] - 1)
    seg_start = torch.gather(start, -1, k)
    seg_length = torch.gather(length, -1, k)
    frac = (distance - seg_start) / seg_length  # > 1 only beyond the last segment: extended along it
    index = k[..., None].expand(*k.shape, 2)
    base = torch.gather(points[..., :-1, :], -2, index)
    step = torch.gather(segment, -2, index)
    position = base + frac[..., None] * step
    direction = step / seg_length[..., None]
    return torch.cat([position, direction, speed[..., None] * direction], dim=-1)


def decode_path(raw: torch.Tensor, speed0: torch.Tensor, dt: float = 0.1) -> torch.Tensor:
    """Head outputs ``(..., T, 3)`` (path x, y in units of :data:`PATH_SCALE`, raw acceleration) ->
    trajectories ``(..., T, 6)`` by :func:`follow_path` at :func:`speed_profile` from ``speed0``."""
    speed, distance = speed_profile(MAX_PLANNED_ACCELERATION * torch.tanh(raw[..., 2]), speed0, dt)
    return follow_path(raw[..., :2] * PATH_SCALE, speed, distance)


def anchor_speed(trajectory: torch.Tensor, speed0: torch.Tensor, dt: float = 0.1,
                 first_second: float = 1.0, horizon_s: float | None = None) -> torch.Tensor:
    """Re-time absolute plans ``(..., T, C >= 2)`` to start at the speeds ``speed0`` (broadcastable to
    ``(...)``), keeping their path and their end point (see the module docstring).

    ``horizon_s`` (default: the plan's duration ``T dt``) is the ``T`` of ``g``: the re-timed plan
    rejoins the original one at that time.

    Returns ``(..., T, 6)`` by :func:`follow_path` along the plan's own polyline.
    """
    path = trajectory[..., :2]
    origin = torch.zeros_like(path[..., :1, :])
    length = torch.linalg.norm(torch.diff(torch.cat([origin, path], dim=-2), dim=-2), dim=-1)
    arc = torch.cumsum(length, dim=-1)  # L(t_k), [..., T]
    horizon = arc.shape[-1]
    k = max(1, min(horizon, round(first_second / dt)))
    v0 = torch.as_tensor(speed0, dtype=arc.dtype).clamp(min=0.0).expand(arc.shape[:-1])
    error = v0 - arc[..., k - 1] / (k * dt)
    t = torch.arange(1, horizon + 1, dtype=arc.dtype, device=arc.device) * dt
    total = horizon * dt if horizon_s is None else min(float(horizon_s), horizon * dt)
    g = t * (1.0 - torch.clamp(t / total, max=1.0)) ** 2
    retimed = arc + error[..., None] * g
    # never backwards: a plan that stops is not driven in reverse
    retimed = torch.cummax(retimed.clamp(min=0.0), dim=-1).values
    previous = torch.cat([torch.zeros_like(retimed[..., :1]), retimed[..., :-1]], dim=-1)
    speed = (retimed - previous) / dt
    return follow_path(path, speed, retimed)
