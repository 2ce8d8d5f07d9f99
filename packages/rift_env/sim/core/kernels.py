"""Compiled kernels of the rule-based traffic, over all vehicles at once.

Each function is the array form of one piece of the object-based traffic and is written to give the
same numbers:

* :func:`build_occupancy`, :func:`leader`, :func:`neighbours`: ``TrafficRoad.refresh_index``,
  ``TrafficRoad.leader`` (along the route, across lane joints, up to ``LEADER_HORIZON``) and
  ``TrafficRoad.neighbour_vehicles``;
* :func:`idm`: ``rift_env.sim.vehicles.idm_acceleration``; :func:`idm_profile`: its speed profile over a
  horizon (``rift_env.policies``); :func:`he_idm`: highway-env's
  ``IDMVehicle.acceleration`` (used by MOBIL), with the deciding vehicle's parameters;
* :func:`mobil`: highway-env's ``IDMVehicle.mobil`` (the free-route branch, as ``RouteVehicle._mobil``
  asks it); :func:`change_lane_policy`, :func:`mandatory_lane_change`, :func:`gap_accepted`,
  :func:`lane_blocked`: ``RouteVehicle``'s lane-change decisions;
* :func:`steering_control` and :func:`speed_control`: highway-env's ``ControlledVehicle`` controllers;
* :func:`longitudinal`: ``RouteVehicle.longitudinal_acceleration`` (IDM on the leader and on stop
  points, anticipation of slower lanes, highway-env's ``ACC_MAX`` limit);
* :func:`junction_update`: ``JunctionManager.update`` (reservations and yielding);
* :func:`track_lane`: ``RouteVehicle.on_state_update`` (lane bookkeeping along the route);
* :func:`collisions`: ``TrafficRoad.detect_collisions``;
* :func:`step`: one ``World.advance`` of the traffic: junctions, decisions, bicycle model
  (:func:`rift_env.sim.kinematics.bicycle_scalar`, highway-env's ``Vehicle.step``), lane bookkeeping and
  collisions (:func:`rift_env.sim.geometry.boxes_separated`, touching counts), vehicles evaluated in
  road order (a decision reads the target speeds that vehicles earlier in the order set in the same
  step, as the object loop does).

Driver constants come from highway-env's classes and :mod:`rift_env.sim.vehicles`,
:mod:`rift_env.sim.junction` and :mod:`rift_env.sim.traffic`, read once at import.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from highway_env.vehicle.controller import ControlledVehicle

from rift_env.sim import junction as _junction
from rift_env.sim import traffic as _traffic
from rift_env.sim import vehicles as _vehicles
from rift_env.sim.core.lanes import (
    P_LENGTH,
    P_PRIORITY,
    P_SPEED_LIMIT,
    lane_heading,
    lane_local,
    lane_width,
)
from rift_env.sim.core.lanes import distance_with_heading as _distance_with_heading
from rift_env.sim.core.state import (
    F_ACC,
    F_DELTA,
    F_HEADING,
    F_POLITENESS,
    F_R,
    F_S,
    F_SPEED,
    F_SPEED_FACTOR,
    F_STEER,
    F_STOP,
    F_TARGET_SPEED,
    F_TIME_HEADWAY,
    F_TIMER,
    F_X,
    F_Y,
    I_CRASHED,
    I_EXTERNAL,
    I_GOAL,
    I_HOLDER,
    I_ID,
    I_LANE,
    I_LANE_CHANGE,
    I_REQUEST,
    I_REQUEST_STEP,
    I_ROLE,
    I_ROUTE_LEN,
    I_TARGET,
    ROLE_AV,
    ROLE_BV,
    ROLE_CBV,
)
from rift_env.sim.geometry import boxes_separated, wrap_to_pi
from rift_env.sim.kinematics import bicycle_scalar

RV = _vehicles.RouteVehicle
VEHICLE_LENGTH = float(RV.LENGTH)  # [m]
VEHICLE_WIDTH = float(RV.WIDTH)  # [m]
ACC_MAX = float(RV.ACC_MAX)  # [m/s2] highway-env IDMVehicle.ACC_MAX
COMFORT_ACC_MAX = float(RV.COMFORT_ACC_MAX)  # [m/s2]
COMFORT_ACC_MIN = float(RV.COMFORT_ACC_MIN)  # [m/s2]
DISTANCE_WANTED = float(RV.DISTANCE_WANTED)  # [m] jam distance, centre to centre
LANE_CHANGE_MIN_ACC_GAIN = float(RV.LANE_CHANGE_MIN_ACC_GAIN)  # [m/s2]
LANE_CHANGE_MAX_BRAKING_IMPOSED = float(RV.LANE_CHANGE_MAX_BRAKING_IMPOSED)  # [m/s2]
LANE_CHANGE_DELAY = float(RV.LANE_CHANGE_DELAY)  # [s]
TAU_PURSUIT = float(ControlledVehicle.TAU_PURSUIT)  # [s]
KP_A = float(ControlledVehicle.KP_A)  # [1/s]
KP_HEADING = float(ControlledVehicle.KP_HEADING)  # [1/s]
KP_LATERAL = float(ControlledVehicle.KP_LATERAL)  # [1/s]
MAX_STEERING_ANGLE = float(ControlledVehicle.MAX_STEERING_ANGLE)  # [rad]
NOT_ZERO_EPS = 1e-2  # highway-env utils.not_zero
CURVE_DECELERATION = _vehicles.CURVE_DECELERATION
STOP_HORIZON = _vehicles.STOP_HORIZON
ROUTE_PREFERENCE = _vehicles.ROUTE_PREFERENCE
STOP_MARGIN = _vehicles.STOP_MARGIN
MERGE_MAX_BRAKING_IMPOSED = _vehicles.MERGE_MAX_BRAKING_IMPOSED
LANE_END_MARGIN = _vehicles.LANE_END_MARGIN
SPEED_LOOKAHEAD = _vehicles.SPEED_LOOKAHEAD
STOP_BRAKING_ONSET = _vehicles.STOP_BRAKING_ONSET
STOP_BRAKING_FACTOR = _vehicles.STOP_BRAKING_FACTOR
STOP_MIN_ROOM = _vehicles.STOP_MIN_ROOM
MOBIL_LANE_END_DISTANCE = _vehicles.MOBIL_LANE_END_DISTANCE
MOBIL_LANE_START_DISTANCE = _vehicles.MOBIL_LANE_START_DISTANCE
MOBIL_MIN_SPEED = _vehicles.MOBIL_MIN_SPEED
ALONGSIDE_LENGTHS = _vehicles.ALONGSIDE_LENGTHS
LEADER_HORIZON = _traffic.LEADER_HORIZON
DECISION_BRAKING = _junction.DECISION_BRAKING
DECISION_MARGIN = _junction.DECISION_MARGIN
EXTERNAL_ENTRY_DISTANCE = _junction.EXTERNAL_ENTRY_DISTANCE
EXTERNAL_ENTRY_TIME = _junction.EXTERNAL_ENTRY_TIME
STOP_BEFORE_ENTRY = _junction.STOP_BEFORE_ENTRY
YIELD_DISTANCE = _junction.YIELD_DISTANCE
YIELD_HEADWAY = _junction.YIELD_HEADWAY
YIELD_MIN_SPEED = _junction.YIELD_MIN_SPEED
DIAGONAL = math.hypot(VEHICLE_LENGTH, VEHICLE_WIDTH)  # [m]


@numba.njit(cache=True, inline="always")
def not_zero(x):
    """highway-env's ``utils.not_zero``."""
    if abs(x) > NOT_ZERO_EPS:
        return x
    return NOT_ZERO_EPS if x >= 0 else -NOT_ZERO_EPS


