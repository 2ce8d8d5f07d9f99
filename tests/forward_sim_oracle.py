"""A pure-Python oracle of the forward simulation, for the tests and for ``benchmarks/bench_forward_sim.py``.

:func:`reference_rollout` recomputes what :func:`rift_env.sim.forward.forward_simulate` computes, as a
straightforward per-candidate, per-step loop: ``math`` on floats, no compiled kernel and no
vectorisation, with the drivable area and the reward model called once per point / step on scalars.
It takes the same arguments as ``forward_simulate`` (without ``line_of``: every candidate is scored
against its nearest valid line) and returns a dict of arrays shaped like
:class:`~rift_env.sim.forward.RolloutResult`'s fields. :func:`compare` checks a ``RolloutResult``
against it, with the tolerances the project requires.

The helpers are the oracle's own versions of the library's pieces: :func:`py_bicycle` (highway-env's
``Vehicle.step``), :func:`py_track` (the tracking controller of :mod:`rift_env.sim.tracking`),
:func:`py_boxes_overlap` (separating axes of oriented boxes) and :func:`py_nearest_point`.

``rift_env`` is imported inside the functions only, so that importing this module imports neither
``rift_env`` nor numba (the benchmark chooses numba's cache directory before numba is imported).

Example:
    With the ``tests`` folder on ``sys.path`` (pytest puts it there: ``tests/conftest.py``)::

        from forward_sim_oracle import compare, reference_rollout

        args = (snapshot, trajectories, lines, line_valid, line_mask, drivable, reward_model, config, gains)
        ok, report = compare(forward_simulate(*args), reference_rollout(*args))
        assert ok, "\n".join(report)
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from rift_env.rewards import RewardModel
    from rift_env.road.drivable import DrivableArea
    from rift_env.sim.forward import ForwardConfig, RolloutResult, SceneSnapshot
    from rift_env.sim.tracking import TrackingGains

MAX_SPEED, MIN_SPEED = 40.0, -40.0  # highway-env Vehicle.MAX_SPEED / MIN_SPEED
TOLERANCE = 1e-9
"""Largest absolute difference allowed in the float fields (yaw acceleration: :data:`YAW_TOLERANCE`)."""
YAW_TOLERANCE = 1e-6
"""Yaw acceleration divides heading differences by ``dt**2``, so its rounding is larger."""
FLOAT_FIELDS = ("states", "neighbour_states", "returns", "rewards", "lateral_offset", "heading_error",
                "longitudinal_acceleration", "lateral_acceleration", "yaw_acceleration")
"""The float fields :func:`compare` checks to a tolerance, in its report's order."""
EXACT_FIELDS = ("collision", "offroad", "first_collision", "reference_line")
"""The bool and int fields :func:`compare` checks for equality."""


def _clip(x: float, lo: float, hi: float) -> float:
    return min(max(x, lo), hi)


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def py_bicycle(x: float, y: float, h: float, v: float, acc: float, steer: float, dt: float, length: float):
    """highway-env's ``Vehicle.step``: explicit Euler with the old speed and heading.

    Returns:
        ``(x, y, heading, speed)`` after the step.
    """
    if v > MAX_SPEED:
        acc = min(acc, MAX_SPEED - v)
    elif v < MIN_SPEED:
        acc = max(acc, MIN_SPEED - v)
    beta = math.atan(0.5 * math.tan(steer))
    return (x + v * math.cos(h + beta) * dt, y + v * math.sin(h + beta) * dt,
            h + v * math.sin(beta) / (0.5 * length) * dt, v + acc * dt)


