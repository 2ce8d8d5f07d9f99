"""Rule-based policies.

:class:`ReferenceLineFollower` (over the observation, no privileged state) drives along a reference
line with an IDM speed profile behind the nearest observed vehicle on that line. It is the default
background policy of the extra CBVs in the Gymnasium view, a baseline CBV policy for evaluation, and a
valid AV policy (``av_policy=``).

:func:`rule_based_plan` (privileged: it reads the world) is what the rule-based driver of the BVs
(:class:`~rift_env.sim.vehicles.RouteVehicle`: IDM behind the leader along the route, slowing for
slower lanes ahead, and stopping before a junction or merge lane where the right of way of
:class:`~rift_env.sim.junction.JunctionManager` makes it wait) would do in a CBV's place on the CBV's
route over a horizon: the teacher of the SFT, RTR and RS fine-tuning methods. Its speed profile is
:func:`idm_speed_profile`, a pure function.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import cast

import numpy as np

from rift_env.sim.core import kernels
from rift_env.sim.kinematics import VEHICLE_LENGTH
from rift_env.sim.tracking import TrackingGains
from rift_env.sim.vehicles import (
    CURVE_DECELERATION,
    IDM_DELTA,
    IDM_TIME_HEADWAY,
    SPEED_LOOKAHEAD,
    STOP_HORIZON,
    RouteVehicle,
)

LEADER_MIN_AHEAD = 0.5
"""[m] :class:`ReferenceLineFollower` follows a neighbour on its line only when the neighbour lies more
than this far along the line."""
_AIM = TrackingGains()  # the tracking controller's aim point, which ReferenceLineFollower's continuous action uses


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


def line_leader(points: np.ndarray, arc_length: np.ndarray, obs: dict[str, np.ndarray],
                lateral_tolerance: float) -> tuple[float | None, float]:
    """The nearest observed neighbour on a line ``points`` ``(P, 2)`` (arc lengths ``arc_length``):
    ``(distance along the line [m], its speed [m/s])``, ``(None, 0.0)`` when none lies within
    ``lateral_tolerance`` of a point more than ``LEADER_MIN_AHEAD`` along the line. A neighbour is placed
    at its nearest line point (the first of equals); of equal distances the first neighbour wins."""
    agents = obs["agent_history"][1:, -1]  # current frame of every neighbour
    valid = (obs["agent_mask"][1:] > 0) & (obs["agent_history_mask"][1:, -1] > 0)
    xy_v = agents[valid]
    if len(xy_v) == 0:
        return None, 0.0
    d = np.linalg.norm(points[None, :, :] - xy_v[:, None, :2], axis=2)
    k = np.argmin(d, axis=1)
    along = arc_length[k]
    on_line = (d[np.arange(len(k)), k] < lateral_tolerance) & (along > LEADER_MIN_AHEAD)
    if not on_line.any():
        return None, 0.0
    first = int(np.flatnonzero(on_line)[np.argmin(along[on_line])])
    return float(along[first]), float(np.hypot(xy_v[first, 4], xy_v[first, 5]))


@dataclass
class ReferenceLineFollower:
    """Follow reference line ``line`` at ``target_speed`` with IDM car following.

    The speed profile is IDM with the rule-based drivers' constants (:class:`~rift_env.sim.vehicles.RouteVehicle`:
    comfortable acceleration and braking, jam distance; highway-env's acceleration exponent) and its own
    time headway; the continuous action aims as the tracking controller does
    (:class:`~rift_env.sim.tracking.TrackingGains`).

    Args:
        target_speed: desired speed [m/s].
        line: index of the reference line to follow (falls back to line 0 when it is padded).
        horizon: trajectory points (0.1 s apart).
        dt: time step [s].
        action_type: "trajectory" returns ``(horizon, 2)`` points; "continuous" returns the
            normalised ``(acceleration, steering)`` of the first step (pure pursuit on the line).
        max_acceleration: acceleration of a continuous action of 1, and the profile's limit [m/s2].
        max_steering: steering of a continuous action of 1 [rad].
        time_headway: IDM time headway [s].
        lateral_tolerance: a neighbour within this distance of the line is on it [m].
    """

    target_speed: float = 10.0
    line: int = 0
    horizon: int = 80
    dt: float = 0.1
    action_type: str = "trajectory"
    max_acceleration: float = 5.0
    max_steering: float = np.pi / 4
    time_headway: float = IDM_TIME_HEADWAY
    lateral_tolerance: float = 2.5

    def __call__(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        """The action for one observation: the trajectory along the line, or the first step's normalised
        ``(acceleration, steering)`` for ``action_type="continuous"``."""
        lines, line_mask = obs["reference_lines"], obs["reference_lines_mask"]
        r = self.line if line_mask[self.line] > 0 else 0
        pts = lines[r][obs["reference_line_points_mask"][r] > 0, :2].astype(np.float64)
        if len(pts) < 2:
            pts = np.array([[0.0, 0.0], [1.0, 0.0]])
        speed = float(obs["current_state"][0])
        cum = _polyline_arclength(pts)
        gap, leader_speed = line_leader(pts, cum, obs, self.lateral_tolerance)
        _, positions, accelerations = kernels.idm_profile(
            speed, float(self.target_speed), int(self.horizon), float(self.dt), gap is not None,
            0.0 if gap is None else gap, leader_speed, False, 0.0, RouteVehicle.COMFORT_ACC_MAX,
            -RouteVehicle.COMFORT_ACC_MIN, RouteVehicle.DISTANCE_WANTED, float(self.time_headway), IDM_DELTA,
            float(self.max_acceleration), 0.0, 2.0)
        a_first = float(accelerations[0]) if self.horizon > 0 else 0.0
        traj = interpolate_polyline(pts, positions)
        if self.action_type == "trajectory":
            return traj.astype(np.float32)
        # Continuous: first-step acceleration and pure-pursuit steering towards the line.
        a0 = max(a_first, -speed / self.dt)
        g = _AIM
        aim = interpolate_polyline(pts, np.array([np.clip(g.aim_gain * speed + g.aim_offset, g.aim_min, g.aim_max)]))[0]
        bearing = np.arctan2(aim[1], aim[0])
        k = VEHICLE_LENGTH / cast(float, max(np.linalg.norm(aim), 1e-6))
        beta = np.arctan2(k * np.sin(bearing), 1.0 + k * np.cos(bearing))
        steer = np.arctan(2.0 * np.tan(beta))
        return np.clip(np.array([a0 / self.max_acceleration, steer / self.max_steering]), -1.0, 1.0).astype(np.float32)


def idm_speed_profile(speed: float, desired_speed: float, horizon: int, dt: float = 0.1, *,
                      leader_gap: float | None = None, leader_speed: float = 0.0, stop_distance: float | None = None,
                      a_max: float = RouteVehicle.COMFORT_ACC_MAX, b_comf: float = -RouteVehicle.COMFORT_ACC_MIN,
                      s0: float = RouteVehicle.DISTANCE_WANTED, time_headway: float = IDM_TIME_HEADWAY,
                      delta: float = IDM_DELTA, acc_max: float = RouteVehicle.ACC_MAX) -> tuple[np.ndarray, np.ndarray]:
    """Speeds and distances of the rule-based driver's longitudinal model over ``horizon`` steps.

    Each step applies :meth:`RouteVehicle.longitudinal_acceleration
    <rift_env.sim.vehicles.RouteVehicle.longitudinal_acceleration>`: IDM towards ``desired_speed``
    behind a leader ``leader_gap`` ahead (centre to centre) that keeps ``leader_speed``, and, with a stop
    point ``stop_distance`` ahead (held for the whole horizon: the driver plans with what it knows now),
    IDM on that point plus the braking that stops it ``STOP_MARGIN`` before it; clipped to
    ``[-acc_max, acc_max]``, never reversing.

    Returns:
        ``(horizon,)`` speeds [m/s] after each step and ``(horizon,)`` distances travelled [m].
    """
    speeds, distances, _ = kernels.idm_profile(
        max(float(speed), 0.0), float(desired_speed), int(horizon), float(dt), leader_gap is not None,
        0.0 if leader_gap is None else float(leader_gap), float(leader_speed), stop_distance is not None,
        0.0 if stop_distance is None else float(stop_distance), float(a_max), float(b_comf), float(s0),
        float(time_headway), float(delta), float(acc_max), STOP_HORIZON, 2.0)
    return speeds, distances


@dataclass(frozen=True)
class RuleBasedPlan:
    """What the rule-based driver would do in a vehicle's place (:func:`rule_based_plan`).

    Attributes:
        speeds: ``(H,)`` speeds after each step [m/s]; distances: ``(H,)`` travelled along the route [m].
        desired_speed: the speed it aims at [m/s].
        leader_gap: centre gap to the leader along the route [m] (None: free road).
        stop_distance: distance to where it stops before a junction or merge lane it must wait for [m]
            (None: it may go).
        dt: step [s].
    """

    speeds: np.ndarray
    distances: np.ndarray
    desired_speed: float
    leader_gap: float | None
    stop_distance: float | None
    dt: float

    @property
    def mean_speed(self) -> float:
        """Mean speed over the horizon: the distance travelled over its duration [m/s]."""
        return float(self.distances[-1] / (len(self.distances) * self.dt)) if len(self.distances) else 0.0


def route_desired_speed(vehicle: RouteVehicle, target_speed: float | None = None) -> float:
    """The desired speed of the rule-based driver on ``vehicle``'s route
    (:meth:`~rift_env.sim.vehicles.RouteVehicle.desired_speed`): its speed factor times the lane's
    speed limit, lowered for slower lanes within ``SPEED_LOOKAHEAD`` at ``CURVE_DECELERATION``. With ``target_speed``
    the aim is that speed instead of speed factor times limit, still at most each lane's limit and
    lowered for the lanes ahead in the same way."""
    if target_speed is None:
        return float(vehicle.desired_speed())
    graph = vehicle._road_graph
    v0 = min(float(target_speed), float(vehicle.lane.speed_limit))
    ahead = vehicle.lane.length - vehicle.s
    for idx in vehicle.route[1:]:
        if ahead > SPEED_LOOKAHEAD:
            break
        limit = min(float(target_speed), float(graph.lanes[idx].speed_limit))
        v0 = min(v0, float(np.sqrt(limit ** 2 + 2.0 * CURVE_DECELERATION * max(ahead, 0.0))))
        ahead += graph.lengths[idx]
    return v0


def rule_based_plan(world, vehicle_id: int, horizon: int, target_speed: float | None = None) -> RuleBasedPlan:
    """What the BVs' rule-based driver would do over ``horizon`` steps in the place of vehicle
    ``vehicle_id`` (a CBV: on its route), without changing the world.

    The driver aims at :func:`route_desired_speed` (``target_speed`` or its own), follows the leader
    along the route (:meth:`~rift_env.sim.traffic.TrafficRoad.leader`, its speed along the vehicle's
    heading held), and stops before the next reserved junction or merge lane when the right of way would
    make a rule-based vehicle wait there now (:meth:`~rift_env.sim.junction.JunctionManager.wait_distance`,
    with the CBVs and an externally driven AV holding the lanes they are on or about to enter). The IDM
    constants are the vehicle's own (its time headway and exponent as a BV).

    Args:
        world: a :class:`~rift_env.sim.world.World` (either traffic backend).
        vehicle_id: the vehicle.
        horizon: steps of ``world.config.episode.dt``.
        target_speed: the speed to aim at [m/s]; None: the vehicle's driver's own.
    """
    v = world.vehicle(vehicle_id)
    if world.compiled:  # the read API mirrors positions, not the road's lane index
        world.road.refresh_index()
    leader, gap = world.road.leader(v)
    leader_speed = float(leader.speed * np.cos(leader.heading - v.heading)) if leader is not None else 0.0
    external = set(world.cbvs) | ({0} if world.av_external else set())
    stop = world.junction.wait_distance(v, world.traffic(), external)
    desired = route_desired_speed(v, target_speed)
    speeds, distances = idm_speed_profile(
        float(v.speed), desired, int(horizon), float(world.config.episode.dt),
        leader_gap=float(gap) if leader is not None else None, leader_speed=leader_speed, stop_distance=stop,
        time_headway=float(v.params.time_headway), delta=float(v.params.delta))
    return RuleBasedPlan(speeds=speeds, distances=distances, desired_speed=desired,
                         leader_gap=float(gap) if leader is not None else None, stop_distance=stop,
                         dt=float(world.config.episode.dt))
