"""The compiled speed profile (``rift_env.sim.core.kernels.idm_profile``) against the scalar loops it
replaced in ``rift_env.policies``, written out here step by step over ``idm_acceleration``: the same
floats, bit for bit, on random inputs with and without a leader and a stop point."""

import numpy as np
import pytest

import rift_env
from rift_env.policies import LEADER_MIN_AHEAD, idm_speed_profile, line_leader
from rift_env.sim.vehicles import (
    IDM_DELTA,
    STOP_BRAKING_FACTOR,
    STOP_BRAKING_ONSET,
    STOP_HORIZON,
    STOP_MARGIN,
    STOP_MIN_ROOM,
    RouteVehicle,
    idm_acceleration,
)

KW = dict(a_max=RouteVehicle.COMFORT_ACC_MAX, b_comf=-RouteVehicle.COMFORT_ACC_MIN, s0=RouteVehicle.DISTANCE_WANTED)


def scalar_profile(speed, desired_speed, horizon, dt, leader_gap, leader_speed, stop_distance, time_headway, delta,
                   acc_max):
    """The loop ``idm_speed_profile`` ran before it was compiled."""
    kw = dict(KW, time_headway=time_headway, delta=delta)
    v, travelled = max(float(speed), 0.0), 0.0
    speeds, distances = np.empty(horizon), np.empty(horizon)
    for t in range(horizon):
        gap = None if leader_gap is None else leader_gap + leader_speed * t * dt - travelled
        acc = idm_acceleration(v, desired_speed, gap, v - leader_speed, **kw)
        if stop_distance is not None:
            remaining = stop_distance - travelled
            acc = min(acc, idm_acceleration(v, desired_speed, remaining - STOP_MARGIN + kw["s0"], v, **kw))
            room = max(remaining - STOP_MARGIN, STOP_MIN_ROOM)
            required = v ** 2 / (2.0 * room)
            if required > STOP_BRAKING_ONSET * kw["b_comf"]:
                acc = min(acc, -STOP_BRAKING_FACTOR * required)
        acc = float(np.clip(acc, -acc_max, acc_max))
        acc = max(acc, -v / STOP_HORIZON)
        v_next = max(v + acc * dt, 0.0)
        travelled += 0.5 * (v + v_next) * dt
        v = v_next
        speeds[t], distances[t] = v, travelled
    return speeds, distances


def scalar_follower_profile(speed, target_speed, horizon, dt, gap, leader_speed, time_headway, max_acceleration):
    """The loop ``ReferenceLineFollower`` ran before it was compiled: positions and first acceleration."""
    kw = dict(KW, time_headway=time_headway, delta=IDM_DELTA)
    s, v, a_first = 0.0, speed, 0.0
    positions = np.empty(horizon)
    for t in range(horizon):
        g = None if gap is None else gap + leader_speed * t * dt - s
        a = idm_acceleration(v, target_speed, g, v - leader_speed, **kw)
        a = float(np.clip(a, -max_acceleration, max_acceleration))
        a_first = a if t == 0 else a_first
        v_next = max(v + a * dt, 0.0)
        s += 0.5 * (v + v_next) * dt
        v = v_next
        positions[t] = s
    return positions, a_first


def scalar_leader(pts, cum, obs, tolerance):
    """The loop ``ReferenceLineFollower`` searched the leader with before it was vectorised."""
    gap, leader_speed = None, 0.0
    agents = obs["agent_history"][1:, -1]
    valid = (obs["agent_mask"][1:] > 0) & (obs["agent_history_mask"][1:, -1] > 0)
    for xy_v in agents[valid]:
        d = np.linalg.norm(pts - xy_v[:2], axis=1)
        k = int(np.argmin(d))
        if d[k] < tolerance and cum[k] > LEADER_MIN_AHEAD:
            if gap is None or cum[k] < gap:
                gap, leader_speed = float(cum[k]), float(np.hypot(xy_v[4], xy_v[5]))
    return gap, leader_speed


