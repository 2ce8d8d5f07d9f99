"""Bicycle model and tracking controller (SPEC section 6)."""

import numpy as np
import pytest
from highway_env.road.road import Road, RoadNetwork
from highway_env.vehicle.kinematics import Vehicle

from rift_env.road.geometry import LanePath
from rift_env.sim.kinematics import bicycle_step
from rift_env.sim.tracking import TrackingGains, TrackingState, track

DT = 0.1


def test_bicycle_step_matches_highway_env_vehicle_step():
    rng = np.random.default_rng(0)
    road = Road(RoadNetwork.straight_road_network(2))
    for _ in range(200):
        x, y, h, v = rng.uniform(-50, 50), rng.uniform(-50, 50), rng.uniform(-np.pi, np.pi), rng.uniform(-5, 45)
        a, d = rng.uniform(-6, 6), rng.uniform(-0.8, 0.8)
        vehicle = Vehicle(road, [x, y], h, v)
        vehicle.act({"acceleration": a, "steering": d})
        vehicle.step(DT)
        ours = bicycle_step(np.array([x]), np.array([y]), np.array([h]), np.array([v]), np.array([a]),
                            np.array([d]), DT)
        assert np.allclose([o[0] for o in ours], [*vehicle.position, vehicle.heading, vehicle.speed],
                           atol=1e-12, rtol=0)


def distance_to_polyline(points: np.ndarray, p: np.ndarray) -> float:
    a, b = points[:-1], points[1:]
    ab = b - a
    t = np.clip(np.einsum("ij,ij->i", p - a, ab) / np.einsum("ij,ij->i", ab, ab), 0.0, 1.0)
    return float(np.min(np.linalg.norm(a + t[:, None] * ab - p, axis=1)))


def closed_loop(path_points: np.ndarray, speed_profile, start_speed: float, steps: int):
    """Track a reference polyline: at every step plan 80 points ahead along it at the profile's speed."""
    cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path_points, axis=0), axis=1))])

    def along(s):
        return np.stack([np.interp(s, cum, path_points[:, 0]), np.interp(s, cum, path_points[:, 1])], axis=-1)

    heading0 = np.arctan2(*(path_points[1] - path_points[0])[::-1])
    x, y, h, v = path_points[0, 0], path_points[0, 1], heading0, start_speed
    state = TrackingState.zeros(1)
    speeds, lateral = [], []
    for k in range(steps):
        d = np.linalg.norm(path_points - np.array([x, y]), axis=1)
        s_now = cum[int(np.argmin(d))]
        s_plan = s_now + np.cumsum([speed_profile((k + i + 1) * DT) * DT for i in range(80)])
        traj = along(s_plan)[None]
        acc, steer, state = track(np.array([x]), np.array([y]), np.array([h]), np.array([v]), traj, state, DT,
                                  TrackingGains())
        x, y, h, v = (float(z[0]) for z in bicycle_step(np.array([x]), np.array([y]), np.array([h]), np.array([v]),
                                                         acc, steer, DT))
        speeds.append(v)
        lateral.append(distance_to_polyline(path_points, np.array([x, y])))
    return np.array(speeds), np.array(lateral)


def test_straight_reference_at_10_mps_speed_error_below_0_2_after_3_s():
    pts = np.stack([np.linspace(0, 400, 4001), np.zeros(4001)], axis=1)
    speeds, lateral = closed_loop(pts, lambda t: 10.0, start_speed=5.0, steps=100)
    print(f"straight, 10 m/s from 5 m/s: max speed error after 3 s {np.max(np.abs(speeds[30:] - 10.0)):.3f} m/s")
    assert np.max(np.abs(speeds[30:] - 10.0)) < 0.2
    assert np.max(lateral) < 1e-6


def test_left_turn_lane_at_8_mps_lateral_error_below_0_5(scenario):
    graph = scenario.graph
    lanes = [("o0", "ir0", 0), ("ir0", "il1", 0), ("il1", "o1", 0)]  # straight -> 18 m radius left -> straight
    path = LanePath([graph.lanes[idx] for idx in lanes])
    d = np.arange(100.0, path.length, 0.05)
    pts = path.positions(d)
    speeds, lateral = closed_loop(pts, lambda t: 8.0, start_speed=8.0, steps=120)  # 96 m: through the turn
    print(f"left turn at 8 m/s: max lateral error {np.max(lateral):.3f} m, max speed error "
          f"{np.max(np.abs(speeds - 8.0)):.3f} m/s")
    assert np.max(lateral) < 0.5
    assert np.max(np.abs(speeds - 8.0)) < 0.3


def test_stop_trajectory_brakes_without_reversing():
    state = TrackingState.zeros(1)
    x, y, h, v = 0.0, 0.0, 0.0, 3.0
    for _ in range(60):
        traj = np.zeros((1, 80, 2))  # stay where you are
        traj[0, :, 0] = x
        acc, steer, state = track(np.array([x]), np.array([y]), np.array([h]), np.array([v]), traj, state, DT)
        x, y, h, v = (float(z[0]) for z in bicycle_step(np.array([x]), np.array([y]), np.array([h]), np.array([v]),
                                                         acc, steer, DT))
        assert v >= -1e-12
    assert v == pytest.approx(0.0, abs=1e-9)