@numba.njit(cache=True, inline="always")
def _clip(x, lo, hi):
    return min(max(x, lo), hi)


# --- driver models -----------------------------------------------------------------------------------
@numba.njit(cache=True)
def idm(speed, desired_speed, has_gap, gap, closing_speed, a_max, b_comf, s0, time_headway, delta):
    """IDM: ``a_max (1 - (v/v0)^delta - (s*/s)^2)``, ``s* = s0 + v T + v dv / (2 sqrt(a_max b))``; the
    gap is centre to centre [m], none when ``has_gap`` is False [m/s2]."""
    acc = a_max * (1.0 - math.pow(max(speed, 0.0) / abs(not_zero(desired_speed)), delta))
    if has_gap:
        d_star = s0 + speed * time_headway + speed * closing_speed / (2.0 * math.sqrt(a_max * b_comf))
        acc -= a_max * (d_star / not_zero(max(gap, 1e-3))) ** 2
    return acc


@numba.njit(cache=True)
def _idm_pow(speed, desired_speed, has_gap, gap, closing_speed, a_max, b_comf, s0, time_headway, delta, two):
    """:func:`idm` with its square taken by libm's ``pow(x, two)``, as Python's ``x ** 2`` does."""
    acc = a_max * (1.0 - math.pow(max(speed, 0.0) / abs(not_zero(desired_speed)), delta))
    if has_gap:
        d_star = s0 + speed * time_headway + speed * closing_speed / (2.0 * math.sqrt(a_max * b_comf))
        acc -= a_max * math.pow(d_star / not_zero(max(gap, 1e-3)), two)
    return acc


@numba.njit(cache=True)
def idm_profile(speed, desired_speed, horizon, dt, has_leader, leader_gap, leader_speed, has_stop, stop_distance,
                a_max, b_comf, s0, time_headway, delta, acc_limit, reverse_horizon, two):
    """A speed profile over ``horizon`` steps of ``dt``: IDM towards ``desired_speed`` behind a leader
    ``leader_gap`` ahead (centre to centre, when ``has_leader``) that keeps ``leader_speed``, and, when
    ``has_stop``, IDM on a stop point ``stop_distance`` ahead plus the braking that stops ``STOP_MARGIN``
    before it; each step's acceleration clipped to ``+-acc_limit``, not below ``-v / reverse_horizon``
    when ``reverse_horizon > 0``, the speed never below 0 (trapezoidal distances).

    The loops of ``rift_env.policies.idm_speed_profile`` and ``ReferenceLineFollower`` over
    ``rift_env.sim.vehicles.idm_acceleration``, step for step and float for float. ``two`` is an argument,
    not a literal, because LLVM turns ``pow(x, 2.0)`` into ``x * x``, which differs from Python's
    ``x ** 2`` (libm's ``pow``) in the last bit about once in a thousand calls.

    Returns:
        ``(horizon,)`` speeds after each step [m/s], distances travelled [m] and accelerations [m/s2].
    """
    speeds = np.empty(horizon)
    distances = np.empty(horizon)
    accelerations = np.empty(horizon)
    v = speed
    travelled = 0.0
    for t in range(horizon):
        gap = leader_gap + leader_speed * t * dt - travelled if has_leader else 0.0
        acc = _idm_pow(v, desired_speed, has_leader, gap, v - leader_speed, a_max, b_comf, s0, time_headway, delta,
                       two)
        if has_stop:
            remaining = stop_distance - travelled
            acc = min(acc, _idm_pow(v, desired_speed, True, remaining - STOP_MARGIN + s0, v, a_max, b_comf, s0,
                                    time_headway, delta, two))
            room = max(remaining - STOP_MARGIN, STOP_MIN_ROOM)
            required = math.pow(v, two) / (2.0 * room)
            if required > STOP_BRAKING_ONSET * b_comf:
                acc = min(acc, -STOP_BRAKING_FACTOR * required)
        acc = _clip(acc, -acc_limit, acc_limit)
        if reverse_horizon > 0.0:
            acc = max(acc, -v / reverse_horizon)
        v_next = max(v + acc * dt, 0.0)
        travelled += 0.5 * (v + v_next) * dt
        v = v_next
        speeds[t] = v
        distances[t] = travelled
        accelerations[t] = acc
    return speeds, distances, accelerations