def py_track(x: float, y: float, h: float, v: float, traj: list, start: int, integral: float, prev_error: float,
             dt: float, g, length: float):
    """The tracking controller of :mod:`rift_env.sim.tracking` on ``traj[start:]`` (list of point rows).

    Returns:
        ``(acceleration, steering, integral, error)``.
    """
    pts = traj[start:]
    # Speed: PID on the mean speed over the first speed_horizon_s of the trajectory.
    k = max(1, min(len(pts), int(round(g.speed_horizon_s / dt))))
    if len(pts[0]) >= 6:
        v_ref = sum(math.hypot(p[4], p[5]) for p in pts[:k]) / k
    else:  # from the vehicle for a fresh plan, else from the plan's point of the current time
        path, px, py = (0.0, x, y) if start == 0 else (0.0, traj[start - 1][0], traj[start - 1][1])
        for p in pts[:k]:
            path += math.hypot(p[0] - px, p[1] - py)
            px, py = p[0], p[1]
        v_ref = path / (k * dt)
    if start > 0:  # re-read plan: close the gap to the plan's current point along the heading
        ahead = (traj[start - 1][0] - x) * math.cos(h) + (traj[start - 1][1] - y) * math.sin(h)
        v_ref = max(v_ref + g.position_gain * ahead, 0.0)
    error = v_ref - v
    if abs(error) < g.integral_band:
        integral += error * dt
    integral = _clip(integral, -g.integral_limit, g.integral_limit)
    derivative = 0.0 if math.isnan(prev_error) else (error - prev_error) / dt
    acc = _clip(g.speed_kp * error + g.speed_ki * integral + g.speed_kd * derivative,
                -g.max_acceleration, g.max_acceleration)
    acc = max(acc, -max(v, 0.0) / dt)  # never reverse
    # Steering: aim point at path length aim_d along [position, points ahead...], extended past the end;
    # planned points less than 0.5 m ahead of the vehicle along its heading are skipped.
    aim_d = _clip(g.aim_gain * max(v, 0.0) + g.aim_offset, g.aim_min, g.aim_max)
    first = start
    while first < len(traj) - 1 and ((traj[first][0] - x) * math.cos(h) + (traj[first][1] - y) * math.sin(h)) < 0.5:
        first += 1
    px, py, cum = x, y, 0.0
    dx = dy = 0.0
    aim = None
    rest = traj[first:]
    if (traj[first][0] - x) * math.cos(h) + (traj[first][1] - y) * math.sin(h) < 0.5:  # all behind
        aim, cum, rest = (x + aim_d * math.cos(h), y + aim_d * math.sin(h)), aim_d, []
    for p in rest:
        seg = math.hypot(p[0] - px, p[1] - py)
        if seg > 1e-9:
            dx, dy = (p[0] - px) / seg, (p[1] - py) / seg
            if cum + seg >= aim_d:
                frac = (aim_d - cum) / seg
                aim = (px + frac * (p[0] - px), py + frac * (p[1] - py))
                cum = aim_d
                break
        cum += seg
        px, py = p[0], p[1]
    if aim is None:
        aim = (px + (aim_d - cum) * dx, py + (aim_d - cum) * dy)
    steer = 0.0
    rx, ry = aim[0] - x, aim[1] - y
    dist = math.hypot(rx, ry)
    if cum > 0.5 and dist > 1e-6:  # pure pursuit: circle tangent to the velocity through the aim point
        bearing = math.atan2(ry, rx) - h
        kk = length / dist
        beta = math.atan2(kk * math.sin(bearing), 1.0 + kk * math.cos(bearing))
        beta = _clip(beta, -math.pi / 2 + 1e-3, math.pi / 2 - 1e-3)
        steer = _clip(math.atan(2.0 * math.tan(beta)), -g.max_steering, g.max_steering)
    return acc, steer, integral, error


def py_boxes_overlap(a: tuple, b: tuple) -> bool:
    """Separating-axis test of oriented boxes ``(x, y, heading, length, width)``; touching overlaps."""
    dx, dy = b[0] - a[0], b[1] - a[1]
    c1, s1, c2, s2 = math.cos(a[2]), math.sin(a[2]), math.cos(b[2]), math.sin(b[2])
    for ax, ay in ((c1, s1), (-s1, c1), (c2, s2), (-s2, c2)):
        reach = (abs(c1 * ax + s1 * ay) * a[3] + abs(-s1 * ax + c1 * ay) * a[4]
                 + abs(c2 * ax + s2 * ay) * b[3] + abs(-s2 * ax + c2 * ay) * b[4]) / 2.0
        if abs(dx * ax + dy * ay) > reach:
            return False
    return True


