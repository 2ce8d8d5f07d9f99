"""Compiled inner loops (numba) of trajectory tracking, the bicycle model and rollouts.

These are the only implementations of the tracking controller and of the rollout loop: closed-loop
execution (:func:`rift_env.sim.tracking.track`) and forward simulation
(:func:`rift_env.sim.forward.forward_simulate`) both call them, so a candidate's first rolled-out state
is the closed loop's next state. The maths is documented in :mod:`rift_env.sim.tracking`; here it is
written once per vehicle and step, in loops that numba compiles (cached on disk after the first call).
The bicycle model (:func:`rift_env.sim.kinematics.bicycle_scalar`), the box test
(:func:`rift_env.sim.geometry.boxes_separated`) and the angle wrap come from their own modules.

``gains`` is a float64 array in the order of :data:`GAIN_FIELDS`.

:func:`speed_profiles` are the longitudinal profiles of the candidate lattice
(:mod:`rift_env.candidates`).

The last part holds the lane-geometry kernels of :mod:`rift_env.road`: the drivable-area test of
every highway-env lane class (:func:`lane_margins`, :func:`poly_margin_bounds`) and exact chord steps
along sine and poly lanes (:func:`sine_chord_walk`, :func:`polyline_chord_walk`).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from rift_env.sim.geometry import boxes_separated, wrap_to_pi
from rift_env.sim.kinematics import bicycle_scalar

GAIN_FIELDS = ("speed_kp", "speed_ki", "speed_kd", "integral_limit", "integral_band", "speed_horizon_s",
               "aim_gain", "aim_offset", "aim_min", "aim_max", "max_acceleration", "max_steering", "position_gain")
AHEAD_MIN = 0.5  # [m] planned points less than this far ahead of the vehicle are not aimed at


@numba.njit(cache=True, inline="always")
def _clip(x, lo, hi):
    return min(max(x, lo), hi)


@numba.njit(cache=True)
def track_scalar(x, y, h, v, traj, start, integral, prev_error, dt, gains, length):
    """Tracking commands of one vehicle following ``traj[start:]`` (``(T, C)`` world frame).

    Returns ``(acceleration, steering, integral, error)``.
    """
    n = traj.shape[0] - start
    channels = traj.shape[1]
    kp, ki, kd = gains[0], gains[1], gains[2]
    limit, band, horizon_s = gains[3], gains[4], gains[5]
    aim_gain, aim_offset, aim_min, aim_max = gains[6], gains[7], gains[8], gains[9]
    max_acc, max_steer, position_gain = gains[10], gains[11], gains[12]
    ch, sh = math.cos(h), math.sin(h)

    # speed reference: mean speed over the first horizon_s of the plan from now on; the plan's "now"
    # is the vehicle itself for a fresh plan (start 0), else the plan's point of the current time
    k = max(1, min(n, int(round(horizon_s / dt))))
    if channels >= 6:
        total = 0.0
        for i in range(k):
            total += math.hypot(traj[start + i, 4], traj[start + i, 5])
        v_ref = total / k
    else:
        px, py, path = (x, y, 0.0) if start == 0 else (traj[start - 1, 0], traj[start - 1, 1], 0.0)
        for i in range(k):
            qx, qy = traj[start + i, 0], traj[start + i, 1]
            path += math.hypot(qx - px, qy - py)
            px, py = qx, qy
        v_ref = path / (k * dt)
    if start > 0:  # a re-read plan: also close the gap to where the plan is now, along the heading
        ahead = (traj[start - 1, 0] - x) * ch + (traj[start - 1, 1] - y) * sh
        v_ref = max(v_ref + position_gain * ahead, 0.0)
    error = v_ref - v
    if abs(error) < band:
        integral = integral + error * dt
    integral = _clip(integral, -limit, limit)
    derivative = 0.0 if math.isnan(prev_error) else (error - prev_error) / dt
    acc = _clip(kp * error + ki * integral + kd * derivative, -max_acc, max_acc)
    acc = max(acc, -max(v, 0.0) / dt)  # brake to a stop, never reverse

    # aim point at path length aim_d along [position, traj[first], traj[first + 1], ...], where
    # traj[first] is the first planned point ahead of the vehicle (points it has passed are skipped)
    aim_d = _clip(aim_gain * max(v, 0.0) + aim_offset, aim_min, aim_max)
    first = start
    while first < traj.shape[0] - 1 and (traj[first, 0] - x) * ch + (traj[first, 1] - y) * sh < AHEAD_MIN:
        first += 1
    px, py, cum = x, y, 0.0
    ax, ay = x, y
    dx, dy = 0.0, 0.0  # last non-degenerate segment direction
    found = False
    if (traj[first, 0] - x) * ch + (traj[first, 1] - y) * sh < AHEAD_MIN:  # the whole plan is behind
        ax, ay, cum, found, n = x + aim_d * ch, y + aim_d * sh, aim_d, True, 0
    for i in range(first - start, n):
        qx, qy = traj[start + i, 0], traj[start + i, 1]
        seg = math.hypot(qx - px, qy - py)
        if seg > 1e-9:
            dx, dy = (qx - px) / seg, (qy - py) / seg
            if cum + seg >= aim_d:
                frac = (aim_d - cum) / seg
                ax, ay = px + frac * (qx - px), py + frac * (qy - py)
                found = True
                cum = aim_d
                break
        cum += seg
        px, py = qx, qy
    if not found:  # extend past the end along the last direction
        ax, ay = px + (aim_d - cum) * dx, py + (aim_d - cum) * dy
    steer = 0.0
    rx, ry = ax - x, ay - y
    dist = math.hypot(rx, ry)
    if cum > 0.5 and dist > 1e-6:
        bearing = math.atan2(ry, rx) - h
        kk = length / dist
        beta = math.atan2(kk * math.sin(bearing), 1.0 + kk * math.cos(bearing))
        beta = _clip(beta, -math.pi / 2 + 1e-3, math.pi / 2 - 1e-3)
        steer = _clip(math.atan(2.0 * math.tan(beta)), -max_steer, max_steer)
    return acc, steer, integral, error


@numba.njit(cache=True)
def track_batch(x, y, h, v, traj, integral, prev_error, dt, gains, length):
    """:func:`track_scalar` for ``N`` vehicles with trajectories ``(N, T, C)``."""
    n = x.shape[0]
    acc = np.empty(n)
    steer = np.empty(n)
    new_integral = np.empty(n)
    error = np.empty(n)
    for i in range(n):
        acc[i], steer[i], new_integral[i], error[i] = track_scalar(
            x[i], y[i], h[i], v[i], traj[i], 0, integral[i], prev_error[i], dt, gains, length)
    return acc, steer, new_integral, error


@numba.njit(cache=True)
def rollout(ego, traj, integral0, prev_error0, dt, gains, length, horizon):
    """Track each of ``G`` trajectories ``(G, T, C)`` from state ``ego`` (x, y, heading, speed).

    Step ``t`` follows ``traj[g, t:]`` (the plan, re-read from where time has come).

    Returns ``(states (G, H+1, 4), accelerations (G, H))``.
    """
    g_count = traj.shape[0]
    states = np.empty((g_count, horizon + 1, 4))
    accs = np.empty((g_count, horizon))
    for g in range(g_count):
        x, y, h, v = ego[0], ego[1], ego[2], ego[3]
        integral, prev = integral0, prev_error0
        states[g, 0, 0], states[g, 0, 1], states[g, 0, 2], states[g, 0, 3] = x, y, h, v
        for t in range(horizon):
            acc, steer, integral, prev = track_scalar(x, y, h, v, traj[g], t, integral, prev, dt, gains, length)
            x, y, h, v = bicycle_scalar(x, y, h, v, acc, steer, dt, length)
            accs[g, t] = acc
            states[g, t + 1, 0], states[g, t + 1, 1], states[g, t + 1, 2], states[g, t + 1, 3] = x, y, h, v
    return states, accs


@numba.njit(cache=True)
def rollout_collisions(states, length, width, nb_states, nb_length, nb_width, inflation):
    """Oriented-box overlap of the rollout states ``(G, H+1, 4)`` (steps 1..H) with the neighbours'
    forecast ``(N, H+1, 4)``, boxes scaled by ``inflation``: ``(G, H)`` bool."""
    g_count, horizon = states.shape[0], states.shape[1] - 1
    n = nb_states.shape[0]
    out = np.zeros((g_count, horizon), dtype=np.bool_)
    el, ew = length * inflation, width * inflation
    ego_r = math.hypot(el, ew) / 2.0
    reach2 = np.empty(n)  # squared centre distance beyond which two boxes cannot touch
    for j in range(n):
        reach2[j] = (ego_r + math.hypot(nb_length[j] * inflation, nb_width[j] * inflation) / 2.0) ** 2
    for g in range(g_count):
        for t in range(horizon):
            x, y, h = states[g, t + 1, 0], states[g, t + 1, 1], states[g, t + 1, 2]
            for j in range(n):
                ox, oy = nb_states[j, t + 1, 0], nb_states[j, t + 1, 1]
                if (ox - x) ** 2 + (oy - y) ** 2 > reach2[j]:
                    continue
                nl, nw = nb_length[j] * inflation, nb_width[j] * inflation
                if not boxes_separated(x, y, h, el, ew, ox, oy, nb_states[j, t + 1, 2], nl, nw):
                    out[g, t] = True
                    break
    return out


@numba.njit(cache=True)
def line_errors(states, lines, line_valid, line_of):
    """Signed lateral offset (left > 0) and heading error of rollout states ``(G, H+1, 4)``, steps 1..H,
    against the nearest point of each candidate's reference line ``lines[line_of[g]]`` ``(P, 4)``."""
    g_count, horizon = states.shape[0], states.shape[1] - 1
    points = lines.shape[1]
    offset = np.empty((g_count, horizon))
    error = np.empty((g_count, horizon))
    for g in range(g_count):
        r = line_of[g]
        for t in range(horizon):
            x, y, h = states[g, t + 1, 0], states[g, t + 1, 1], states[g, t + 1, 2]
            best, best_d = 0, np.inf
            for p in range(points):
                if not line_valid[r, p]:
                    continue
                d = (x - lines[r, p, 0]) ** 2 + (y - lines[r, p, 1]) ** 2
                if d < best_d:
                    best, best_d = p, d
            c, s = lines[r, best, 2], lines[r, best, 3]
            offset[g, t] = -s * (x - lines[r, best, 0]) + c * (y - lines[r, best, 1])
            error[g, t] = wrap_to_pi(h - math.atan2(s, c))
    return offset, error


