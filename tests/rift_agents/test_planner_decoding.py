"""The planner's trajectory decodings: the kinematic roll-out against closed forms, and plans that
start at the vehicle's own speed."""

import math

import numpy as np
import pytest
import torch

import rift_env
from rift_agents import PlannerConfig, PlutoPolicy, collate
from rift_agents.planner.decoding import (
    MAX_PLANNED_ACCELERATION,
    MAX_PLANNED_CURVATURE,
    decode_kinematic,
    integrate_kinematic,
)

SMALL = PlannerConfig(dim=32, heads=2, encoder_layers=1, decoder_layers=1, max_agents=9, max_polylines=16,
                      fourier_frequencies=8)
DT = 0.1
T = 80


def test_constant_acceleration_is_exact():
    v0, a = 4.0, 1.5
    out = integrate_kinematic(torch.full((T,), a, dtype=torch.float64), torch.zeros(T, dtype=torch.float64),
                              torch.tensor(v0, dtype=torch.float64))
    t = np.arange(1, T + 1) * DT
    np.testing.assert_allclose(out[:, 0], v0 * t + 0.5 * a * t ** 2, atol=1e-12)  # x = v0 t + a t^2 / 2
    np.testing.assert_allclose(out[:, 1], 0.0, atol=1e-12)
    np.testing.assert_allclose(out[:, 4], v0 + a * t, atol=1e-12)
    np.testing.assert_allclose(out[:, 2], 1.0)


def test_braking_stops_and_stays_stopped():
    v0, a = 5.0, -5.0  # stops after 1 s, 2.5 m later
    out = integrate_kinematic(torch.full((T,), a, dtype=torch.float64), torch.zeros(T, dtype=torch.float64),
                              torch.tensor(v0, dtype=torch.float64))
    assert float(out[9, 4]) == pytest.approx(0.0, abs=1e-12)
    np.testing.assert_allclose(out[9:, 0], 2.5, atol=1e-12)  # v0^2 / (2 |a|)
    assert torch.all(out[:, 4] >= 0)


def test_constant_curvature_follows_the_circle():
    v0, kappa = 8.0, 0.05  # radius 20 m, 64 m of arc in 8 s: 3.2 rad
    out = integrate_kinematic(torch.zeros(T, dtype=torch.float64), torch.full((T,), kappa, dtype=torch.float64),
                              torch.tensor(v0, dtype=torch.float64))
    s = v0 * np.arange(1, T + 1) * DT
    theta = kappa * s
    np.testing.assert_allclose(out[:, 2], np.cos(theta), atol=1e-12)
    np.testing.assert_allclose(out[:, 3], np.sin(theta), atol=1e-12)
    # midpoint rule: each step's chord is 2 sin(k d / 2) / k instead of d, a relative error (k d)^2 / 24
    x, y = np.sin(theta) / kappa, (1 - np.cos(theta)) / kappa
    err = np.hypot(out[:, 0].numpy() - x, out[:, 1].numpy() - y)
    assert err.max() < s[-1] * (kappa * v0 * DT) ** 2 / 24 * 1.01
    np.testing.assert_allclose(out[:, 4], v0 * np.cos(theta), atol=1e-12)


def test_decoding_bounds_and_batch_shapes():
    raw = torch.randn(3, 4, 12, T, 2) * 10
    out = decode_kinematic(raw, torch.tensor([0.0, 5.0, 30.0])[:, None, None])
    assert out.shape == (3, 4, 12, T, 6)
    speed = torch.cat([torch.tensor([0.0, 5.0, 30.0])[:, None, None, None].expand(3, 4, 12, 1), out[..., 4].hypot(out[..., 5])], -1)
    dv = torch.diff(speed, dim=-1) / DT
    assert float(dv.max()) <= MAX_PLANNED_ACCELERATION + 1e-4 and float(dv.min()) >= -MAX_PLANNED_ACCELERATION - 1e-4
    step = torch.linalg.norm(torch.diff(out[..., :2], dim=-2), dim=-1)
    turn = torch.atan2(out[..., 1:, 3], out[..., 1:, 2]) - torch.atan2(out[..., :-1, 3], out[..., :-1, 2])
    turn = torch.remainder(turn + math.pi, 2 * math.pi) - math.pi
    moving = step > 1e-3
    assert float((turn.abs()[moving] / step[moving]).max()) <= MAX_PLANNED_CURVATURE * 1.01