@numba.njit(cache=True)
def speed_control(target_speed, speed):
    """highway-env's ``ControlledVehicle.speed_control``: ``KP_A (v_target - v)`` [m/s2]."""
    return KP_A * (target_speed - speed)


@numba.njit(cache=True)
def steering_law(lane_s, lane_r, future_heading, heading, speed):
    """highway-env's ``ControlledVehicle.steering_control`` from the vehicle's coordinates on the
    target lane and the lane heading ``TAU_PURSUIT`` ahead: the front-wheel angle [rad]."""
    lateral_speed_command = -KP_LATERAL * lane_r
    heading_command = math.asin(_clip(lateral_speed_command / not_zero(speed), -1.0, 1.0))
    heading_ref = future_heading + _clip(heading_command, -math.pi / 4, math.pi / 4)
    heading_rate_command = KP_HEADING * wrap_to_pi(heading_ref - heading)
    slip_angle = math.asin(_clip(VEHICLE_LENGTH / 2 / not_zero(speed) * heading_rate_command, -1.0, 1.0))
    steering_angle = math.atan(2 * math.tan(slip_angle))
    return _clip(steering_angle, -MAX_STEERING_ANGLE, MAX_STEERING_ANGLE)


@numba.njit(cache=True)
def lane_steering(p, poses, x, y, heading, speed):
    """:func:`steering_law` on the lane with parameter row ``p``."""
    s, r = lane_local(p, poses, x, y)
    return steering_law(s, r, lane_heading(p, poses, s + speed * TAU_PURSUIT), heading, speed)


# --- occupancy, leaders, neighbours ------------------------------------------------------------------
@numba.njit(cache=True)
def build_occupancy(n, f, i, params, poses, widths, road_first, road_index, road_count):
    """``TrafficRoad.refresh_index``: per lane, the vehicles on it in road order, and those straddling
    into it from a side lane: ``(ptr (L+1,), vehicles)`` (CSR over lane ids)."""
    lanes = params.shape[0]
    ent_lane = np.empty(3 * n + 1, dtype=np.int64)
    ent_veh = np.empty(3 * n + 1, dtype=np.int64)
    m = 0
    for v in range(n):
        lane = i[I_LANE, v]
        ent_lane[m], ent_veh[m] = lane, v
        m += 1
        half_width = lane_width(params[lane], widths, f[F_S, v]) / 2.0
        if abs(f[F_R, v]) > half_width - 1.0:
            for d in (-1, 1):
                j = road_index[lane] + d
                if 0 <= j < road_count[lane]:
                    side = road_first[lane] + j
                    _, r = lane_local(params[side], poses, f[F_X, v], f[F_Y, v])
                    if abs(r) < half_width + 1.0:
                        ent_lane[m], ent_veh[m] = side, v
                        m += 1
    ptr = np.zeros(lanes + 1, dtype=np.int64)
    for k in range(m):
        ptr[ent_lane[k] + 1] += 1
    for lane in range(lanes):
        ptr[lane + 1] += ptr[lane]
    fill = ptr[:-1].copy()
    occ = np.empty(m, dtype=np.int64)
    for k in range(m):
        occ[fill[ent_lane[k]]] = ent_veh[k]
        fill[ent_lane[k]] += 1
    return ptr, occ


@numba.njit(cache=True)
def _nearest_ahead(lane, s_min, exclude, f, i, params, poses, occ_ptr, occ):
    best, best_s = -1, np.inf
    for k in range(occ_ptr[lane], occ_ptr[lane + 1]):
        o = occ[k]
        if o == exclude:
            continue
        if i[I_LANE, o] == lane:
            s_o = f[F_S, o]
        else:
            s_o, _ = lane_local(params[lane], poses, f[F_X, o], f[F_Y, o])
        if s_min <= s_o < best_s:
            best, best_s = o, s_o
    return best, best_s


@numba.njit(cache=True)
def leader(v, f, i, route, params, poses, occ_ptr, occ):
    """``TrafficRoad.leader``: the nearest vehicle ahead along the lane and route and the centre gap
    [m] (``(-1, inf)`` for none)."""
    lane = i[I_LANE, v]
    r0 = route[v, 0]
    best, best_gap = -1, np.inf
    for k in range(2):
        cand = lane if k == 0 else r0
        if k == 1 and r0 == lane:
            break
        if cand == lane:
            s0 = f[F_S, v]
        else:
            s0, _ = lane_local(params[cand], poses, f[F_X, v], f[F_Y, v])
        other, s_o = _nearest_ahead(cand, s0 + 1e-6, v, f, i, params, poses, occ_ptr, occ)
        if other >= 0 and s_o - s0 < best_gap:
            best, best_gap = other, s_o - s0
    if best >= 0:
        return best, best_gap
    offset = params[r0, P_LENGTH] - f[F_S, v]
    for k in range(1, i[I_ROUTE_LEN, v]):
        if offset > LEADER_HORIZON:
            break
        nxt = route[v, k]
        other, s_o = _nearest_ahead(nxt, -np.inf, v, f, i, params, poses, occ_ptr, occ)
        if other >= 0:
            return other, offset + s_o
        offset += params[nxt, P_LENGTH]
    return -1, np.inf


@numba.njit(cache=True)
def _scan_neighbours(lane, list_lane, v, s, f, params, poses, occ_ptr, occ, front, rear, s_front, s_rear):
    for k in range(occ_ptr[list_lane], occ_ptr[list_lane + 1]):
        o = occ[k]
        if o == v:
            continue
        s_o, _ = lane_local(params[lane], poses, f[F_X, o], f[F_Y, o])
        if s <= s_o < s_front:
            front, s_front = o, s_o
        elif s_rear < s_o < s:
            rear, s_rear = o, s_o
    return front, rear, s_front, s_rear