@numba.njit(cache=True)
def forecast(neighbours, horizon, dt, length):
    """Neighbours ``(N, 6)`` (x, y, heading, speed, acceleration, steering) with constant controls and
    speed clamped at 0: ``(N, H+1, 4)``."""
    n = neighbours.shape[0]
    out = np.empty((n, horizon + 1, 4))
    for j in range(n):
        x, y, h, v = neighbours[j, 0], neighbours[j, 1], neighbours[j, 2], neighbours[j, 3]
        acc, steer = neighbours[j, 4], neighbours[j, 5]
        out[j, 0, 0], out[j, 0, 1], out[j, 0, 2], out[j, 0, 3] = x, y, h, v
        for t in range(horizon):
            x, y, h, v = bicycle_scalar(x, y, h, v, acc, steer, dt, length[j])
            v = max(v, 0.0)
            out[j, t + 1, 0], out[j, t + 1, 1], out[j, t + 1, 2], out[j, t + 1, 3] = x, y, h, v
    return out


@numba.njit(cache=True)
def nearest_lines(traj, lines, line_valid, line_mask, stride):
    """Per candidate ``(G, T, C)``, the valid line with the smallest mean distance from every
    ``stride``-th trajectory point to the line's nearest point: ``(G,)``."""
    g_count = traj.shape[0]
    out = np.zeros(g_count, dtype=np.int64)
    for g in range(g_count):
        best_cost = np.inf
        for r in range(lines.shape[0]):
            if not line_mask[r]:
                continue
            cost, count = 0.0, 0
            for i in range(0, traj.shape[1], stride):
                best_d = np.inf
                for p in range(lines.shape[1]):
                    if line_valid[r, p]:
                        d = (traj[g, i, 0] - lines[r, p, 0]) ** 2 + (traj[g, i, 1] - lines[r, p, 1]) ** 2
                        best_d = min(best_d, d)
                cost += math.sqrt(best_d)
                count += 1
            cost /= max(count, 1)
            if cost < best_cost:
                best_cost, out[g] = cost, r
    return out