@pytest.fixture(scope="module")
def observations():
    env = rift_env.parallel_env()
    out = []
    for seed in range(4):
        obs, _ = env.reset(seed=seed)
        out.append(obs[env.agents[0]])
    return out


def test_kinematic_plans_start_at_the_vehicles_speed(observations):
    torch.manual_seed(0)
    assert PlannerConfig().decoding == "absolute"
    policy = PlutoPolicy(PlannerConfig(**{**SMALL.to_dict(), "decoding": "kinematic"})).eval()
    batch = collate(observations, SMALL)
    for speed in (0.0, 7.0, 25.0):
        batch.current_state[:, 0] = speed
        with torch.inference_mode():
            out = policy(batch)
        first = out.trajectories[..., 0, :]
        # one step from the speed v0 at |a| <= 6 m/s2: x in v0 dt +- a dt^2 / 2
        assert torch.all((first[..., 0] - speed * DT).abs() <= 0.5 * MAX_PLANNED_ACCELERATION * DT ** 2 + 1e-5)
        assert torch.all((first[..., 4].hypot(first[..., 5]) - speed).abs() <= MAX_PLANNED_ACCELERATION * DT + 1e-5)


@pytest.mark.parametrize("decoding", ["kinematic", "path"])
def test_a_planner_learns_a_demonstrated_plan(observations, decoding):
    torch.manual_seed(0)
    config = PlannerConfig(**{**SMALL.to_dict(), "dropout": 0.0, "state_dropout": 0.0, "decoding": decoding})
    policy = PlutoPolicy(config).train()
    batch = collate(observations, SMALL)
    b = len(observations)
    g = torch.Generator().manual_seed(0)
    acc = (torch.rand(b, 1, generator=g) * 4 - 2).expand(b, T)  # a smooth plan per sample
    kappa = (torch.rand(b, 1, generator=g) * 0.04 - 0.02).expand(b, T)
    target = integrate_kinematic(acc, kappa, batch.current_state[:, 0])
    index = torch.randint(0, 12, (b,), generator=g)
    opt = torch.optim.Adam(policy.parameters(), lr=3e-3)

    def loss_fn():
        return torch.nn.functional.smooth_l1_loss(PlutoPolicy.gather(policy(batch), index), target)

    first = float(loss_fn().detach())
    for _ in range(150):
        opt.zero_grad()
        loss_fn().backward()
        opt.step()
    policy.eval()
    with torch.no_grad():
        assert float(loss_fn()) < 0.1 * first
        out = policy(batch)
    first_point = out.trajectories[..., 0, :]
    speed = batch.current_state[:, 0, None, None]
    assert torch.all((first_point[..., 4].hypot(first_point[..., 5]) - speed).abs() <= MAX_PLANNED_ACCELERATION * DT + 1e-5)


def test_checkpoints_without_a_decoding_load_as_absolute():
    legacy = {k: v for k, v in SMALL.to_dict().items() if k != "decoding"}
    assert PlannerConfig.from_dict(legacy).decoding == "absolute"
    assert PlutoPolicy.from_pretrained("intersection").config.decoding == "absolute"  # saved before decodings
    with pytest.raises(ValueError, match="decoding"):
        PlannerConfig(decoding="spline")