def py_nearest_point(line: list, x: float, y: float) -> tuple:
    """The point of ``line`` (rows ``(x, y, cos, sin)``) nearest to ``(x, y)``, the first one on ties.

    Returns:
        ``(point, squared distance)``.
    """
    best, best_d = None, math.inf
    for p in line:
        d = (x - p[0]) ** 2 + (y - p[1]) ** 2
        if d < best_d:
            best, best_d = p, d
    return best, best_d


def reference_rollout(snapshot: SceneSnapshot, trajectories: np.ndarray, lines: np.ndarray, line_valid: np.ndarray,
                      line_mask: np.ndarray, drivable: DrivableArea, reward_model: RewardModel,
                      config: ForwardConfig | None = None, gains: TrackingGains | None = None) -> dict:
    """The forward simulation as a straightforward Python loop over candidates and steps.

    Args:
        snapshot: the scene.
        trajectories: ``(G, T, 2 | 6)`` world-frame candidates, point ``t`` at time ``(t + 1) dt``.
        lines: ``(R, P, 4)`` the vehicle's reference lines (world frame).
        line_valid: ``(R, P)`` mask of the lines' valid points.
        line_mask: ``(R,)`` mask of the valid lines.
        drivable: the road network's drivable area.
        reward_model: the state-wise reward model.
        config: horizon, discount, box inflation, neighbour radius (None: ``ForwardConfig()``).
        gains: the tracking controller (None: ``TrackingGains()``).

    Returns:
        A dict of arrays shaped like :class:`~rift_env.sim.forward.RolloutResult`'s fields, by field name.
    """
    from rift_env.rewards import StepFeatures
    from rift_env.sim.forward import ForwardConfig
    from rift_env.sim.tracking import TrackingGains

    snap = snapshot
    cfg = config if config is not None else ForwardConfig()
    g = gains if gains is not None else TrackingGains()
    dt, horizon, gamma, inflation = snap.dt, cfg.horizon, cfg.gamma, cfg.inflation
    ex, ey, eh, ev = (float(a) for a in snap.ego)
    length, width = float(snap.ego_size[0]), float(snap.ego_size[1])
    lines = [[tuple(p) for p, ok in zip(lines[r].tolist(), line_valid[r].tolist(), strict=True) if ok]
             if line_mask[r] else None for r in range(len(lines))]

    # Neighbours within the radius, forecast with constant controls (speed clamped at 0).
    nb_paths, nb_sizes = [], []
    for row, size in zip(snap.neighbours.tolist(), snap.neighbour_size.tolist(), strict=True):
        x, y, h, v, acc, steer = row
        if math.hypot(x - ex, y - ey) > cfg.neighbour_radius:
            continue
        path = [(x, y, h, v)]
        for _ in range(horizon):
            x, y, h, v = py_bicycle(x, y, h, v, acc, steer, dt, size[0])
            v = max(v, 0.0)
            path.append((x, y, h, v))
        nb_paths.append(path)
        nb_sizes.append((size[0] * inflation, size[1] * inflation))
    ego_l, ego_w = length * inflation, width * inflation

    out = {k: [] for k in ("states", "collision", "offroad", "longitudinal_acceleration", "lateral_acceleration",
                           "yaw_acceleration", "speed", "lateral_offset", "heading_error", "rewards", "returns",
                           "first_collision", "reference_line")}
    for traj_array in np.asarray(trajectories, dtype=np.float64):
        traj = traj_array.tolist()
        # Reference line: the valid line nearest on average to every 8th trajectory point.
        best_line, best_cost = 0, math.inf
        for r, line in enumerate(lines):
            if line is None:
                continue
            costs = [math.sqrt(py_nearest_point(line, p[0], p[1])[1]) for p in traj[::8]]
            cost = sum(costs) / max(len(costs), 1)
            if cost < best_cost:
                best_line, best_cost = r, cost
        line = lines[best_line]

        x, y, h, v = ex, ey, eh, ev
        integral, prev_error = float(snap.tracking.integral[0]), float(snap.tracking.previous_error[0])
        yaw_prev = float(snap.ego_yaw_rate)
        states = [(x, y, h, v)]
        rows = {k: [] for k in ("collision", "offroad", "longitudinal_acceleration", "lateral_acceleration",
                                "yaw_acceleration", "speed", "lateral_offset", "heading_error", "rewards")}
        ret, first, alive = 0.0, -1, True
        for t in range(horizon):
            acc, steer, integral, prev_error = py_track(x, y, h, v, traj, t, integral, prev_error, dt, g, length)
            x1, y1, h1, v1 = py_bicycle(x, y, h, v, acc, steer, dt, length)
            yaw_rate = _wrap(h1 - h) / dt
            yaw_acc = (yaw_rate - yaw_prev) / dt
            lat_acc = v1 * yaw_rate
            collided = False
            for path, (nl, nw) in zip(nb_paths, nb_sizes, strict=True):
                ox, oy, oh, _ = path[t + 1]
                if math.hypot(ox - x1, oy - y1) > math.hypot(ego_l, ego_w) / 2.0 + math.hypot(nl, nw) / 2.0:
                    continue
                if py_boxes_overlap((x1, y1, h1, ego_l, ego_w), (ox, oy, oh, nl, nw)):
                    collided = True
                    break
            offroad = not bool(drivable.is_drivable(np.array([[x1, y1]]))[0])
            p, _ = py_nearest_point(line, x1, y1)
            offset = -p[3] * (x1 - p[0]) + p[2] * (y1 - p[1])
            heading_error = _wrap(h1 - math.atan2(p[3], p[2]))
            reward = float(reward_model(StepFeatures(
                collision=collided, offroad=offroad, speed=v1, acceleration=math.hypot(acc, lat_acc),
                yaw_acceleration=yaw_acc, heading_error=heading_error, lateral_offset=offset)))
            if alive:
                ret += gamma ** t * reward
                if collided:
                    alive, first = False, t
            for key, value in (("collision", collided), ("offroad", offroad), ("longitudinal_acceleration", acc),
                               ("lateral_acceleration", lat_acc), ("yaw_acceleration", yaw_acc), ("speed", v1),
                               ("lateral_offset", offset), ("heading_error", heading_error), ("rewards", reward)):
                rows[key].append(value)
            x, y, h, v, yaw_prev = x1, y1, h1, v1, yaw_rate
            states.append((x, y, h, v))
        out["states"].append(states)
        for key, values in rows.items():
            out[key].append(values)
        out["returns"].append(ret)
        out["first_collision"].append(first)
        out["reference_line"].append(best_line)
    result = {k: np.array(v) for k, v in out.items()}
    result["neighbour_states"] = np.array(nb_paths, dtype=np.float64).reshape(len(nb_paths), horizon + 1, 4)
    return result