# --- lane geometry of every highway-env lane class ----------------------------------------------------
# Lane kinds of :func:`lane_margins` (rows of ``params``, ``(L, LANE_PARAMS)``):
#   0 straight: start x, y, direction x, y, length, half width
#   1 circular: centre x, y, radius, start phase, direction (+-1), length, half width
#   2 sine:     start x, y, direction x, y, length, half width, amplitude, pulsation, phase
#   3 poly:     first pose, pose count, length, first width, width count (0: fixed), half width,
#               bounding box x min, y min, x max, y max of the points the lane can contain
# Poly lanes read ``poses`` ``(P, 5)`` (x, y, unit direction x, y, s of highway-env's 1 m curve poses)
# and ``widths`` ``(W,)`` (``PolyLane.width_samples``).
LANE_PARAMS = 10
KIND_STRAIGHT, KIND_CIRCULAR, KIND_SINE, KIND_POLY = 0, 1, 2, 3
CHORD_TOL = 1e-13  # relative tolerance of the chord-step root finding (of the spacing, its square)


@numba.njit(cache=True)
def speed_profiles(v0, targets, steps, dt, accel, decel):
    """Distances travelled ``(M, steps)`` at times ``dt, 2 dt, ...`` going from ``v0`` to each target speed
    ``(M,)`` at ``accel`` (speeding up) or ``decel`` (slowing down), then holding it (trapezoidal sums)."""
    out = np.empty((targets.size, steps))
    for m in range(targets.size):
        target = targets[m]
        v = max(v0, 0.0)
        s = 0.0
        for t in range(steps):
            rate = accel if target > v else -decel
            v_next = min(v + rate * dt, target) if rate > 0 else max(v + rate * dt, target)
            s += 0.5 * (v + v_next) * dt
            v = v_next
            out[m, t] = s
    return out