def test_follow_path_by_hand():
    from rift_agents.planner.decoding import follow_path

    # an L: 10 m east, then north; distances 5, 10, 12.5 and 30 (beyond the end: on along the last leg)
    path = torch.tensor([[10.0, 0.0], [10.0, 10.0]])
    distance = torch.tensor([5.0, 10.0, 12.5, 30.0])
    speed = torch.tensor([1.0, 2.0, 3.0, 4.0])
    out = follow_path(path, speed, distance)
    np.testing.assert_allclose(out[:, :2], [[5, 0], [10, 0], [10, 2.5], [10, 20]], atol=1e-6)
    np.testing.assert_allclose(out[:, 2:4], [[1, 0], [1, 0], [0, 1], [0, 1]], atol=1e-6)
    np.testing.assert_allclose(out[:, 4:6], [[1, 0], [2, 0], [0, 3], [0, 4]], atol=1e-6)


def test_path_decoding_starts_at_the_speed_and_keeps_the_path():
    from rift_agents.planner.decoding import PATH_SCALE, decode_path

    # a straight path east, 1 m per point, and a constant raw acceleration of atanh(1.5 / 6)
    raw = torch.zeros(T, 3, dtype=torch.float64)
    raw[:, 0] = torch.arange(1, T + 1) / PATH_SCALE
    raw[:, 2] = math.atanh(1.5 / MAX_PLANNED_ACCELERATION)
    out = decode_path(raw, torch.tensor(4.0, dtype=torch.float64))
    t = np.arange(1, T + 1) * DT
    np.testing.assert_allclose(out[:, 0], 4.0 * t + 0.75 * t ** 2, atol=1e-9)  # beyond 80 m: extended
    np.testing.assert_allclose(out[:, 1], 0.0, atol=1e-12)
    np.testing.assert_allclose(out[:, 4], 4.0 + 1.5 * t, atol=1e-9)


def test_anchoring_starts_at_the_speed_keeps_the_path_and_the_end():
    from rift_agents.planner.decoding import anchor_speed

    # an absolute plan at 10 m/s along y = 0.1 x for a vehicle doing 4 m/s: e = 4 - 10 = -6 m/s
    t = torch.arange(1, T + 1, dtype=torch.float64) * DT
    direction = torch.tensor([1.0, 0.1], dtype=torch.float64) / math.hypot(1.0, 0.1)
    plan = torch.zeros(T, 6, dtype=torch.float64)
    plan[:, :2] = (10.0 * t)[:, None] * direction
    out = anchor_speed(plan, torch.tensor(4.0, dtype=torch.float64))
    g = t * (1 - t / 8.0) ** 2
    arc = 10.0 * t - 6.0 * g  # L(t) + e g(t)
    np.testing.assert_allclose(out[:, :2], arc[:, None] * direction, atol=1e-9)  # on the path
    np.testing.assert_allclose(out[-1, :2], plan[-1, :2], atol=1e-9)  # the same end point
    np.testing.assert_allclose(out[0, 4].hypot(out[0, 5]), arc[0] / DT, atol=1e-9)
    # the first step's speed: 10 - 6 g(dt) / dt = 10 - 6 (1 - dt / T)^2 = 4.15 m/s for the vehicle's 4
    assert float(out[0, 4].hypot(out[0, 5])) == pytest.approx(10 - 6 * (1 - DT / 8.0) ** 2, abs=1e-9)
    # a vehicle faster than a plan that stops within the horizon: the stop stays where it was
    stop = torch.zeros(T, 6, dtype=torch.float64)
    stop[:, 0] = torch.where(t < 2.0, 5.0 * t - 1.25 * t ** 2, torch.full_like(t, 5.0))
    out = anchor_speed(stop, torch.tensor(9.0, dtype=torch.float64))
    assert torch.all(torch.diff(out[:, 0]) >= 0)  # never backwards
    assert float(out[:, 0].max()) <= 5.0 * 1.5 and float(out[-1, 0]) == pytest.approx(5.0, abs=1e-9)