@numba.njit(cache=True)
def neighbours(v, lane, f, params, poses, occ_ptr, occ, succ_ptr, succ, pred_ptr, pred):
    """``TrafficRoad.neighbour_vehicles``: front and rear vehicles of ``v`` on ``lane`` (its
    occupants and those of its successors and predecessors): ``(front, rear, s_front, s_rear, s)``,
    coordinates on ``lane`` [m], -1 for none."""
    s, _ = lane_local(params[lane], poses, f[F_X, v], f[F_Y, v])
    front, rear, s_front, s_rear = -1, -1, np.inf, -np.inf
    front, rear, s_front, s_rear = _scan_neighbours(lane, lane, v, s, f, params, poses, occ_ptr, occ,
                                                    front, rear, s_front, s_rear)
    for k in range(succ_ptr[lane], succ_ptr[lane + 1]):
        front, rear, s_front, s_rear = _scan_neighbours(lane, succ[k], v, s, f, params, poses, occ_ptr, occ,
                                                        front, rear, s_front, s_rear)
    for k in range(pred_ptr[lane], pred_ptr[lane + 1]):
        front, rear, s_front, s_rear = _scan_neighbours(lane, pred[k], v, s, f, params, poses, occ_ptr, occ,
                                                        front, rear, s_front, s_rear)
    return front, rear, s_front, s_rear, s


# --- decisions -----------------------------------------------------------------------------------------
@numba.njit(cache=True)
def he_idm(me, ego, front, f, i, params, poses):
    """highway-env's ``IDMVehicle.acceleration`` as vehicle ``me`` evaluates it for ``ego`` behind
    ``front`` (its own ``DELTA`` and ``TIME_WANTED``; gap along ``ego``'s lane; projected closing
    speed) [m/s2]; 0 without ego."""
    if ego < 0:
        return 0.0
    lane = i[I_LANE, ego]
    target = _clip(f[F_TARGET_SPEED, ego], 0.0, params[lane, P_SPEED_LIMIT])
    speed = f[F_SPEED, ego]
    acc = COMFORT_ACC_MAX * (1 - math.pow(max(speed, 0.0) / abs(not_zero(target)), f[F_DELTA, me]))
    if front >= 0:
        s_f, _ = lane_local(params[lane], poses, f[F_X, front], f[F_Y, front])
        s_e, _ = lane_local(params[lane], poses, f[F_X, ego], f[F_Y, ego])
        d = s_f - s_e
        ce, se = math.cos(f[F_HEADING, ego]), math.sin(f[F_HEADING, ego])
        vf = f[F_SPEED, front]
        dv = (speed * ce - vf * math.cos(f[F_HEADING, front])) * ce + (speed * se - vf * math.sin(f[F_HEADING, front])) * se
        ab = -COMFORT_ACC_MAX * COMFORT_ACC_MIN
        d_star = DISTANCE_WANTED + speed * f[F_TIME_HEADWAY, me] + speed * dv / (2 * math.sqrt(ab))
        acc -= COMFORT_ACC_MAX * (d_star / not_zero(d)) ** 2
    return acc


@numba.njit(cache=True)
def rebuild_route(v, lane, route, i, road, succ_ptr, succ, out):
    """``RouteVehicle.rebuild_route``: the route from ``lane`` following the roads of ``v``'s route
    where lanes connect, written to ``out``; returns its length."""
    out[0] = lane
    m = 1
    for k in range(1, i[I_ROUTE_LEN, v]):
        nxt_road = road[route[v, k]]
        found = -1
        for j in range(succ_ptr[out[m - 1]], succ_ptr[out[m - 1] + 1]):
            if road[succ[j]] == nxt_road:
                found = succ[j]
                break
        if found < 0:
            break
        out[m] = found
        m += 1
    return m


@numba.njit(cache=True)
def _set_route(v, route, i, buf, m):
    for k in range(m):
        route[v, k] = buf[k]
    for k in range(m, i[I_ROUTE_LEN, v]):
        route[v, k] = -1
    i[I_ROUTE_LEN, v] = m


@numba.njit(cache=True)
def desired_speed(v, f, i, route, params):
    """``RouteVehicle.desired_speed``: the lane's speed, anticipating slower lanes ahead [m/s]."""
    lane = i[I_LANE, v]
    factor = f[F_SPEED_FACTOR, v]
    v0 = factor * params[lane, P_SPEED_LIMIT]
    ahead = params[lane, P_LENGTH] - f[F_S, v]
    for k in range(1, i[I_ROUTE_LEN, v]):
        if ahead > SPEED_LOOKAHEAD:
            break
        idx = route[v, k]
        limit = factor * params[idx, P_SPEED_LIMIT]
        v0 = min(v0, math.sqrt(limit ** 2 + 2.0 * CURVE_DECELERATION * max(ahead, 0.0)))
        ahead += params[idx, P_LENGTH]
    return v0


@numba.njit(cache=True)
def mandatory_lane_change(v, i, road_first, road_index, road_count, succ_ptr, goal_reach):
    """``RouteVehicle.mandatory_lane_change``: the side lane to change to, or -1 (a goal no lane of the
    road reaches is dropped)."""
    lane = i[I_LANE, v]
    own, count, first = road_index[lane], road_count[lane], road_first[lane]
    goal = i[I_GOAL, v]
    if goal >= 0 and not goal_reach[goal, lane]:
        best = -1
        for j in range(count):
            if goal_reach[goal, first + j] and (best < 0 or abs(j - own) < abs(best - own)):
                best = j
        if best >= 0:
            return first + own + (1 if best > own else -1)
        i[I_GOAL, v] = -1
    if succ_ptr[lane + 1] > succ_ptr[lane]:
        return -1
    best = -1
    for j in range(count):
        if j != own and succ_ptr[first + j + 1] > succ_ptr[first + j] and (best < 0 or abs(j - own) < abs(best - own)):
            best = j
    if best < 0:
        return -1
    return first + own + (1 if best > own else -1)


