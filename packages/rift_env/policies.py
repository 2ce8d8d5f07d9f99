"""Rule-based policies over the observation (no privileged state).

:class:`ReferenceLineFollower` drives along a reference line with an IDM speed profile behind the
nearest observed vehicle on that line. It is the default background policy of the extra CBVs in the
Gymnasium view, a baseline CBV policy for evaluation, and a valid AV policy (``av_policy=``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rift_env.sim.vehicles import idm_acceleration


def _polyline_arclength(points: np.ndarray) -> np.ndarray:
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])


def interpolate_polyline(points: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Points at arc lengths ``s`` along a polyline ``(N, 2)``; the last segment extends beyond its end."""
    cum = _polyline_arclength(points)
    if cum[-1] <= 1e-9:
        return np.repeat(points[:1], len(s), axis=0)
    x = np.interp(s, cum, points[:, 0])
    y = np.interp(s, cum, points[:, 1])
    beyond = s > cum[-1]
    if np.any(beyond):
        direction = points[-1] - points[-2]
        direction = direction / max(np.linalg.norm(direction), 1e-9)
        extra = (s[beyond] - cum[-1])[:, None] * direction
        x[beyond], y[beyond] = (points[-1] + extra).T
    return np.stack([x, y], axis=1)


@dataclass
class ReferenceLineFollower:
    """Follow reference line ``line`` at ``target_speed`` with IDM car following.

    Args:
        target_speed: desired speed [m/s].
        line: index of the reference line to follow (falls back to line 0 when it is padded).
        horizon: trajectory points (0.1 s apart).
        dt: time step [s].
        action_type: "trajectory" returns ``(horizon, 2)`` points; "continuous" returns the
            normalised ``(acceleration, steering)`` of the first step (pure pursuit on the line).
    """

    target_speed: float = 10.0
    line: int = 0
    horizon: int = 80
    dt: float = 0.1
    action_type: str = "trajectory"
    max_acceleration: float = 5.0
    max_steering: float = np.pi / 4
    time_headway: float = 1.5
    lateral_tolerance: float = 2.5

    def __call__(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        lines, line_mask = obs["reference_lines"], obs["reference_lines_mask"]
        r = self.line if line_mask[self.line] > 0 else 0
        pts = lines[r][obs["reference_line_points_mask"][r] > 0, :2].astype(np.float64)
        if len(pts) < 2:
            pts = np.array([[0.0, 0.0], [1.0, 0.0]])
        speed = float(obs["current_state"][0])
        cum = _polyline_arclength(pts)
        gap, leader_speed = None, 0.0
        agents = obs["agent_history"][1:, -1]  # current frame of every neighbour
        valid = (obs["agent_mask"][1:] > 0) & (obs["agent_history_mask"][1:, -1] > 0)
        for xy_v in agents[valid]:
            d = np.linalg.norm(pts - xy_v[:2], axis=1)
            k = int(np.argmin(d))
            if d[k] < self.lateral_tolerance and cum[k] > 0.5:
                if gap is None or cum[k] < gap:
                    gap, leader_speed = float(cum[k]), float(np.hypot(xy_v[4], xy_v[5]))
        kw = dict(a_max=3.0, b_comf=5.0, s0=7.0, time_headway=self.time_headway, delta=4.0)
        s, v, a_first = 0.0, speed, 0.0
        positions = np.empty(self.horizon)
        for t in range(self.horizon):
            g = None if gap is None else gap + leader_speed * t * self.dt - s
            a = idm_acceleration(v, self.target_speed, g, v - leader_speed, **kw)
            a = float(np.clip(a, -self.max_acceleration, self.max_acceleration))
            a_first = a if t == 0 else a_first
            v_next = max(v + a * self.dt, 0.0)
            s += 0.5 * (v + v_next) * self.dt
            v = v_next
            positions[t] = s
        traj = interpolate_polyline(pts, positions)
        if self.action_type == "trajectory":
            return traj.astype(np.float32)
        # Continuous: first-step acceleration and pure-pursuit steering towards the line.
        a0 = max(a_first, -speed / self.dt)
        aim = interpolate_polyline(pts, np.array([np.clip(0.5 * speed + 2.5, 5.0, 8.0)]))[0]
        bearing = np.arctan2(aim[1], aim[0])
        k = 5.0 / max(np.linalg.norm(aim), 1e-6)
        beta = np.arctan2(k * np.sin(bearing), 1.0 + k * np.cos(bearing))
        steer = np.arctan(2.0 * np.tan(beta))
        return np.clip(np.array([a0 / self.max_acceleration, steer / self.max_steering]), -1.0, 1.0).astype(np.float32)