@numba.njit(cache=True)
def poly_frenet(x, y, poses, first, count):
    """highway-env's ``LinearSpline2D.cartesian_to_frenet`` of one point: ``(s, r)`` [m].

    The last pose ``k`` (scanning from the end) the point is not behind gives
    ``s = s_k + n_k . (p - P_k)`` and ``r = o_k . (p - P_k)``; pose 0 when it is behind all others.
    """
    k = 0
    for j in range(count - 1, 0, -1):
        q = first + j
        if poses[q, 2] * (x - poses[q, 0]) + poses[q, 3] * (y - poses[q, 1]) >= 0.0:
            k = j
            break
    q = first + k
    dx, dy = x - poses[q, 0], y - poses[q, 1]
    s = poses[q, 4] + (poses[q, 2] * dx + poses[q, 3] * dy)
    r = -poses[q, 3] * dx + poses[q, 2] * dy
    return s, r


@numba.njit(cache=True, inline="always")
def _poly_half_width(s, p, widths):
    count = int(p[4])
    if count == 0:
        return p[5]
    first = int(p[3])
    if s < 0.0:
        return widths[first] / 2.0
    if s > count - 1:
        return widths[first + count - 1] / 2.0
    return widths[first + int(s)] / 2.0


@numba.njit(cache=True, inline="always")
def _lane_margin(x, y, p, k, poses, widths):
    """The signed margin of point ``(x, y)`` inside one lane (kind ``k``, its ``params`` row ``p``);
    ``-inf`` outside a poly lane's bounding box."""
    if k == KIND_STRAIGHT:
        dx, dy = x - p[0], y - p[1]
        s = dx * p[2] + dy * p[3]
        r = -dx * p[3] + dy * p[2]
        return min(min(s, p[4] - s), p[5] - abs(r))
    if k == KIND_CIRCULAR:
        dx, dy = x - p[0], y - p[1]
        phi = math.atan2(dy, dx)
        phi = p[3] + wrap_to_pi(phi - p[3])
        s = p[4] * (phi - p[3]) * p[2]
        r = p[4] * (p[2] - math.hypot(dx, dy))
        return min(min(s, p[5] - s), p[6] - abs(r))
    if k == KIND_SINE:
        dx, dy = x - p[0], y - p[1]
        s = dx * p[2] + dy * p[3]
        r = (-dx * p[3] + dy * p[2]) - p[6] * math.sin(p[7] * s + p[8])
        return min(min(s, p[4] - s), p[5] - abs(r))
    if x < p[6] or y < p[7] or x > p[8] or y > p[9]:
        return -np.inf  # outside every point a poly lane can hold
    s, r = poly_frenet(x, y, poses, int(p[0]), int(p[1]))
    return min(min(s, p[2] - s), _poly_half_width(s, p, widths) - abs(r))


@numba.njit(cache=True)
def lane_margins(xy, kind, params, poses, widths):
    """Max over lanes of the signed margin inside the lane surface, ``min(s, length - s, w(s)/2 - |r|)``
    in each lane's own coordinates (highway-env's ``local_coordinates``), for points ``(N, 2)``:
    ``(N,)`` [m], >= 0 exactly on a lane. Lane kinds and ``params`` rows as described above."""
    n = xy.shape[0]
    out = np.full(n, -np.inf)
    for i in range(n):
        x, y = xy[i, 0], xy[i, 1]
        best = -np.inf
        for lane in range(kind.shape[0]):
            m = _lane_margin(x, y, params[lane], kind[lane], poses, widths)
            if m > best:
                best = m
        out[i] = best
    return out


