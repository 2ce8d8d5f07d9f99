"""The one box test, bicycle model, angle wrap and frame transform (rift_env.sim.geometry, .kinematics)
against independent oracles: shapely polygons, a hand-integrated step, highway-env, complex numbers."""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely
from highway_env import utils as he_utils

from rift_env import metrics
from rift_env.metrics import act, ttc_2d
from rift_env.sim import geometry, kernels, kinematics
from rift_env.sim.core import kernels as core_kernels
from rift_env.sim.geometry import (
    box_corners,
    boxes_overlap,
    boxes_separated,
    from_frame,
    rotate,
    to_frame,
    wrap_angle,
)
from rift_env.sim.kinematics import MAX_SPEED, MIN_SPEED, bicycle_scalar, bicycle_step


def random_boxes(rng: np.random.Generator, n: int, spread: float = 6.0) -> np.ndarray:
    return np.column_stack([rng.uniform(-spread, spread, (n, 2)), rng.uniform(-np.pi, np.pi, n),
                            rng.uniform(1.0, 6.0, n), rng.uniform(0.5, 3.0, n)])


def shapely_intersects(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return shapely.intersects(shapely.polygons(box_corners(a)), shapely.polygons(box_corners(b)))


# --- oriented boxes ---------------------------------------------------------------------------------
def test_one_box_test_everywhere():
    """The metrics, both traffic backends and the forward simulation use the same functions."""
    assert metrics.boxes_overlap is boxes_overlap and metrics.box_corners is box_corners
    assert core_kernels.boxes_separated is boxes_separated and kernels.boxes_separated is boxes_separated
    assert core_kernels.bicycle_scalar is bicycle_scalar and kernels.bicycle_scalar is bicycle_scalar
    assert not hasattr(kernels, "MAX_SPEED")  # one definition, in kinematics


def test_box_overlap_matches_shapely_on_10000_pairs():
    rng = np.random.default_rng(0)
    a, b = random_boxes(rng, 10_000), random_boxes(rng, 10_000)
    reference = shapely_intersects(a, b)
    assert 0.1 < reference.mean() < 0.9  # both outcomes are well represented
    np.testing.assert_array_equal(boxes_overlap(a, b), reference)
    kernel = np.array([not boxes_separated(*a[k], *b[k]) for k in range(len(a))])
    np.testing.assert_array_equal(kernel, reference)
    assert shapely.area(shapely.polygons(box_corners(a[0]))) == pytest.approx(a[0, 3] * a[0, 4])


def test_the_rollout_collision_kernel_is_the_box_test_on_every_pair():
    """The forward simulation's collision kernel (with its centre-distance shortcut) decides every
    (candidate, step) exactly as the box test on each (candidate, neighbour) pair, inflation included."""
    rng = np.random.default_rng(3)
    g_count, horizon, n = 12, 15, 7
    states = np.concatenate([rng.uniform(-8, 8, (g_count, horizon + 1, 2)), rng.uniform(-np.pi, np.pi, (g_count, horizon + 1, 1)),
                             rng.uniform(0, 10, (g_count, horizon + 1, 1))], axis=2)
    nb = np.concatenate([rng.uniform(-8, 8, (n, horizon + 1, 2)), rng.uniform(-np.pi, np.pi, (n, horizon + 1, 1)),
                         rng.uniform(0, 10, (n, horizon + 1, 1))], axis=2)
    nb_length, nb_width = rng.uniform(3, 6, n), rng.uniform(1.5, 2.5, n)
    states[0, 1, 2] = nb[0, 1, 2]  # candidate 0 at step 1: end to end with neighbour 0, touching
    states[0, 1, :2] = nb[0, 1, :2] + (nb_length[0] + 4.5) * 1.1 / 2 * np.array([np.cos(nb[0, 1, 2]), np.sin(nb[0, 1, 2])])
    got = kernels.rollout_collisions(states, 4.5, 1.8, nb, nb_length, nb_width, 1.1)
    expected = np.array([[any(not boxes_separated(*states[g, t + 1, :3], 4.5 * 1.1, 1.8 * 1.1, *nb[j, t + 1, :3],
                                                  nb_length[j] * 1.1, nb_width[j] * 1.1) for j in range(n))
                          for t in range(horizon)] for g in range(g_count)])
    assert 0.05 < expected.mean() < 0.95
    np.testing.assert_array_equal(got, expected)


@pytest.mark.parametrize("other", [
    (5.0, 0.0, 0.0, 5.0, 2.0),  # end to end
    (0.0, 2.0, 0.0, 5.0, 2.0),  # side by side
    (5.0, 2.0, 0.0, 5.0, 2.0),  # corner to corner
    (3.5, 1.5, 0.0, 2.0, 1.0),  # a small box at a corner
    (4.0, 0.5, 0.0, 3.0, 3.0),  # a wide box along the front edge, partly beside it
])
def test_exactly_touching_boxes_overlap_as_in_shapely(other):
    """Touching counts (shapely's ``intersects``, highway-env's rule); one nanometre apart does not."""
    a, b = np.array([0.0, 0.0, 0.0, 5.0, 2.0]), np.array(other)
    pa, pb = shapely.polygons(box_corners(a)), shapely.polygons(box_corners(b))
    assert shapely.touches(pa, pb) and shapely.intersects(pa, pb)  # the oracle: touching, no common area
    assert bool(boxes_overlap(a, b)) and bool(boxes_overlap(b, a))
    assert not boxes_separated(*a, *b)
    for direction in (b[:2] / np.linalg.norm(b[:2]), np.sign(b[:2])):
        apart = b.copy()
        apart[:2] += 1e-9 * direction
        assert not shapely.intersects(pa, shapely.polygons(box_corners(apart)))
        assert not bool(boxes_overlap(a, apart))


def test_rotated_boxes_just_apart_and_just_overlapping_agree_with_shapely():
    """A corner of box ``b`` (any heading) placed against the side edge of a rotated box ``a``, at a
    gap of +-1e-7 m."""
    rng = np.random.default_rng(1)
    n = 2000
    a = random_boxes(rng, n, spread=3.0)
    b0 = np.column_stack([np.zeros((n, 2)), rng.uniform(-np.pi, np.pi, n), rng.uniform(1.0, 6.0, n),
                          rng.uniform(0.5, 3.0, n)])
    u = np.column_stack([np.cos(a[:, 2]), np.sin(a[:, 2])])
    nrm = np.column_stack([-u[:, 1], u[:, 0]])
    corners = box_corners(b0)  # (n, 4, 2) around the origin
    k = np.argmin(np.einsum("nck,nk->nc", corners, nrm), axis=1)  # b's corner nearest to a
    support = corners[np.arange(n), k]
    along = rng.uniform(-0.4, 0.4, n) * a[:, 3]  # the contact lies on a's side edge
    for gap, expected in ((1e-7, False), (-1e-7, True)):
        contact = a[:, :2] + along[:, None] * u + (0.5 * a[:, 4] + gap)[:, None] * nrm
        b = b0.copy()
        b[:, :2] = contact - support
        reference = shapely_intersects(a, b)
        assert np.all(reference == expected)
        np.testing.assert_array_equal(boxes_overlap(a, b), reference)


def test_box_overlap_broadcasts_and_validates():
    a = np.array([0.0, 0.0, 0.3, 5.0, 2.0])
    others = np.array([[[1.0, 0.0, 0.0, 5.0, 2.0]], [[20.0, 0.0, 0.0, 5.0, 2.0]]])  # (2, 1, 5)
    out = boxes_overlap(a, others)
    assert out.shape == (2, 1) and out.tolist() == [[True], [False]]
    assert boxes_overlap(a, a).shape == ()
    assert boxes_overlap(np.zeros((0, 5)), a).shape == (0,)
    with pytest.raises(ValueError, match=r"\(\.\.\., 5\)"):
        boxes_overlap(np.zeros(4), a)


def test_touching_boxes_have_zero_ttc_and_act():
    """The metrics' contact follows the same rule: boxes touching end to end are in contact."""
    a, b = np.array([0.0, 0.0, 0.0, 5.0, 2.0]), np.array([5.0, 0.0, 0.0, 5.0, 2.0])
    va, vb = np.array([10.0, 0.0]), np.array([5.0, 0.0])
    assert ttc_2d(a, va, b, vb) == 0.0 and act(a, va, b, vb) == 0.0
    b_apart = b + np.array([1.0, 0, 0, 0, 0])
    assert ttc_2d(a, va, b_apart, vb) == pytest.approx(0.2) and act(a, va, b_apart, vb) == pytest.approx(0.2)


# --- bicycle model ----------------------------------------------------------------------------------
def test_bicycle_step_by_hand():
    """Slip angle beta = pi/6 (tan(delta) = 2 tan(beta)), v = 10 m/s, a = 2 m/s2, L = 5 m, dt = 0.1 s:
    x = v cos(beta) dt = sqrt(3)/2, y = v sin(beta) dt = 0.5, psi = v sin(beta) / (L/2) dt = 0.2."""
    delta = math.atan(2.0 * math.tan(math.pi / 6))
    out = bicycle_scalar(0.0, 0.0, 0.0, 10.0, 2.0, delta, 0.1, 5.0)
    np.testing.assert_allclose(out, (math.sqrt(3) / 2, 0.5, 0.2, 10.2), rtol=0, atol=1e-12)
    # rotated start pose: the displacement turns with the heading
    out = bicycle_scalar(1.0, -2.0, math.pi / 2, 10.0, 0.0, delta, 0.1, 5.0)
    np.testing.assert_allclose(out, (1.0 - 0.5, -2.0 + math.sqrt(3) / 2, math.pi / 2 + 0.2, 10.0), atol=1e-12)
    # straight ahead, reversing
    np.testing.assert_allclose(bicycle_scalar(0.0, 0.0, math.pi, -4.0, 1.0, 0.0, 0.5, 5.0), (2.0, 0.0, math.pi, -3.5),
                               atol=1e-12)


def test_bicycle_speed_limits():
    """highway-env's clip_actions: past MAX_SPEED (MIN_SPEED) the acceleration brings the speed back
    to it at most, never further."""
    assert MAX_SPEED == 40.0 and MIN_SPEED == -40.0
    assert bicycle_scalar(0.0, 0.0, 0.0, 41.0, 3.0, 0.0, 0.1, 5.0)[3] == pytest.approx(41.0 - 0.1)
    assert bicycle_scalar(0.0, 0.0, 0.0, 41.0, -30.0, 0.0, 0.1, 5.0)[3] == pytest.approx(41.0 - 3.0)
    assert bicycle_scalar(0.0, 0.0, 0.0, -41.0, -3.0, 0.0, 0.1, 5.0)[3] == pytest.approx(-41.0 + 0.1)
    assert bicycle_scalar(0.0, 0.0, 0.0, 39.0, 30.0, 0.0, 0.1, 5.0)[3] == pytest.approx(42.0)  # below: free


def test_bicycle_circle():
    """Constant speed and steering: the centre moves on a circle of radius (L/2) / sin(beta)."""
    beta = 0.2
    delta = math.atan(2.0 * math.tan(beta))
    radius = 2.5 / math.sin(beta)
    x, y, h, v = 0.0, 0.0, 0.0, 8.0
    pts = []
    for _ in range(4000):
        x, y, h, v = bicycle_scalar(x, y, h, v, 0.0, delta, 0.001, 5.0)
        pts.append((x, y))
    pts = np.array(pts)
    # velocity direction h + beta; the centre of the circle is at radius to the left of it
    centre = radius * np.array([math.cos(math.pi / 2 + beta), math.sin(math.pi / 2 + beta)])
    dist = np.linalg.norm(pts - centre, axis=1)
    np.testing.assert_allclose(dist, radius, rtol=2e-3)


def test_bicycle_step_is_the_kernel_elementwise():
    rng = np.random.default_rng(3)
    n = 500
    x, y = rng.normal(0, 100, (2, n))
    h = rng.uniform(-4, 4, n)
    v = rng.uniform(-45, 45, n)
    acc, steer = rng.normal(0, 3, n), rng.uniform(-0.7, 0.7, n)
    length = rng.uniform(3, 6, n)
    out = bicycle_step(x, y, h, v, acc, steer, 0.1, length)
    expected = np.array([bicycle_scalar(x[k], y[k], h[k], v[k], acc[k], steer[k], 0.1, length[k]) for k in range(n)])
    np.testing.assert_array_equal(np.stack(out, axis=-1), expected)
    grid = bicycle_step(x.reshape(20, 25), y.reshape(20, 25), h.reshape(20, 25), v.reshape(20, 25), 0.5, 0.1, 0.1)
    assert all(a.shape == (20, 25) for a in grid)
    np.testing.assert_array_equal(kinematics.limit_acceleration(v, acc),
                                  [kinematics.limit_acceleration_scalar(v[k], acc[k]) for k in range(n)])


# --- angle wrap and frames -------------------------------------------------------------------------
def test_wrap_angle_is_highway_envs_wrap_to_pi():
    rng = np.random.default_rng(4)
    x = np.concatenate([rng.uniform(-50, 50, 5000), [-np.pi, np.pi, 0.0, 3 * np.pi, -7 * np.pi, 1e-300]])
    out = wrap_angle(x)
    np.testing.assert_array_equal(out, [he_utils.wrap_to_pi(v) for v in x])
    assert np.all((out >= -np.pi) & (out < np.pi))
    np.testing.assert_allclose(np.exp(1j * out), np.exp(1j * x), atol=1e-12)  # same angle
    assert wrap_angle(np.pi) == -np.pi and wrap_angle(3.0) == 3.0 and wrap_angle(x.reshape(-1, 1)).shape == (x.size, 1)


def test_frame_transform_agrees_with_complex_rotation():
    rng = np.random.default_rng(5)
    xy = rng.normal(0, 50, (7, 9, 2))
    origin, heading = rng.normal(0, 50, 2), float(rng.uniform(-np.pi, np.pi))
    z, o = xy[..., 0] + 1j * xy[..., 1], origin[0] + 1j * origin[1]
    local = (z - o) * np.exp(-1j * heading)
    np.testing.assert_allclose(to_frame(xy, origin, heading), np.stack([local.real, local.imag], -1), atol=1e-10)
    world = z * np.exp(1j * heading) + o
    np.testing.assert_allclose(from_frame(xy, origin, heading), np.stack([world.real, world.imag], -1), atol=1e-10)
    turned = z * np.exp(1j * heading)
    np.testing.assert_allclose(rotate(xy, heading), np.stack([turned.real, turned.imag], -1), atol=1e-10)
    np.testing.assert_allclose(from_frame(to_frame(xy, origin, heading), origin, heading), xy, atol=1e-10)
    # the vehicle's own heading is the frame's x axis
    ahead = origin + 3.0 * np.array([math.cos(heading), math.sin(heading)])
    np.testing.assert_allclose(to_frame(ahead, origin, heading), [3.0, 0.0], atol=1e-12)
    assert geometry.BOX_FIELDS == ("x", "y", "heading", "length", "width")


def test_trajectory_to_world_rotates_positions_headings_and_velocities():
    from rift_env.envs.actions import trajectory_to_world

    rng = np.random.default_rng(6)
    local = rng.normal(0, 10, (3, 80, 6)).astype(np.float32)
    position, heading = np.array([120.0, -40.0]), 2.1
    out = trajectory_to_world(local, position, heading)
    assert out.dtype == np.float32 and out.shape == local.shape
    turn = np.exp(1j * heading)
    for cols, origin in (((0, 1), position[0] + 1j * position[1]), ((2, 3), 0.0), ((4, 5), 0.0)):
        z = (local[..., cols[0]].astype(np.float64) + 1j * local[..., cols[1]]) * turn + origin
        np.testing.assert_allclose(out[..., cols[0]], z.real, rtol=1e-6, atol=1e-4)
        np.testing.assert_allclose(out[..., cols[1]], z.imag, rtol=1e-6, atol=1e-4)
    np.testing.assert_allclose(trajectory_to_world(local[..., :2], position, heading), out[..., :2])


def test_the_compiled_frame_transform_is_the_array_formula_bit_for_bit():
    """``to_frame`` (one compiled pass) against ``R(-heading) (xy - origin)`` written as array
    operations, on several shapes, a strided view and an empty array."""
    rng = np.random.default_rng(0)

    def by_arrays(xy, origin, heading):
        c, s = np.cos(heading), np.sin(heading)
        d = np.asarray(xy, dtype=np.float64) - origin
        return np.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]], axis=-1)

    for shape in [(2,), (5, 2), (32, 20, 2), (4, 120, 2), (0, 2)]:
        for _ in range(20):
            xy, origin, heading = rng.normal(0, 100, shape), rng.normal(0, 100, 2), float(rng.uniform(-7, 7))
            got = to_frame(xy, origin, heading)
            assert got.shape == xy.shape
            np.testing.assert_array_equal(got, by_arrays(xy, origin, heading))
    strided = rng.normal(0, 100, (50, 7))[:, 1:3]
    np.testing.assert_array_equal(to_frame(strided, origin, heading), by_arrays(strided, origin, heading))