@numba.njit(cache=True)
def lane_blocked(v, lane, f, params, poses, occ_ptr, occ, succ_ptr, succ, pred_ptr, pred):
    """``RouteVehicle._lane_blocked``: a vehicle on ``lane`` within ``ALONGSIDE_LENGTHS`` vehicle lengths alongside."""
    front, rear, s_front, s_rear, s = neighbours(v, lane, f, params, poses, occ_ptr, occ, succ_ptr, succ,
                                                 pred_ptr, pred)
    if front >= 0 and abs(s_front - s) < ALONGSIDE_LENGTHS * VEHICLE_LENGTH:
        return True
    return rear >= 0 and abs(s_rear - s) < ALONGSIDE_LENGTHS * VEHICLE_LENGTH


@numba.njit(cache=True)
def gap_accepted(v, lane, f, i, route, params, poses, occ_ptr, occ, succ_ptr, succ, pred_ptr, pred):
    """``RouteVehicle._gap_accepted``: nobody alongside, and neither ``v`` behind its new leader nor
    its new follower must brake harder than ``MERGE_MAX_BRAKING_IMPOSED``."""
    if lane_blocked(v, lane, f, params, poses, occ_ptr, occ, succ_ptr, succ, pred_ptr, pred):
        return False
    front, rear, s_front, s_rear, s = neighbours(v, lane, f, params, poses, occ_ptr, occ, succ_ptr, succ,
                                                 pred_ptr, pred)
    speed = f[F_SPEED, v]
    b_comf, th, delta = -COMFORT_ACC_MIN, f[F_TIME_HEADWAY, v], f[F_DELTA, v]
    if front >= 0:
        acc = idm(speed, desired_speed(v, f, i, route, params), True, s_front - s, speed - f[F_SPEED, front],
                  COMFORT_ACC_MAX, b_comf, DISTANCE_WANTED, th, delta)
        if acc < -MERGE_MAX_BRAKING_IMPOSED:
            return False
    if rear >= 0:
        rs = f[F_SPEED, rear]
        v0 = f[F_TARGET_SPEED, rear]
        if v0 == 0.0:
            v0 = rs
        acc = idm(rs, v0, True, s - s_rear, rs - speed, COMFORT_ACC_MAX, b_comf, DISTANCE_WANTED, th, delta)
        if acc < -MERGE_MAX_BRAKING_IMPOSED:
            return False
    return True


@numba.njit(cache=True)
def mobil(v, side, f, i, params, poses, occ_ptr, occ, succ_ptr, succ, pred_ptr, pred):
    """highway-env's ``IDMVehicle.mobil`` for a free route: the new follower must not brake harder than
    ``LANE_CHANGE_MAX_BRAKING_IMPOSED`` and the politeness-weighted gain must reach
    ``LANE_CHANGE_MIN_ACC_GAIN``."""
    new_front, new_rear, _, _, _ = neighbours(v, side, f, params, poses, occ_ptr, occ, succ_ptr, succ, pred_ptr, pred)
    new_following_a = he_idm(v, new_rear, new_front, f, i, params, poses)
    new_following_pred_a = he_idm(v, new_rear, v, f, i, params, poses)
    if new_following_pred_a < -LANE_CHANGE_MAX_BRAKING_IMPOSED:
        return False
    old_front, old_rear, _, _, _ = neighbours(v, i[I_LANE, v], f, params, poses, occ_ptr, occ, succ_ptr, succ,
                                              pred_ptr, pred)
    self_pred_a = he_idm(v, v, new_front, f, i, params, poses)
    self_a = he_idm(v, v, old_front, f, i, params, poses)
    old_following_a = he_idm(v, old_rear, v, f, i, params, poses)
    old_following_pred_a = he_idm(v, old_rear, old_front, f, i, params, poses)
    jerk = self_pred_a - self_a + f[F_POLITENESS, v] * (
        new_following_pred_a - new_following_a + old_following_pred_a - old_following_a)
    return not jerk < LANE_CHANGE_MIN_ACC_GAIN


@numba.njit(cache=True)
def change_lane_policy(v, f, i, route, params, poses, occ_ptr, occ, road, road_first, road_index, road_count,
                       succ_ptr, succ, pred_ptr, pred, goal_reach, buf):
    """``RouteVehicle.change_lane_policy``: abort a lane change with someone alongside, mandatory lane
    changes on gap acceptance, MOBIL every ``LANE_CHANGE_DELAY`` where the side lane follows the route."""
    lane, target = i[I_LANE, v], i[I_TARGET, v]
    if lane != target:
        if road[target] == road[lane] and lane_blocked(v, target, f, params, poses, occ_ptr, occ, succ_ptr, succ,
                                                       pred_ptr, pred):
            i[I_TARGET, v] = lane
            m = rebuild_route(v, lane, route, i, road, succ_ptr, succ, buf)
            _set_route(v, route, i, buf, m)
        return
    mandatory = mandatory_lane_change(v, i, road_first, road_index, road_count, succ_ptr, goal_reach)
    if mandatory >= 0:
        if gap_accepted(v, mandatory, f, i, route, params, poses, occ_ptr, occ, succ_ptr, succ, pred_ptr, pred):
            i[I_TARGET, v] = mandatory
        return
    if not LANE_CHANGE_DELAY < f[F_TIMER, v]:
        return
    f[F_TIMER, v] = 0.0
    s = f[F_S, v]
    if (params[lane, P_LENGTH] - s < MOBIL_LANE_END_DISTANCE or s < MOBIL_LANE_START_DISTANCE
            or abs(f[F_SPEED, v]) < MOBIL_MIN_SPEED):
        return
    for d in (-1, 1):
        j = road_index[lane] + d
        if not 0 <= j < road_count[lane]:
            continue
        side = road_first[lane] + j
        if rebuild_route(v, side, route, i, road, succ_ptr, succ, buf) < i[I_ROUTE_LEN, v]:
            continue
        if not lane_blocked(v, side, f, params, poses, occ_ptr, occ, succ_ptr, succ, pred_ptr, pred) and mobil(
                v, side, f, i, params, poses, occ_ptr, occ, succ_ptr, succ, pred_ptr, pred):
            i[I_TARGET, v] = side
            m = rebuild_route(v, side, route, i, road, succ_ptr, succ, buf)
            _set_route(v, route, i, buf, m)
            return