@pytest.mark.parametrize("seed", range(4))
def test_the_compiled_profile_gives_the_scalar_loops_floats(seed):
    rng = np.random.default_rng(seed)
    for _ in range(200):
        speed = float(rng.uniform(-1.0, 20.0))
        desired = float(rng.choice([rng.uniform(0.0, 20.0), 0.0, 1e-3]))
        leader = None if rng.random() < 0.3 else float(rng.uniform(-2.0, 60.0))
        stop = None if rng.random() < 0.5 else float(rng.uniform(-1.0, 40.0))
        args = (speed, desired, int(rng.integers(0, 90)), float(rng.choice([0.1, 0.05])), leader,
                float(rng.uniform(0.0, 15.0)), stop, float(rng.uniform(0.5, 2.0)), float(rng.uniform(2.0, 6.0)),
                float(rng.uniform(3.0, 8.0)))
        expected = scalar_profile(*args)
        got = idm_speed_profile(args[0], args[1], args[2], args[3], leader_gap=args[4], leader_speed=args[5],
                                stop_distance=args[6], time_headway=args[7], delta=args[8], acc_max=args[9])
        np.testing.assert_array_equal(got[0], expected[0])
        np.testing.assert_array_equal(got[1], expected[1])


def _follower_obs(rng, n_agents=6, points=40):
    xy = np.cumsum(rng.normal([1.0, 0.0], [0.2, 0.3], size=(points, 2)), axis=0)
    history = np.zeros((n_agents + 1, 3, 7), dtype=np.float32)
    history[1:, -1, :2] = xy[rng.integers(0, points, n_agents)] + rng.normal(0.0, rng.uniform(0.5, 8.0), size=(n_agents, 2))
    history[1:, -1, 4:6] = rng.uniform(-5.0, 10.0, size=(n_agents, 2))
    lines = np.zeros((2, points, 4), dtype=np.float32)
    lines[0, :, :2] = xy
    return {
        "reference_lines": lines, "reference_lines_mask": np.array([1.0, 0.0], dtype=np.float32),
        "reference_line_points_mask": np.ones((2, points), dtype=np.float32),
        "current_state": np.array([rng.uniform(0.0, 12.0)], dtype=np.float32),
        "agent_history": history, "agent_mask": (rng.random(n_agents + 1) < 0.8).astype(np.float32),
        "agent_history_mask": (rng.random((n_agents + 1, 3)) < 0.9).astype(np.float32),
    }


@pytest.mark.parametrize("seed", range(3))
def test_the_follower_gives_the_scalar_loops_trajectory_and_leader(seed):
    rng = np.random.default_rng(seed)
    follower = rift_env.ReferenceLineFollower(target_speed=9.0)
    continuous = rift_env.ReferenceLineFollower(target_speed=9.0, action_type="continuous")
    led = 0
    for _ in range(100):
        obs = _follower_obs(rng)
        pts = obs["reference_lines"][0, :, :2].astype(np.float64)
        cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
        expected_gap, expected_speed = scalar_leader(pts, cum, obs, follower.lateral_tolerance)
        assert line_leader(pts, cum, obs, follower.lateral_tolerance) == (expected_gap, expected_speed)
        led += expected_gap is not None
        positions, a_first = scalar_follower_profile(float(obs["current_state"][0]), 9.0, follower.horizon,
                                                     follower.dt, expected_gap, expected_speed,
                                                     follower.time_headway, follower.max_acceleration)
        np.testing.assert_array_equal(follower(obs), rift_env.policies.interpolate_polyline(pts, positions)
                                      .astype(np.float32))
        speed = float(obs["current_state"][0])
        assert continuous(obs)[0] == np.float32(np.clip(max(a_first, -speed / 0.1) / 5.0, -1.0, 1.0))
    assert 20 < led < 100  # both branches ran