@numba.njit(cache=True)
def on_any_lane(xy, kind, params, poses, widths, boxes):
    """``lane_margins(...) >= 0`` for points ``(N, 2)``, the lanes tried in order until one holds the
    point, skipping those whose bounding box ``boxes`` ``(L, 4)`` (x min, y min, x max, y max, already
    widened beyond rounding) excludes it: ``(N,)`` bool, the same as the margins' test."""
    n = xy.shape[0]
    out = np.zeros(n, dtype=np.bool_)
    for i in range(n):
        x, y = xy[i, 0], xy[i, 1]
        for lane in range(kind.shape[0]):
            b = boxes[lane]
            if x < b[0] or y < b[1] or x > b[2] or y > b[3]:
                continue
            if _lane_margin(x, y, params[lane], kind[lane], poses, widths) >= 0.0:
                out[i] = True
                break
    return out


@numba.njit(cache=True)
def poly_local_coordinates(xy, poses):
    """:func:`poly_frenet` of points ``(N, 2)`` on one lane's poses ``(P, 5)``: ``(s (N,), r (N,))``."""
    n = xy.shape[0]
    s = np.empty(n)
    r = np.empty(n)
    for i in range(n):
        s[i], r[i] = poly_frenet(xy[i, 0], xy[i, 1], poses, 0, poses.shape[0])
    return s, r


@numba.njit(cache=True)
def poly_margin_bounds(centres, h, poses, length, widths, half):
    """Lower and upper bounds of a poly lane's margin over square cells (centres ``(N, 2)``, half
    diagonal ``h`` [m]): ``(lo (N,), hi (N,))``.

    Within a cell the pose highway-env picks can change; the poses it may pick are those with
    ``n_k . (c - P_k) >= -h`` from the last pose the whole cell is ahead of (``>= h``) on. In a pose's
    frame ``s`` and ``r`` move by at most ``h``; ``widths`` (``(W,)``, empty: fixed ``half``) bound the
    half width over the reachable ``s``.
    """
    n = centres.shape[0]
    count = poses.shape[0]
    lo = np.empty(n)
    hi = np.empty(n)
    for i in range(n):
        x, y = centres[i, 0], centres[i, 1]
        floor_k = 0
        for j in range(count - 1, 0, -1):
            if poses[j, 2] * (x - poses[j, 0]) + poses[j, 3] * (y - poses[j, 1]) >= h:
                floor_k = j
                break
        low, high = np.inf, -np.inf
        for k in range(floor_k, count):
            dx, dy = x - poses[k, 0], y - poses[k, 1]
            a = poses[k, 2] * dx + poses[k, 3] * dy
            if k > 0 and a < -h:
                continue
            if k == 0 and floor_k > 0:
                continue
            b = abs(-poses[k, 3] * dx + poses[k, 2] * dy)
            s_lo, s_hi = poses[k, 4] + a - h, poses[k, 4] + a + h
            if widths.shape[0] == 0:
                w_lo, w_hi = half, half
            else:
                j_lo = 0 if s_lo < 0.0 else min(int(s_lo), widths.shape[0] - 1)
                j_hi = 0 if s_hi < 0.0 else min(int(s_hi), widths.shape[0] - 1)
                if s_hi > widths.shape[0] - 1:
                    j_hi = widths.shape[0] - 1
                w_lo, w_hi = np.inf, -np.inf
                for j in range(j_lo, j_hi + 1):
                    w_lo = min(w_lo, widths[j] / 2.0)
                    w_hi = max(w_hi, widths[j] / 2.0)
            low = min(low, min(min(s_lo, length - s_hi), w_lo - (b + h)))
            high = max(high, min(min(s_hi, length - s_lo), w_hi - max(b - h, 0.0)))
        lo[i], hi[i] = low, high
    return lo, hi


@numba.njit(cache=True)
def sine_chord_walk(s0, s_end, spacing, n, amplitude, pulsation, phase):
    """Up to ``n`` longitudinal coordinates of a ``SineLane`` after ``s0``, each exactly ``spacing``
    (Euclidean, centre line) from the previous one and not beyond ``s_end``: ``(K,)`` [m].

    In the lane's base frame the centre is ``(s, A sin(w s + phase))``; the step ``d`` solves
    ``d^2 + (y(s + d) - y(s))^2 = spacing^2`` by Newton's method safeguarded by bisection on
    ``[spacing / sqrt(1 + (A w)^2), spacing]``, which holds every root.
    """
    out = np.empty(n)
    k = 0
    s = s0
    slope = abs(amplitude * pulsation)
    target = spacing * spacing
    while k < n:
        y0 = amplitude * math.sin(pulsation * s + phase)
        lo = spacing / math.sqrt(1.0 + slope * slope)
        hi = spacing
        d = lo
        for _ in range(100):
            dy = amplitude * math.sin(pulsation * (s + d) + phase) - y0
            f = d * d + dy * dy - target
            if abs(f) <= CHORD_TOL * target:
                break
            if f < 0.0:
                lo = d
            else:
                hi = d
            df = 2.0 * d + 2.0 * dy * amplitude * pulsation * math.cos(pulsation * (s + d) + phase)
            step = d - f / df if df > 0.0 else 0.5 * (lo + hi)
            d = step if lo < step < hi else 0.5 * (lo + hi)
            if hi - lo <= CHORD_TOL * spacing:
                break
        if s + d > s_end:
            break
        s = s + d
        out[k] = s
        k += 1
    return out[:k]