@numba.njit(cache=True)
def longitudinal(v, f, i, route, params, poses, occ_ptr, occ, road_first, road_index, road_count, succ_ptr,
                 goal_reach):
    """``RouteVehicle.longitudinal_acceleration`` [m/s2]; sets the target speed."""
    v0 = desired_speed(v, f, i, route, params)
    f[F_TARGET_SPEED, v] = v0
    speed, delta, th = f[F_SPEED, v], f[F_DELTA, v], f[F_TIME_HEADWAY, v]
    b_comf = -COMFORT_ACC_MIN
    lead, gap = leader(v, f, i, route, params, poses, occ_ptr, occ)
    closing = speed - f[F_SPEED, lead] * math.cos(f[F_HEADING, lead] - f[F_HEADING, v]) if lead >= 0 else 0.0
    acc = idm(speed, v0, lead >= 0, gap, closing, COMFORT_ACC_MAX, b_comf, DISTANCE_WANTED, th, delta)
    stop = f[F_STOP, v]
    lane = i[I_LANE, v]
    if (i[I_ROLE, v] == ROLE_BV and i[I_TARGET, v] == lane and succ_ptr[lane + 1] == succ_ptr[lane]
            and mandatory_lane_change(v, i, road_first, road_index, road_count, succ_ptr, goal_reach) >= 0):
        end = params[lane, P_LENGTH] - f[F_S, v] - LANE_END_MARGIN
        stop = end if math.isnan(stop) else min(stop, end)
    if not math.isnan(stop):
        virtual_gap = stop - STOP_MARGIN + DISTANCE_WANTED
        acc = min(acc, idm(speed, v0, True, virtual_gap, speed, COMFORT_ACC_MAX, b_comf, DISTANCE_WANTED, th, delta))
        room = max(stop - STOP_MARGIN, STOP_MIN_ROOM)
        required = speed ** 2 / (2.0 * room)
        if required > STOP_BRAKING_ONSET * -COMFORT_ACC_MIN:
            acc = min(acc, -STOP_BRAKING_FACTOR * required)
    acc = _clip(acc, -ACC_MAX, ACC_MAX)
    return max(acc, -max(speed, 0.0) / STOP_HORIZON)


@numba.njit(cache=True)
def route_steering(v, f, i, route, params, poses):
    """``RouteVehicle.steering_control``: lane keeping on the target lane, beyond its end on the next
    lane of the route [rad]."""
    target = i[I_TARGET, v]
    x, y = f[F_X, v], f[F_Y, v]
    s, _ = lane_local(params[target], poses, x, y)
    if s > params[target, P_LENGTH] and i[I_ROUTE_LEN, v] > 1 and target == route[v, 0]:
        target = route[v, 1]
    return lane_steering(params[target], poses, x, y, f[F_HEADING, v], f[F_SPEED, v])


# --- junctions -----------------------------------------------------------------------------------------
@numba.njit(cache=True)
def _next_junction_lane(v, f, i, route, params, reserved):
    lane = i[I_LANE, v]
    if reserved[lane]:
        return -1, 0.0
    offset = params[lane, P_LENGTH] - f[F_S, v]
    for k in range(1, min(3, i[I_ROUTE_LEN, v])):
        nxt = route[v, k]
        if reserved[nxt]:
            return nxt, offset
        offset += params[nxt, P_LENGTH]
    return -1, np.inf


@numba.njit(cache=True)
def _distance_to(v, lane, s, f, i, route, params):
    """``JunctionManager._distance_to``: distance of ``v`` along its route to ``s`` on ``lane``, NaN
    when ``lane`` is not its lane or one of the next two of its route."""
    own = i[I_LANE, v]
    if own == lane:
        return max(s - f[F_S, v], 0.0)
    start, end = -1, i[I_ROUTE_LEN, v]
    for k in range(end):
        if route[v, k] == own:
            start = k
            break
    offset = params[own, P_LENGTH] - f[F_S, v]
    if start < 0:
        return np.nan
    for k in range(start + 1, min(start + 3, end)):
        nxt = route[v, k]
        if nxt == lane:
            return offset + s
        offset += params[nxt, P_LENGTH]
    return np.nan


@numba.njit(cache=True)
def _major_traffic(n, lane, distance, speed, f, i, route, params, yields_ptr, yields, zones):
    for k in range(yields_ptr[lane], yields_ptr[lane + 1]):
        major = yields[k]
        s_minor, s_major = zones[k, 0], zones[k, 1]
        arrival = (distance + s_minor) / max(speed, YIELD_MIN_SPEED)
        for w in range(n):
            d = _distance_to(w, major, s_major, f, i, route, params)
            if not math.isnan(d) and (d < YIELD_DISTANCE or d / max(f[F_SPEED, w], 0.1) < arrival + YIELD_HEADWAY):
                return True
    return False