def compare(fast: RolloutResult, slow: dict) -> tuple[bool, list[str]]:
    """Agreement of ``forward_simulate``'s result with the oracle's.

    The float fields (:data:`FLOAT_FIELDS`) must agree to :data:`TOLERANCE` (the yaw acceleration to
    :data:`YAW_TOLERANCE`) with equal shapes; the bool and int fields (:data:`EXACT_FIELDS`) must be equal.

    Args:
        fast: a :class:`~rift_env.sim.forward.RolloutResult`.
        slow: :func:`reference_rollout`'s dict.

    Returns:
        ``(ok, report)``: whether every field agrees, and one printable line per field.
    """
    ok, report = True, []
    for name in FLOAT_FIELDS:
        tol = YAW_TOLERANCE if name == "yaw_acceleration" else TOLERANCE
        a, b = np.asarray(getattr(fast, name), dtype=np.float64), slow[name]
        same_shape = a.shape == b.shape
        diff = float(np.max(np.abs(a - b))) if same_shape and a.size else (0.0 if same_shape else math.inf)
        good = same_shape and diff <= tol
        ok &= good
        report.append(f"  {name:26s} max |diff| {diff:.2e}  (tolerance {tol:.0e})  {'ok' if good else 'FAIL'}")
    for name in EXACT_FIELDS:
        a, b = np.asarray(getattr(fast, name)), slow[name]
        good = a.shape == b.shape and bool(np.array_equal(a, b))
        ok &= good
        mismatches = int(np.sum(a != b)) if a.shape == b.shape else -1
        report.append(f"  {name:26s} equal: {good}  (mismatching entries: {mismatches})")
    return ok, report