@numba.njit(cache=True)
def polyline_chord_walk(knots_s, knots_xy, s0, s_end, spacing, n):
    """Up to ``n`` arc lengths along a polyline (knots ``(M,)`` [m], ``(M, 2)``) after ``s0``, each
    where the polyline first leaves the circle of radius ``spacing`` around the previous point (exactly
    ``spacing`` away, Euclidean), not beyond ``s_end``: ``(K,)`` [m]."""
    out = np.empty(n)
    m = knots_s.shape[0]
    k = 0
    s = s0
    seg = 0
    while seg < m - 2 and knots_s[seg + 1] <= s:
        seg += 1
    target = spacing * spacing
    while k < n:
        # the previous point Q, on segment ``seg``
        span = knots_s[seg + 1] - knots_s[seg]
        t0 = (s - knots_s[seg]) / span if span > 0.0 else 0.0
        qx = knots_xy[seg, 0] + t0 * (knots_xy[seg + 1, 0] - knots_xy[seg, 0])
        qy = knots_xy[seg, 1] + t0 * (knots_xy[seg + 1, 1] - knots_xy[seg, 1])
        found = False
        j = seg
        ax, ay, sa = qx, qy, s
        while j < m - 1:
            bx, by, sb = knots_xy[j + 1, 0], knots_xy[j + 1, 1], knots_s[j + 1]
            if (bx - qx) ** 2 + (by - qy) ** 2 >= target:
                ex, ey = bx - ax, by - ay
                a = ex * ex + ey * ey
                b = (ax - qx) * ex + (ay - qy) * ey
                c = (ax - qx) ** 2 + (ay - qy) ** 2 - target
                t = (-b + math.sqrt(max(b * b - a * c, 0.0))) / a if a > 0.0 else 0.0
                t = min(max(t, 0.0), 1.0)
                s_new = sa + t * (sb - sa)
                found = True
                break
            ax, ay, sa = bx, by, sb
            j += 1
        if not found or s_new > s_end:
            break
        s, seg = s_new, j
        out[k] = s
        k += 1
    return out[:k]


SEGMENT_STRAIGHT = 0
SEGMENT_CIRCULAR = 1


@numba.njit(cache=True, inline="always")
def _segment_point(kind, origin, direction, lateral, radius, turn, phase, k, u):
    """highway-env's ``position(u, 0)`` of segment ``k`` (a straight or circular lane)."""
    if kind[k] == SEGMENT_STRAIGHT:
        return (origin[k, 0] + u * direction[k, 0] + 0.0 * lateral[k, 0],
                origin[k, 1] + u * direction[k, 1] + 0.0 * lateral[k, 1])
    phi = turn[k] * u / radius[k] + phase[k]
    rad = radius[k] - 0.0 * turn[k]
    return origin[k, 0] + rad * math.cos(phi), origin[k, 1] + rad * math.sin(phi)