@numba.njit(cache=True)
def junction_update(n, step_no, f, i, route, params, reserved, mutual_ptr, mutual, minors_ptr, minors,
                    yields_ptr, yields, zones):
    """``JunctionManager.update``: refresh holders (``I_HOLDER``) and requests (``I_REQUEST``,
    ``I_REQUEST_STEP``), grant requests in arrival order and set the stop points (``F_STOP``) of the
    vehicles that must wait."""
    lanes = params.shape[0]
    held = np.zeros(lanes, dtype=np.int64)
    for v in range(n):
        h = i[I_HOLDER, v]
        if h < 0:
            continue
        on_route = False
        for k in range(i[I_ROUTE_LEN, v]):
            if route[v, k] == h:
                on_route = True
                break
        own = i[I_LANE, v]
        if i[I_EXTERNAL, v] or (own != h and not reserved[own] and not on_route):
            i[I_HOLDER, v] = -1
        else:
            held[h] += 1
    for v in range(n):
        if not i[I_EXTERNAL, v] or i[I_CRASHED, v]:
            continue
        own = i[I_LANE, v]
        if reserved[own]:
            held[own] += 1
        else:
            nxt, distance = _next_junction_lane(v, f, i, route, params, reserved)
            reach = max(EXTERNAL_ENTRY_DISTANCE, EXTERNAL_ENTRY_TIME * f[F_SPEED, v])
            if nxt >= 0 and distance < reach and f[F_SPEED, v] > 0.5:
                held[nxt] += 1
    for v in range(n):
        f[F_STOP, v] = np.nan
    # pending requests: (privileged, since step, -priority, distance, id)
    pend_v = np.empty(n, dtype=np.int64)
    pend_lane = np.empty(n, dtype=np.int64)
    pend_key = np.empty((n, 5))
    m = 0
    for v in range(n):
        if i[I_EXTERNAL, v] or i[I_HOLDER, v] >= 0 or i[I_CRASHED, v]:
            i[I_REQUEST, v] = -1
            continue
        own = i[I_LANE, v]
        if reserved[own]:
            i[I_HOLDER, v] = own
            held[own] += 1
            continue
        nxt, distance = _next_junction_lane(v, f, i, route, params, reserved)
        if nxt < 0 or distance > max(f[F_SPEED, v], 0.0) ** 2 / (2 * DECISION_BRAKING) + DECISION_MARGIN:
            i[I_REQUEST, v] = -1
            continue
        if i[I_REQUEST, v] != nxt:
            i[I_REQUEST, v] = nxt
            i[I_REQUEST_STEP, v] = step_no
        pend_v[m], pend_lane[m] = v, nxt
        pend_key[m, 0] = 0.0 if i[I_ROLE, v] == ROLE_AV else 1.0
        pend_key[m, 1] = i[I_REQUEST_STEP, v]
        pend_key[m, 2] = -params[nxt, P_PRIORITY]
        pend_key[m, 3] = distance
        pend_key[m, 4] = i[I_ID, v]
        m += 1
    order = np.arange(m)
    for a in range(1, m):  # insertion sort on the lexicographic key
        k = order[a]
        b = a - 1
        while b >= 0:
            o = order[b]
            less = False
            for c in range(5):
                if pend_key[k, c] != pend_key[o, c]:
                    less = pend_key[k, c] < pend_key[o, c]
                    break
            if not less:
                break
            order[b + 1] = o
            b -= 1
        order[b + 1] = k
    granted = held.copy()
    for a in range(m):
        v, lane, distance = pend_v[order[a]], pend_lane[order[a]], pend_key[order[a], 3]
        blocked = False
        for k in range(mutual_ptr[lane], mutual_ptr[lane + 1]):
            if held[mutual[k]] > 0:
                blocked = True
                break
        if not blocked:
            for k in range(minors_ptr[lane], minors_ptr[lane + 1]):
                if granted[minors[k]] > 0:
                    blocked = True
                    break
        if not blocked and yields_ptr[lane + 1] > yields_ptr[lane]:
            blocked = _major_traffic(n, lane, distance, f[F_SPEED, v], f, i, route, params, yields_ptr, yields, zones)
        if not blocked:
            i[I_HOLDER, v] = lane
            i[I_REQUEST, v] = -1
            granted[lane] += 1
        else:
            f[F_STOP, v] = max(distance - STOP_BEFORE_ENTRY, 0.0)
        held[lane] += 1


# --- lane bookkeeping ----------------------------------------------------------------------------------
@numba.njit(cache=True)
def _in_route(route, v, length, lane, upto):
    for k in range(min(length, upto)):
        if route[v, k] == lane:
            return k
    return -1


@numba.njit(cache=True)
def enter_lane(v, new, f, i, route, road, succ_ptr, succ, goal_reach, goal_route_ptr, goal_route_len, goal_routes,
               buf):
    """``RouteVehicle._enter_lane``: the route from the new lane (cut, rebuilt on a lane change, towards
    the goal when the new lane reaches it) and the target lane."""
    length = i[I_ROUTE_LEN, v]
    k = _in_route(route, v, length, new, length)
    if k >= 0:
        for j in range(length - k):
            route[v, j] = route[v, j + k]
        for j in range(length - k, length):
            route[v, j] = -1
        i[I_ROUTE_LEN, v] = length - k
    elif road[new] == road[route[v, 0]]:
        m = rebuild_route(v, new, route, i, road, succ_ptr, succ, buf)
        _set_route(v, route, i, buf, m)
        goal = i[I_GOAL, v]
        if goal >= 0 and goal_reach[goal, new] and route[v, m - 1] != goal and goal_route_len[goal, new] > 0:
            a, m = goal_route_ptr[goal, new], goal_route_len[goal, new]
            for j in range(m):
                buf[j] = goal_routes[a + j]
            _set_route(v, route, i, buf, m)
    else:
        buf[0] = new
        _set_route(v, route, i, buf, 1)
    i[I_LANE, v] = new
    target = i[I_TARGET, v]
    if _in_route(route, v, i[I_ROUTE_LEN, v], target, i[I_ROUTE_LEN, v]) < 0 and road[target] != road[new]:
        i[I_TARGET, v] = new


@numba.njit(cache=True)
def track_lane(v, f, i, route, params, poses, road, road_first, road_index, road_count, succ_ptr, succ,
               pred_ptr, pred, goal_reach, goal_route_ptr, goal_route_len, goal_routes, buf):
    """``RouteVehicle.on_state_update``: the closest lane (highway-env's distance with heading) among
    the current lane, its side lanes, its successors, the other branches of the fork it came from and
    the next route lane, keeping to the route
    within ``ROUTE_PREFERENCE``; then the lane coordinates."""
    current = i[I_LANE, v]
    x, y, h = f[F_X, v], f[F_Y, v], f[F_HEADING, v]
    cands = np.empty(24, dtype=np.int64)
    c = 0
    cands[c] = current
    c += 1
    for d in (-1, 1):
        j = road_index[current] + d
        if 0 <= j < road_count[current]:
            cands[c] = road_first[current] + j
            c += 1
    for k in range(succ_ptr[current], succ_ptr[current + 1]):
        if c < cands.size:
            cands[c] = succ[k]
            c += 1
    for k in range(pred_ptr[current], pred_ptr[current + 1]):  # the other branches of the fork it came from
        p = pred[k]
        for j in range(succ_ptr[p], succ_ptr[p + 1]):
            if succ[j] != current and c < cands.size:
                cands[c] = succ[j]
                c += 1
    length = i[I_ROUTE_LEN, v]
    if length > 1:
        present = False
        for k in range(c):
            if cands[k] == route[v, 1]:
                present = True
        if not present and c < cands.size:
            cands[c] = route[v, 1]
            c += 1
    best, best_d = -1, np.inf
    route_best, route_d = -1, np.inf
    for k in range(c):
        d = _distance_with_heading(params[cands[k]], poses, x, y, h)
        if d < best_d:
            best, best_d = cands[k], d
        if _in_route(route, v, length, cands[k], 2) >= 0 and d < route_d:
            route_best, route_d = cands[k], d
    if route_best >= 0 and route_d <= best_d + ROUTE_PREFERENCE:
        best = route_best
    if best != current:
        enter_lane(v, best, f, i, route, road, succ_ptr, succ, goal_reach, goal_route_ptr, goal_route_len,
                   goal_routes, buf)
    f[F_S, v], f[F_R, v] = lane_local(params[i[I_LANE, v]], poses, x, y)


# --- collisions ------------------------------------------------------------------------------------------
@numba.njit(cache=True)
def collisions(n, f, i):
    """``TrafficRoad.detect_collisions``: pairs ``(M, 2)`` of vehicle columns whose boxes overlap
    (touching counts), in order; both are marked crashed."""
    out = np.empty((max(n * 2, 1), 2), dtype=np.int64)
    m = 0
    for a in range(n):
        for b in range(a + 1, n):
            dx, dy = f[F_X, a] - f[F_X, b], f[F_Y, a] - f[F_Y, b]
            if math.sqrt(dx * dx + dy * dy) >= DIAGONAL:
                continue
            if not boxes_separated(f[F_X, a], f[F_Y, a], f[F_HEADING, a], VEHICLE_LENGTH, VEHICLE_WIDTH,
                              f[F_X, b], f[F_Y, b], f[F_HEADING, b], VEHICLE_LENGTH, VEHICLE_WIDTH):
                if m == out.shape[0]:
                    grown = np.empty((2 * m, 2), dtype=np.int64)
                    grown[:m] = out
                    out = grown
                out[m, 0], out[m, 1] = a, b
                m += 1
                i[I_CRASHED, a] = 1
                i[I_CRASHED, b] = 1
    return out[:m]


# --- the step ------------------------------------------------------------------------------------------
@numba.njit(cache=True)
def step(n, step_no, dt, f, i, route, params, poses, widths, road, road_first, road_index, road_count,
         succ_ptr, succ, pred_ptr, pred, reserved, mutual_ptr, mutual, minors_ptr, minors, yields_ptr, yields,
         zones, goal_reach, goal_route_ptr, goal_route_len, goal_routes):
    """One traffic step of ``n`` vehicles (see the module docstring); external vehicles
    (``I_EXTERNAL``) and CBVs follow the controls in ``F_ACC``/``F_STEER``.

    Returns:
        ``(collision pairs (M, 2) of columns, route remaining (n,) [m])``.
    """
    occ_ptr, occ = build_occupancy(n, f, i, params, poses, widths, road_first, road_index, road_count)
    junction_update(n, step_no, f, i, route, params, reserved, mutual_ptr, mutual, minors_ptr, minors,
                    yields_ptr, yields, zones)
    buf = np.empty(route.shape[1], dtype=np.int64)
    for v in range(n):
        if i[I_ROLE, v] == ROLE_CBV or i[I_EXTERNAL, v]:
            continue
        if i[I_CRASHED, v]:
            f[F_STEER, v], f[F_ACC, v] = 0.0, -f[F_SPEED, v]
            continue
        lane = i[I_LANE, v]
        if i[I_TARGET, v] == lane and i[I_ROUTE_LEN, v] > 1 and f[F_S, v] > params[lane, P_LENGTH] - VEHICLE_LENGTH / 2:
            i[I_TARGET, v] = route[v, 1]  # follow the road
        if i[I_LANE_CHANGE, v]:
            change_lane_policy(v, f, i, route, params, poses, occ_ptr, occ, road, road_first, road_index, road_count,
                               succ_ptr, succ, pred_ptr, pred, goal_reach, buf)
        steer = route_steering(v, f, i, route, params, poses)
        f[F_STEER, v] = _clip(steer, -MAX_STEERING_ANGLE, MAX_STEERING_ANGLE)
        f[F_ACC, v] = longitudinal(v, f, i, route, params, poses, occ_ptr, occ, road_first, road_index, road_count,
                                   succ_ptr, goal_reach)
    for v in range(n):
        if i[I_ROLE, v] != ROLE_CBV:
            f[F_TIMER, v] += dt
        acc, steer = f[F_ACC, v], f[F_STEER, v]
        if i[I_CRASHED, v]:
            steer, acc = 0.0, -f[F_SPEED, v]
        f[F_X, v], f[F_Y, v], f[F_HEADING, v], f[F_SPEED, v] = bicycle_scalar(
            f[F_X, v], f[F_Y, v], f[F_HEADING, v], f[F_SPEED, v], acc, steer, dt, VEHICLE_LENGTH)
        track_lane(v, f, i, route, params, poses, road, road_first, road_index, road_count, succ_ptr, succ,
                   pred_ptr, pred, goal_reach, goal_route_ptr, goal_route_len, goal_routes, buf)
    pairs = collisions(n, f, i)
    remaining = np.empty(n)
    for v in range(n):
        tail = 0.0
        for k in range(1, i[I_ROUTE_LEN, v]):
            tail += params[route[v, k], P_LENGTH]
        remaining[v] = params[route[v, 0], P_LENGTH] - f[F_S, v] + tail
    return pairs, remaining