@numba.njit(cache=True)
def path_equidistant(kind, s_from, s_to, starts, origin, direction, lateral, radius, turn, phase, heading, step, d0, n,
                     spacing):
    """``LanePath.sample_poses`` of a path of straight and circular lanes (no connectors): up to ``n``
    points from ``d0``, consecutive ones exactly ``spacing`` apart, with their headings.

    Per segment ``k`` (``S`` of them): ``kind`` (:data:`SEGMENT_STRAIGHT` or :data:`SEGMENT_CIRCULAR`),
    its first and last lane coordinates ``s_from`` and ``s_to`` (the lane's length), and ``starts`` ``(S+1,)`` the path distance at each segment
    start; a straight lane's ``origin`` (start), ``direction`` and ``lateral`` (unit vectors) and
    ``heading``; a circular lane's ``origin`` (centre), ``radius``, ``turn`` (+-1) and ``phase`` (start
    phase); ``step`` the lane's chord step for ``spacing`` (``rift_env.road.geometry.chord_step``).
    Within a lane the points step by ``step``; across a joint the next point is where a later lane leaves
    the circle of radius ``spacing`` around the previous one (line-circle and circle-circle
    intersections), as ``LanePath._equidistant`` and ``_segment_exit`` compute them, float for float.

    Returns:
        ``(distances (K,), points (K, 2), headings (K,))``, ``K <= n``.
    """
    n_seg = kind.shape[0]
    length = starts[n_seg]
    ds = np.empty(max(n, 1))
    d = min(max(d0, 0.0), length)
    ds[0] = d
    count = 1
    j = min(max(np.searchsorted(starts, d, side="right") - 1, 0), n_seg - 1)
    while count < n:
        last = ds[count - 1]
        room = int(math.floor((starts[j + 1] - last) / step[j] + 1e-12))
        if room > 0:
            k_max = min(room, n - count)
            for i in range(1, k_max + 1):
                ds[count] = last + step[j] * float(i)
                count += 1
            continue
        # the previous point, on the segment of its own distance
        kq = min(max(np.searchsorted(starts, last, side="right") - 1, 0), n_seg - 1)
        qx, qy = _segment_point(kind, origin, direction, lateral, radius, turn, phase, kq,
                                last - starts[kq] + s_from[kq])
        found = False
        d_next = 0.0
        for k in range(j, n_seg):
            lo = last - starts[j] + s_from[j] if k == j else s_from[k]
            hi = s_to[k]
            u = -1.0
            ok = False
            if kind[k] == SEGMENT_STRAIGHT:
                ax = origin[k, 0] + lo * direction[k, 0] - qx
                ay = origin[k, 1] + lo * direction[k, 1] - qy
                b = ax * direction[k, 0] + ay * direction[k, 1]
                c = (ax * ax + ay * ay) - spacing * spacing
                t = -b + math.sqrt(max(b * b - c, 0.0))
                if lo + t <= hi:
                    u, ok = lo + t, True
            else:
                dx, dy = origin[k, 0] - qx, origin[k, 1] - qy
                dist = math.sqrt(dx * dx + dy * dy)
                if dist > 0.0:
                    kappa = (spacing * spacing - radius[k] * radius[k] - dist * dist) / (2.0 * radius[k] * dist)
                    if abs(kappa) <= 1.0:
                        psi, half = math.atan2(dy, dx), math.acos(kappa)
                        phi0 = turn[k] * lo / radius[k] + phase[k]
                        two_pi = 2 * math.pi
                        first = (turn[k] * (psi + 1.0 * half - phi0)) % two_pi
                        second = (turn[k] * (psi + -1.0 * half - phi0)) % two_pi
                        s = lo + min(first, second) * radius[k]
                        if s <= hi:
                            u, ok = s, True
            if ok:
                d_next = starts[k] + u - s_from[k]
                j = k
                found = True
                break
        if not found:
            break
        ds[count] = d_next
        count += 1
    ds = ds[:min(count, n)]
    points, headings = path_poses(kind, s_from, starts, origin, direction, lateral, radius, turn, phase, heading, ds)
    return ds, points, headings


@numba.njit(cache=True)
def path_poses(kind, s_from, starts, origin, direction, lateral, radius, turn, phase, heading, d):
    """``LanePath.poses`` of a path of straight and circular lanes (the segment arrays of
    :func:`path_equidistant`): the points ``(N, 2)`` and headings ``(N,)`` at path distances ``d`` ``(N,)``,
    the end lanes extended beyond the path's ends."""
    n_seg = kind.shape[0]
    points = np.empty((d.shape[0], 2))
    headings = np.empty(d.shape[0])
    for m in range(d.shape[0]):
        k = min(max(np.searchsorted(starts, d[m], side="right") - 1, 0), n_seg - 1)
        u = d[m] - starts[k] + s_from[k]
        points[m, 0], points[m, 1] = _segment_point(kind, origin, direction, lateral, radius, turn, phase, k, u)
        if kind[k] == SEGMENT_STRAIGHT:
            headings[m] = heading[k]
        else:
            headings[m] = turn[k] * u / radius[k] + phase[k] + math.pi / 2 * turn[k]
    return points, headings


@numba.njit(cache=True)
def segment_distances(points, centres, radii, origin, radius):
    """The distance [m] from ``origin`` ``(2,)`` to the nearest point of each map segment
    (``points (P, K, 2)``), ``inf`` for a segment whose bounding circle (``centres (P, 2)``, ``radii
    (P,)``) lies more than ``radius + 1e-6`` away: ``MapPolylines.near``'s arithmetic, float for float.
    """
    n_seg, n_pts = points.shape[0], points.shape[1]
    out = np.full(n_seg, np.inf)
    for p in range(n_seg):
        cx, cy = centres[p, 0] - origin[0], centres[p, 1] - origin[1]
        if math.sqrt(cx * cx + cy * cy) - radii[p] > radius + 1e-6:
            continue
        best = np.inf
        for k in range(n_pts):
            dx, dy = points[p, k, 0] - origin[0], points[p, k, 1] - origin[1]
            d = math.sqrt(dx * dx + dy * dy)
            if d < best:
                best = d
        out[p] = best
    return out


@numba.njit(cache=True)
def max_point_distance(a, b, count):
    """The largest distance [m] between the first ``count`` corresponding points of ``a`` and ``b``
    (rows x, y, ...): ``max(norm(a[:count, :2] - b[:count, :2], axis=1))``, float for float; ``-inf``
    for ``count = 0``."""
    best = -np.inf
    for n in range(count):
        dx, dy = a[n, 0] - b[n, 0], a[n, 1] - b[n, 1]
        d = math.sqrt(dx * dx + dy * dy)
        if d > best:
            best = d
    return best


@numba.njit(cache=True, inline="always")
def _to_segment(px, py, sx, sy, ex, ey, eps):
    """The point of segment ``s -> e`` nearest to ``p``."""
    dx, dy = ex - sx, ey - sy
    t = ((px - sx) * dx + (py - sy) * dy) / max(dx * dx + dy * dy, eps)
    c = min(max(t, 0.0), 1.0)
    return sx + c * dx, sy + c * dy


@numba.njit(cache=True)
def outline_separation(ca, cb, eps):
    """``rift_env.metrics.interaction.box_separation`` of boxes given by their corners ``ca``, ``cb``
    ``(N, 4, 2)``: the shortest of the 16 (vertex of a, edge of b) and 16 (vertex of b, edge of a)
    separations, the first in that order on ties, float for float. Returns ``(dist (N,), sep (N, 2))``."""
    n = ca.shape[0]
    dist = np.empty(n)
    sep = np.empty((n, 2))
    for m in range(n):
        best, bx, by = np.inf, 0.0, 0.0
        first = True
        for side in range(2):
            for i in range(4):
                for j in range(4):
                    k = (j + 1) % 4
                    if side == 0:
                        px, py = ca[m, i, 0], ca[m, i, 1]
                        qx, qy = _to_segment(px, py, cb[m, j, 0], cb[m, j, 1], cb[m, k, 0], cb[m, k, 1], eps)
                        x, y = qx - px, qy - py
                    else:
                        px, py = cb[m, i, 0], cb[m, i, 1]
                        qx, qy = _to_segment(px, py, ca[m, j, 0], ca[m, j, 1], ca[m, k, 0], ca[m, k, 1], eps)
                        x, y = px - qx, py - qy
                    d = math.sqrt(x * x + y * y)
                    if first or d < best:
                        best, bx, by, first = d, x, y, False
        dist[m], sep[m, 0], sep[m, 1] = best, bx, by
    return dist, sep


@numba.njit(cache=True)
def agent_history_rows(frames, rows, now, t_max, ox, oy, h0, c, s, lengths, widths, history, history_mask):
    """Write the history frames ``(F, 7)`` (step, x, y, heading, speed, acceleration, steering) of the
    agents ``rows`` ``(F,)`` into ``history`` ``(A, T, 8)`` (float32: x, y in the frame at ``(ox, oy)``
    with heading ``h0``, whose cosine and sine are ``c`` and ``s``; cos and sin of the relative heading;
    the velocity in that frame; length and width) and ``history_mask`` ``(A, T)``, frame ``step`` at
    column ``t_max - 1 - (now - step)``; frames outside the window are skipped. The observation's array
    arithmetic, float for float."""
    for n in range(frames.shape[0]):
        col = t_max - 1 - int(now - frames[n, 0])
        if col < 0 or col >= t_max:
            continue
        r = rows[n]
        dx, dy = frames[n, 1] - ox, frames[n, 2] - oy
        rel = frames[n, 3] - h0
        cr, sr = math.cos(rel), math.sin(rel)
        history[r, col, 0] = c * dx + s * dy
        history[r, col, 1] = (-s) * dx + c * dy
        history[r, col, 2] = cr
        history[r, col, 3] = sr
        history[r, col, 4] = frames[n, 4] * cr
        history[r, col, 5] = frames[n, 4] * sr
        history[r, col, 6] = lengths[r]
        history[r, col, 7] = widths[r]
        history_mask[r, col] = 1.0
