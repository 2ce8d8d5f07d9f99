"""Metrics of SPEC section 13: analytic 2D-TTC/ACT, statistic guards, comfort bounds, DS/BR on scripted
scenes, the conventions of the registry on a hand-worked scene, and the recorder on a real episode."""

import subprocess
import sys
from types import SimpleNamespace

import numpy as np
import pytest
import scipy.stats

import rift_env
from rift_env.config import make_config
from rift_env.envs.core import RiftSimulation
from rift_env.metrics import (
    CBV_PAIRS,
    CONVENTIONS,
    INFRACTION_PENALTIES,
    METRIC_DESCRIPTIONS,
    METRIC_KEYS,
    METRIC_UNITS,
    METRICS,
    PAPER,
    MetricOptions,
    MetricsRecorder,
    act,
    box_distance,
    boxes_overlap,
    describe,
    driving_score,
    is_blocked,
    metric_description,
    shapiro_w,
    summarize,
    ttc_2d,
    ttc_components,
    uncomfortable,
    wasserstein,
)
from rift_env.metrics.driving import (
    AV_INFRACTION_PENALTIES,
    AV_INFRACTIONS,
    AVInfractions,
    blocked_by,
    infraction_penalty,
    leaderboard_driving_score,
)
from rift_env.sim.vehicles import DriverParams
from rift_env.sim.world import AV_ID, CBVState

AV_ROUTE = [("o0", "ir0", 0), ("ir0", "il2", 0), ("il2", "o2", 0)]  # straight through, x = 2, heading -y
BV_ROUTE = [("o1", "ir1", 0), ("ir1", "il3", 0), ("il3", "o3", 0)]  # crossing, y = 2


def box(x, y, heading, length=5.0, width=2.0):
    return np.array([x, y, heading, length, width], dtype=np.float64)


def vel(speed, heading):
    return np.array([speed * np.cos(heading), speed * np.sin(heading)])


AV_BOX, AV_VEL = box(0.0, 0.0, 0.0), vel(10.0, 0.0)


# --- 2D-TTC and ACT: analytic cases -----------------------------------------------------------
def test_head_on():
    # gap between the fronts 30 - 2.5 - 2.5 = 25 m, closing at 10 + 10 m/s
    other, v = box(30.0, 0.0, np.pi), vel(10.0, np.pi)
    t_lon, t_lat = ttc_components(AV_BOX, AV_VEL, other, v)
    assert t_lon == pytest.approx(1.25) and np.isnan(t_lat)
    assert ttc_2d(AV_BOX, AV_VEL, other, v) == pytest.approx(1.25)
    assert act(AV_BOX, AV_VEL, other, v) == pytest.approx(1.25)


def test_rear_end_and_cap():
    # leader 20 m ahead (gap 15 m) at 5 m/s: closing at 5 m/s -> 3 s
    assert ttc_2d(AV_BOX, AV_VEL, box(20.0, 0.0, 0.0), vel(5.0, 0.0)) == pytest.approx(3.0)
    assert act(AV_BOX, AV_VEL, box(20.0, 0.0, 0.0), vel(5.0, 0.0)) == pytest.approx(3.0)
    # at 8 m/s: 15 / 2 = 7.5 s, capped at 5 s
    assert ttc_2d(AV_BOX, AV_VEL, box(20.0, 0.0, 0.0), vel(8.0, 0.0)) == pytest.approx(5.0)
    assert act(AV_BOX, AV_VEL, box(20.0, 0.0, 0.0), vel(8.0, 0.0)) == pytest.approx(5.0)
    assert ttc_components(AV_BOX, AV_VEL, box(20.0, 0.0, 0.0), vel(8.0, 0.0))[0] == pytest.approx(7.5)
    # a faster leader: opening, no value
    assert np.isnan(ttc_2d(AV_BOX, AV_VEL, box(20.0, 0.0, 0.0), vel(12.0, 0.0)))
    assert np.isnan(act(AV_BOX, AV_VEL, box(20.0, 0.0, 0.0), vel(12.0, 0.0)))


def test_crossing():
    # CBV heading +y from (20, -15) at 10 m/s. Half extents in the AV frame: 2.5 + 1 = 3.5 on both axes.
    # Relative position (20, -15), velocity (-10, 10). Longitudinal gap 16.5 closes at t = 1.65, when the
    # lateral offset is -15 + 16.5 = 1.5 < 3.5 (overlapping): t_lon = 1.65. The lateral gap 11.5 closes at
    # 1.15, when the longitudinal offset is 20 - 11.5 = 8.5 > 3.5: no lateral value.
    other, v = box(20.0, -15.0, np.pi / 2), vel(10.0, np.pi / 2)
    t_lon, t_lat = ttc_components(AV_BOX, AV_VEL, other, v)
    assert t_lon == pytest.approx(1.65) and np.isnan(t_lat)
    assert ttc_2d(AV_BOX, AV_VEL, other, v) == pytest.approx(1.65)
    # ACT: nearest corners (2.5, -1) of the AV and (19, -12.5) of the CBV, separation s = (16.5, -11.5),
    # d = |s|, closing rate -(s/d).(v_rel) = 280 / d, so ACT = d^2 / 280 = 404.5 / 280.
    assert box_distance(AV_BOX, other) == pytest.approx(np.hypot(16.5, 11.5))
    assert act(AV_BOX, AV_VEL, other, v) == pytest.approx(404.5 / 280.0)


def test_lateral_ttc_of_a_vehicle_cutting_in_from_the_side():
    # Alongside (same longitudinal position), 5 m to the left, drifting right at 2 m/s: lateral gap
    # 5 - 1 - 1 = 3 m closes in 1.5 s; longitudinal projections overlap throughout.
    other = box(0.0, 5.0, 0.0)
    v_other = AV_VEL + np.array([0.0, -2.0])
    t_lon, t_lat = ttc_components(AV_BOX, AV_VEL, other, v_other)
    assert np.isnan(t_lon) and t_lat == pytest.approx(1.5)
    assert ttc_2d(AV_BOX, AV_VEL, other, v_other) == pytest.approx(1.5)
    assert act(AV_BOX, AV_VEL, other, v_other) == pytest.approx(1.5)


def test_parallel_not_closing_has_no_value():
    # the next lane, same speed
    assert np.isnan(ttc_2d(AV_BOX, AV_VEL, box(0.0, 4.0, 0.0), vel(10.0, 0.0)))
    assert np.isnan(act(AV_BOX, AV_VEL, box(0.0, 4.0, 0.0), vel(10.0, 0.0)))
    # the next lane, slower and ahead: the gap closes longitudinally but the boxes pass side by side,
    # so there is no 2D-TTC; the distance still shrinks, so ACT is defined: corners (2.5, 1) and
    # (17.5, 3), s = (15, 2), rate 75 / |s| -> ACT = |s|^2 / 75.
    assert np.isnan(ttc_2d(AV_BOX, AV_VEL, box(20.0, 4.0, 0.0), vel(5.0, 0.0)))
    assert act(AV_BOX, AV_VEL, box(20.0, 4.0, 0.0), vel(5.0, 0.0)) == pytest.approx(229.0 / 75.0)


def test_symmetric_left_and_right_cut_ins_are_equal():
    left = ttc_2d(AV_BOX, AV_VEL, box(8.0, 3.2, -0.15), vel(6.0, -0.15))
    right = ttc_2d(AV_BOX, AV_VEL, box(8.0, -3.2, 0.15), vel(6.0, 0.15))
    assert np.isfinite(left) and left == pytest.approx(right, abs=1e-12)
    a_left = act(AV_BOX, AV_VEL, box(8.0, 3.2, -0.15), vel(6.0, -0.15))
    a_right = act(AV_BOX, AV_VEL, box(8.0, -3.2, 0.15), vel(6.0, 0.15))
    assert np.isfinite(a_left) and a_left == pytest.approx(a_right, abs=1e-12)


def test_overlap_gives_zero():
    for other in (box(3.0, 0.5, 0.3), box(0.0, 0.0, 1.0), box(0.0, 0.0, 0.0, 1.0, 1.0)):  # incl. containment
        assert bool(boxes_overlap(AV_BOX, other))
        assert ttc_2d(AV_BOX, AV_VEL, other, vel(5.0, 2.0)) == 0.0
        assert act(AV_BOX, AV_VEL, other, vel(5.0, 2.0)) == 0.0
        assert box_distance(AV_BOX, other) == 0.0


def test_vectorised_over_cbvs_and_rotation_invariant():
    others = np.stack([box(30.0, 0.0, np.pi), box(20.0, 0.0, 0.0), box(0.0, 4.0, 0.0), box(20.0, -15.0, np.pi / 2)])
    vs = np.stack([vel(10.0, np.pi), vel(5.0, 0.0), vel(10.0, 0.0), vel(10.0, np.pi / 2)])
    expected_ttc = [1.25, 3.0, np.nan, 1.65]
    expected_act = [1.25, 3.0, np.nan, 404.5 / 280.0]
    np.testing.assert_allclose(ttc_2d(AV_BOX, AV_VEL, others, vs), expected_ttc)
    np.testing.assert_allclose(act(AV_BOX, AV_VEL, others, vs), expected_act)
    # the same scene rotated by 0.7 rad and shifted
    rot = 0.7
    r = np.array([[np.cos(rot), -np.sin(rot)], [np.sin(rot), np.cos(rot)]])
    shift = np.array([12.0, -3.0])

    def move(b):
        b = b.copy()
        b[..., :2] = b[..., :2] @ r.T + shift
        b[..., 2] += rot
        return b

    np.testing.assert_allclose(ttc_2d(move(AV_BOX), AV_VEL @ r.T, move(others), vs @ r.T), expected_ttc)
    np.testing.assert_allclose(act(move(AV_BOX), AV_VEL @ r.T, move(others), vs @ r.T), expected_act)


def test_2d_ttc_is_the_first_contact_time_for_axis_aligned_headings():
    """For a CBV parallel or perpendicular to the AV, 2D-TTC equals the first time the boxes touch."""
    shapely = pytest.importorskip("shapely")
    from rift_env.metrics import box_corners

    rng = np.random.default_rng(0)
    checked = none = 0
    times = np.arange(0.0, 6.0, 0.002)
    for _ in range(300):
        h_av = rng.uniform(-np.pi, np.pi)
        a = box(*rng.uniform(-5, 5, 2), h_av)
        b = box(*(a[:2] + rng.uniform(-25, 25, 2)), h_av + rng.integers(4) * np.pi / 2, rng.uniform(3, 6),
                rng.uniform(1.5, 2.5))
        va = vel(rng.uniform(0, 12), h_av)
        p = b[:2] - a[:2]  # mostly towards each other, so that about half of the scenes collide
        vb = va - p / np.linalg.norm(p) * rng.uniform(2, 15) + rng.normal(0, 3, 2)
        if bool(boxes_overlap(a, b)):
            continue
        t = float(ttc_2d(a, va, b, vb, cap=np.inf))
        # brute force with shapely: first sampled time with a positive-area intersection
        moved_b = np.repeat(b[None], times.size, axis=0)
        moved_b[:, :2] += times[:, None] * (vb - va)
        area = shapely.area(shapely.intersection(shapely.polygons(box_corners(a)),
                                                 shapely.polygons(box_corners(moved_b))))
        hits = np.flatnonzero(area > 1e-9)
        if hits.size:
            assert t == pytest.approx(times[hits[0]], abs=0.003)
            checked += 1
        else:
            assert np.isnan(t) or t > times[-1] - 0.003
            none += 1
    assert checked >= 100 and none >= 100


def test_overlap_and_distance_agree_with_shapely():
    shapely = pytest.importorskip("shapely")
    from rift_env.metrics import box_corners

    rng = np.random.default_rng(2)
    a = np.stack([box(*rng.uniform(-3, 3, 2), rng.uniform(-np.pi, np.pi), rng.uniform(3, 6), rng.uniform(1.5, 2.5))
                  for _ in range(2000)])
    b = np.stack([box(*rng.uniform(-8, 8, 2), rng.uniform(-np.pi, np.pi), rng.uniform(3, 6), rng.uniform(1.5, 2.5))
                  for _ in range(2000)])
    pa, pb = shapely.polygons(box_corners(a)), shapely.polygons(box_corners(b))
    expected_overlap = shapely.area(shapely.intersection(pa, pb)) > 1e-9
    np.testing.assert_array_equal(boxes_overlap(a, b), expected_overlap)
    np.testing.assert_allclose(box_distance(a, b), shapely.distance(pa, pb), atol=1e-9)
    assert 200 < expected_overlap.sum() < 1800


def test_act_uses_the_exact_distance_and_its_rate():
    shapely = pytest.importorskip("shapely")
    from shapely.geometry import Polygon

    from rift_env.metrics import box_corners

    rng = np.random.default_rng(1)
    checked = 0
    for _ in range(200):
        a = box(0.0, 0.0, rng.uniform(-np.pi, np.pi), rng.uniform(3, 6), rng.uniform(1.5, 2.5))
        b = box(*rng.uniform(-15, 15, 2), rng.uniform(-np.pi, np.pi), rng.uniform(3, 6), rng.uniform(1.5, 2.5))
        if bool(boxes_overlap(a, b)):
            continue
        va, vb = rng.uniform(-10, 10, 2), rng.uniform(-10, 10, 2)
        d = Polygon(box_corners(a)).distance(Polygon(box_corners(b)))
        assert float(box_distance(a, b)) == pytest.approx(d, abs=1e-9)
        h = 1e-6
        shifted = [b.copy(), b.copy()]
        shifted[0][:2] += h * (vb - va)
        shifted[1][:2] -= h * (vb - va)
        rate = -(Polygon(box_corners(shifted[0])).distance(Polygon(box_corners(a)))
                 - Polygon(box_corners(shifted[1])).distance(Polygon(box_corners(a)))) / (2 * h)
        value = float(act(a, va, b, vb, cap=np.inf))
        if rate > 1e-3:
            assert value == pytest.approx(d / rate, rel=1e-4)
            checked += 1
        elif rate < -1e-3:
            assert np.isnan(value)
    assert checked >= 50
    assert shapely.__version__


def test_bad_shapes_raise():
    with pytest.raises(ValueError, match=r"box_a must have shape \(\.\.\., 5\)"):
        ttc_2d(np.zeros(4), AV_VEL, AV_BOX, AV_VEL)
    with pytest.raises(ValueError, match=r"velocity_b must have shape \(\.\.\., 2\)"):
        act(AV_BOX, AV_VEL, AV_BOX, np.zeros(3))


# --- statistics guards ---------------------------------------------------------------------------
def test_shapiro_guards_and_seeded_subsample():
    for few in ([], [1.0], [1.0, 2.0], [1.0, np.nan, np.inf, 2.0]):
        s = shapiro_w(few, np.random.default_rng(0))
        assert np.isnan(s.value) and not s.ok and "fewer than 3" in s.note
    constant = shapiro_w(np.ones(10), np.random.default_rng(0))
    assert np.isnan(constant.value) and "equal" in constant.note
    x = np.random.default_rng(5).exponential(size=12_000)
    a = shapiro_w(x, np.random.default_rng(42))
    b = shapiro_w(x, np.random.default_rng(42))
    c = shapiro_w(x, np.random.default_rng(43))
    assert a.value == b.value and a.n == 5000 and "subsample of 5000 of 12000" in a.note
    assert c.value != a.value and 0.0 < a.value < 1.0
    small = shapiro_w(x[:100], np.random.default_rng(0))
    assert small.n == 100 and small.note == ""
    assert small.value == scipy.stats.shapiro(x[:100]).statistic  # scipy's test, bit for bit
    assert shapiro_w(np.random.default_rng(0).normal(size=4000), 0).value > 0.99


def test_wasserstein_is_scipys_distance():
    rng = np.random.default_rng(3)
    for n in (3, 10, 4999, 6000):  # 6000: a seeded subsample of 5000 pairs
        speeds, limits = rng.gamma(4.0, 2.0, n), rng.choice([8.33, 13.9, 22.2], n)
        stat = wasserstein(speeds, limits, 5)
        keep = np.sort(np.random.default_rng(5).choice(n, 5000, replace=False)) if n > 5000 else slice(None)
        assert stat.value == pytest.approx(scipy.stats.wasserstein_distance(speeds[keep], limits[keep]), rel=1e-12)


def test_wasserstein_guards_and_values():
    assert np.isnan(wasserstein([1.0, 2.0], [1.0, 2.0], np.random.default_rng(0)).value)
    x = np.random.default_rng(0).normal(10.0, 2.0, size=500)
    assert wasserstein(x, x, 0).value == pytest.approx(0.0)
    assert wasserstein(x, x + 1.5, 0).value == pytest.approx(1.5)  # a shift moves every sample 1.5
    assert wasserstein([10.0, 12.0, 14.0], [13.9, 13.9, 13.9], 0).value == pytest.approx((3.9 + 1.9 + 0.1) / 3)
    big = np.random.default_rng(1).uniform(0, 14, size=9000)
    limits = np.full_like(big, 13.9)
    a, b = wasserstein(big, limits, np.random.default_rng(7)), wasserstein(big, limits, np.random.default_rng(7))
    assert a.value == b.value and a.n == 5000 and a.note.startswith("seeded subsample")
    with pytest.raises(ValueError, match="same number of samples"):
        wasserstein([1.0, 2.0, 3.0], [1.0, 2.0], 0)


# --- comfort, driving score, blocking ------------------------------------------------------------
def test_uncomfortable_bounds_are_strict():
    eps = 1e-9
    cases = [  # (a_long, a_lat, jerk, uncomfortable)
        (0.0, 0.0, 0.0, False),
        (-4.05, 0.0, 0.0, True), (-4.05 + eps, 0.0, 0.0, False),
        (2.40, 0.0, 0.0, True), (2.40 - eps, 0.0, 0.0, False),
        (0.0, 4.89, 0.0, True), (0.0, -4.89, 0.0, True), (0.0, 4.89 - eps, 0.0, False), (0.0, -4.89 + eps, 0.0, False),
        (0.0, 0.0, 8.37, True), (0.0, 0.0, -8.37, True), (0.0, 0.0, 8.37 - eps, False), (0.0, 0.0, -8.37 + eps, False),
        (0.0, 0.0, np.nan, False), (-5.0, 0.0, np.nan, True),
    ]
    a_long, a_lat, jerk, expected = (np.array(c) for c in zip(*cases, strict=True))
    np.testing.assert_array_equal(uncomfortable(a_long, a_lat, jerk), expected.astype(bool))


def test_driving_score_table():
    assert INFRACTION_PENALTIES["collision_vehicle"] == 0.6 and INFRACTION_PENALTIES["collision_static"] == 0.65
    assert set(INFRACTION_PENALTIES) == {"collision_pedestrian", "collision_vehicle", "collision_static", "red_light",
                                         "stop_sign"}
    assert driving_score(80.0, {}) == pytest.approx(80.0)
    assert driving_score(80.0, {"collision_vehicle": 1}) == pytest.approx(48.0)
    assert driving_score(50.0, {"collision_vehicle": 2, "collision_static": 1}) == pytest.approx(50 * 0.36 * 0.65)
    np.testing.assert_allclose(driving_score(np.array([100.0, 40.0]), {"collision_vehicle": np.array([0, 1])}),
                               [100.0, 24.0])
    with pytest.raises(ValueError, match="unknown infraction 'collision_tree'"):
        driving_score(50.0, {"collision_tree": 1})


def test_leaderboard_driving_score_by_hand():
    assert AV_INFRACTIONS == ("collision_vehicle", "offroad", "right_of_way", "blocked", "route_timeout")
    assert dict(AV_INFRACTION_PENALTIES) == {"collision_vehicle": 0.6, "offroad": 0.65, "right_of_way": 0.7,
                                             "blocked": 1.0, "route_timeout": 1.0}
    events = ["collision_vehicle", "right_of_way", "collision_vehicle", "offroad", "blocked"]
    infractions = AVInfractions.from_events(events)
    assert infractions.counts() == {"collision_vehicle": 2, "offroad": 1, "right_of_way": 1, "blocked": 1,
                                    "route_timeout": 0}
    assert infractions.total == 5
    # 0.6 * 0.6 * 0.65 * 0.7 * 1 = 0.1638; 80 % of the route: DS = 13.104
    assert infraction_penalty(infractions) == pytest.approx(0.1638)
    assert leaderboard_driving_score(80.0, infractions) == pytest.approx(13.104)
    assert leaderboard_driving_score(80.0, AVInfractions()) == 80.0
    assert leaderboard_driving_score(120.0, AVInfractions(route_timeout=1)) == 100.0  # clipped; a timeout costs no factor
    assert np.isnan(leaderboard_driving_score(float("nan"), AVInfractions()))
    with pytest.raises(ValueError, match="unknown AV infraction"):
        AVInfractions.from_events(["collision_tree"])
    with pytest.raises(ValueError, match="int >= 0"):
        AVInfractions(offroad=-1)


def test_blocked_by_needs_an_obstruction_inside_the_blocking_stop():
    stop, moving = np.zeros(31), np.ones(5)
    speeds = np.r_[moving, stop]
    assert not blocked_by(speeds, np.zeros(36, bool), 0.1)  # blocked, but nothing obstructed
    assert blocked_by(speeds, np.r_[np.zeros(35, bool), True], 0.1)  # obstructed at the last standing step
    assert not blocked_by(speeds, np.r_[True, np.zeros(35, bool)], 0.1)  # obstructed while it was moving
    short = np.r_[moving, np.zeros(30)]  # 3.0 s standing: not blocked
    assert not blocked_by(short, np.ones(35, bool), 0.1)
    with pytest.raises(ValueError, match="same length"):
        blocked_by(speeds, np.zeros(3, bool), 0.1)


def test_blocked_rule_matches_the_simulator():
    assert not is_blocked(np.zeros(30), 0.1)  # 3.0 s standing: not more than 3 s
    assert is_blocked(np.zeros(31), 0.1)
    assert not is_blocked(np.r_[np.zeros(20), 1.0, np.zeros(20)], 0.1)  # interrupted
    assert not is_blocked(np.full(100, 0.1), 0.1)  # 0.1 m/s is not below 0.1 m/s


# --- scripted episodes: DS, BR, CPK ----------------------------------------------------------------
def scripted_sim(**overrides):
    # delta tiny: the hand-placed BV never becomes a CBV
    return RiftSimulation(make_config(num_vehicles=0, **{"delta": 1e-3, **overrides}))


def run_scripted(sim, recorder, av_control, max_steps=1000):
    world = sim.world
    start = world.av.position.copy()
    steps = 0
    while not world.scenario_over and steps < max_steps:
        world.advance({}, av_control=av_control)
        recorder.update(sim)
        steps += 1
    return recorder.end_episode(sim), start


def test_scripted_collision_blocked_and_goal_give_ds_and_br(scenario):
    sim, recorder = scripted_sim(), MetricsRecorder()
    world = sim.world
    route_length = sum(world.graph.lengths[lane] for lane in AV_ROUTE) - 20.0

    # 1. The AV accelerates into a BV that starts from standstill 100 m ahead on its lane.
    world.reset(0, populate=False)
    world.place(AV_ROUTE, 20.0, 10.0, role="av")
    world.place(AV_ROUTE, 120.0, 0.0)
    recorder.reset(sim)
    collided, start = run_scripted(sim, recorder, (3.0, 0.0))
    assert collided.end_reason == "av_collision" and collided.av_collisions == 1 and not collided.blocked
    # the route is straight (x = 2), so the completion is the displacement over the route length
    assert collided.av_route_length == pytest.approx(route_length)
    completion = 100.0 * np.linalg.norm(world.av.position - start) / route_length
    assert collided.route_completion == pytest.approx(completion, rel=1e-9) and 10.0 < completion < 100.0
    assert collided.driving_score == pytest.approx(completion * 0.6)

    # 2. The AV stands still: blocked after more than 3 s.
    world.reset(0, populate=False)
    world.place(AV_ROUTE, 20.0, 0.0, role="av")
    recorder.reset(sim)
    blocked, _ = run_scripted(sim, recorder, (0.0, 0.0))
    assert blocked.end_reason == "av_blocked" and blocked.blocked and blocked.av_speed.size == 31
    assert blocked.route_completion == 0.0 and blocked.driving_score == 0.0

    # 3. The rule-based AV alone drives to its goal: 100 %.
    world.reset(0, populate=False)
    world.place(AV_ROUTE, 20.0, 10.0, role="av")
    recorder.reset(sim)
    goal, _ = run_scripted(sim, recorder, None)
    assert goal.end_reason == "av_goal" and goal.route_completion == 100.0 and goal.driving_score == 100.0

    metrics = describe(recorder)
    assert metrics.mean["DS"] == pytest.approx((completion * 0.6 + 0.0 + 100.0) / 3)
    assert metrics.mean["BR"] == 0.0  # blocked, but by no CBV
    assert metrics.mean["Blocked"] == pytest.approx(1 / 3) and metrics.count["Blocked"] == 1
    assert metrics.mean["RC"] == pytest.approx((completion + 0.0 + 100.0) / 3)
    assert metrics.mean["Collisions"] == pytest.approx(1 / 3) and metrics.mean["IP"] == pytest.approx((0.6 + 1 + 1) / 3)
    assert metrics.count["DS"] == metrics.count["BR"] == 3
    assert metrics.mean["RP"] == 0.0  # no CBV drove
    assert np.isnan(metrics.mean["CPK"]) and np.isnan(metrics.mean["S-SW"])
    # the AV closing on the BV of scene 1 counts under the paper's convention (all vehicles within 60 m),
    # not under the CBV-pairs one (no CBV)
    assert 0.0 <= metrics.mean["2D-TTC"] < 5.0 and np.isnan(describe(recorder, CBV_PAIRS).mean["2D-TTC"])


def test_scripted_cbv_collision_counts_once_and_cpk(scenario):
    sim, recorder = RiftSimulation(make_config(num_vehicles=0)), MetricsRecorder()
    world = sim.world
    world.reset(0, populate=False)
    world.place(AV_ROUTE, 125.0, 8.0, role="av")
    bv = world.place(BV_ROUTE, 129.0, 8.0)
    assert world.select_new_cbvs() == [bv.vehicle_id]
    recorder.reset(sim)  # begin after the selection: the CBV is driven from the next step
    vid = bv.vehicle_id
    world.place([("o1", "ir1", 0)], 140.0, 0.0)  # parked right ahead of the CBV
    driven = 0.0
    released = None
    while released is None:
        before = world.vehicle(vid).position.copy()
        events = world.advance({vid: (3.0, 0.0)})
        recorder.update(sim)
        driven += float(np.linalg.norm(world.vehicle(vid).position - before))
        released = events.released.get(vid)
    assert released == "collision"
    for _ in range(3):  # the scene goes on: the crashed CBV is removed, nothing is counted again
        world.advance({})
        recorder.update(sim)
    record = recorder.end_episode(sim)
    assert record.cbv_collisions == 1
    assert set(record.cbv_id.tolist()) == {vid} and len(set(record.step.tolist())) == record.num_samples
    assert record.distance.sum() == pytest.approx(driven)
    np.testing.assert_allclose(record.acceleration, 3.0)
    assert np.isnan(record.jerk[0]) and np.allclose(record.jerk[1:], 0.0)
    metrics = summarize(recorder)
    assert metrics["RP"] == pytest.approx(driven)
    assert metrics["CPK"] == pytest.approx(1.0 / (driven / 1000.0))
    assert metrics["ORR"] == 0.0 and metrics["Jerk"] == 0.0 and metrics["|Jerk|"] == 0.0
    assert metrics["UCR"] == 100.0  # 3 m/s2 >= 2.40 m/s2 at every sample
    assert metrics["HA"] == 0.0  # |a| = 3 m/s2 is not above 3 m/s2


@pytest.mark.parametrize("with_events", [True, False])
def test_a_collision_of_two_cbvs_counts_once(scenario, with_events):
    sim, recorder = RiftSimulation(make_config(num_vehicles=0, max_cbvs=2)), MetricsRecorder()
    world = sim.world
    world.reset(0, populate=False)
    world.place(AV_ROUTE, 125.0, 8.0, role="av")
    rear, front = world.place(BV_ROUTE, 129.0, 8.0), world.place(BV_ROUTE, 135.0, 8.0)
    assert sorted(world.select_new_cbvs()) == [rear.vehicle_id, front.vehicle_id]
    recorder.reset(sim)
    collisions = []
    while world.cbvs:
        controls = {vid: (4.0 if vid == rear.vehicle_id else -5.0, 0.0) for vid in world.cbvs}
        events = world.advance(controls)
        recorder.update(sim, events if with_events else None)
        collisions += events.collisions
    assert collisions == [(rear.vehicle_id, front.vehicle_id)]
    record = recorder.end_episode(sim)
    assert record.cbv_collisions == 1


def test_update_after_end_needs_reset():
    sim, recorder = scripted_sim(), MetricsRecorder()
    sim.world.reset(0, populate=False)
    sim.world.place(AV_ROUTE, 20.0, 10.0, role="av")
    recorder.reset(sim)
    sim.world.advance({})
    recorder.update(sim)
    first = recorder.end_episode(sim)
    assert recorder.end_episode(sim) is first and len(recorder.episodes) == 1
    with pytest.raises(RuntimeError, match="call reset"):
        recorder.update(sim)


# --- the recorder on a real episode ----------------------------------------------------------------
def test_recorder_on_a_real_parallel_env_episode():
    env = rift_env.parallel_env()
    policy = rift_env.ReferenceLineFollower()
    recorder = MetricsRecorder()
    detach = recorder.attach(env.sim)

    # Independent bookkeeping: every CBV displacement, measured where CBVs are moved.
    world = env.sim.world
    moved = {"distance": 0.0, "samples": 0}
    step_cbvs = world._step_cbvs

    def measuring_step_cbvs(controls, dt):
        before = {vid: world.vehicles[vid].position.copy() for vid in controls}
        step_cbvs(controls, dt)
        moved["distance"] += sum(float(np.linalg.norm(world.vehicles[v].position - p)) for v, p in before.items())
        moved["samples"] += len(controls)

    world._step_cbvs = measuring_step_cbvs
    obs, _ = env.reset(seed=1_000_000)
    while env.agents:
        obs, *_ = env.step({a: policy(obs[a]) for a in env.agents})
    detach()

    assert len(recorder.episodes) == 1
    record = recorder.episodes[0]
    assert record.end_reason == world.end_reason and record.note == ""
    assert record.num_samples == moved["samples"] > 0
    pairs = set(zip(record.cbv_id.tolist(), record.step.tolist(), strict=True))
    assert len(pairs) == record.num_samples  # every sample counted once
    assert record.distance.sum() == pytest.approx(moved["distance"], rel=1e-12)
    expected_ds = (record.route_completion * 0.6 ** record.av_collisions * 0.65 ** record.av_offroad
                   * 0.7 ** record.av_right_of_way)
    assert record.driving_score == pytest.approx(expected_ds) and 0.0 <= record.driving_score <= 100.0

    # the recorder kept the interaction pairs and the BV samples the metrics need
    assert record.pair_step.size > 0 and record.bv_samples > 0 and 0 <= record.bv_harsh <= record.bv_samples
    near = record.pair_distance <= record.interaction_radius
    assert np.all(near | record.pair_cbv)  # beyond the radius only the driven CBVs
    assert np.all(np.isfinite(record.pair_ttc) | np.isfinite(record.pair_act))
    assert np.all(np.isin(record.pair_step, np.flatnonzero(record.av_speed > 3.0) + 1))

    summary = describe(recorder)
    metrics = summary.mean
    assert tuple(metrics) == METRIC_KEYS == tuple(METRICS)
    assert all(isinstance(v, float) for v in metrics.values())
    assert metrics["RP"] == pytest.approx(moved["distance"], rel=1e-12)
    for key in ("S-SW", "S-WD", "A-SW", "CPK", "RP", "ORR", "UCR", "Jerk", "|Jerk|", "HA", "HA-BV", "DS", "BR"):
        assert np.isfinite(metrics[key]), key
    for options in CONVENTIONS.values():
        other = describe(recorder, options)
        for key in ("2D-TTC", "ACT"):
            assert np.isfinite(other.mean[key]) == (other.count[key] > 0), key
            if other.count[key]:
                assert 0.0 <= other.mean[key] <= 5.0
    paper, pairs = describe(recorder, PAPER), describe(recorder, CBV_PAIRS)
    assert paper.count["2D-TTC"] <= len(set(record.pair_step.tolist()))  # at most one value per frame
    assert pairs.count["2D-TTC"] == int(np.sum(np.isfinite(record.pair_ttc) & record.pair_cbv))
    assert 0.0 < metrics["S-SW"] <= 1.0 and 0.0 <= metrics["ORR"] <= 100.0 and 0.0 <= metrics["UCR"] <= 100.0
    assert summarize(recorder) == metrics  # deterministic

    # Detached: a new episode is not recorded.
    obs, _ = env.reset(seed=1_000_001)
    env.step({a: policy(obs[a]) for a in env.agents})
    assert len(recorder.episodes) == 1


def test_attach_twice_raises_and_two_recorders_agree():
    env = rift_env.parallel_env()
    recorder, other = MetricsRecorder(), MetricsRecorder()
    detach = recorder.attach(env.sim)
    with pytest.raises(RuntimeError, match="already attached"):
        recorder.attach(env.sim)
    other.attach(env.sim)
    obs, _ = env.reset(seed=2)
    policy = rift_env.ReferenceLineFollower()
    for _ in range(10):
        if not env.agents:
            break
        obs, *_ = env.step({a: policy(obs[a]) for a in env.agents})
    a, b = summarize(recorder), summarize(other)
    assert a.keys() == b.keys() and all(a[k] == b[k] or (np.isnan(a[k]) and np.isnan(b[k])) for k in a)
    detach()
    assert env.sim.observers == [other]


def test_metrics_import_no_torch():
    code = ("import sys, rift_env.metrics\n"
            "bad = sorted(m for m in sys.modules if m.split('.')[0] in ('torch', 'rift_agents'))\n"
            "sys.exit(1 if bad else 0)\n")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stdout + result.stderr


# --- the conventions on a hand-worked scene ---------------------------------------------------------
class _Vehicle:
    LENGTH, WIDTH = 5.0, 2.0

    def __init__(self, vid):
        self.vehicle_id, self.crashed = vid, False
        self.lane = SimpleNamespace(speed_limit=10.0)
        self.action = {"acceleration": 0.0, "steering": 0.0}

    def route_remaining(self):
        return 100.0


class _Scene:
    """The minimal simulation the recorder reads: vehicles placed by hand at every frame."""

    def __init__(self, ids, cbvs):
        self.world = SimpleNamespace(vehicles={vid: _Vehicle(vid) for vid in ids}, step_count=0, history={},
                                     end_reason=None, cbvs={vid: SimpleNamespace(selected_step=0) for vid in cbvs},
                                     config=SimpleNamespace(episode=SimpleNamespace(
                                         dt=0.1, blocked_speed=0.1, blocked_duration_s=3.0)))
        self.world.av = self.world.vehicles[AV_ID]

    def frame(self, states):
        """``states``: vid -> (x, y, heading, speed, a_long); one world step."""
        world = self.world
        world.step_count += 1
        for vid, (x, y, heading, speed, acc) in states.items():
            v = world.vehicles[vid]
            v.position, v.heading, v.speed = np.array([x, y], dtype=float), heading, speed
            v.action = {"acceleration": acc, "steering": 0.0}
            world.history.setdefault(vid, []).append((world.step_count, x, y, heading, speed, acc, 0.0))

    def yaw_rate(self, vid):
        return 0.0

    def is_offroad(self, vid):
        return False


def hand_worked_record(radius=60.0):
    """AV (id 0) east at 10 m/s; CBV A; BVs B (same lane) and C (65 m south, driving north at 20 m/s).

    Per frame (AV box 5 x 2 m at the origin; every pair axis-aligned, so ACT equals the TTC where the
    TTC is defined):

    1. A 30 m ahead, oncoming at 10 m/s: gap 25 m, closing 20 m/s -> 1.25 s. B 20 m ahead at 5 m/s:
       gap 15 m, closing 5 m/s -> 3 s.
    2. A 80 m to the north driving south at 10 m/s: no TTC (it passes behind), ACT: gap 80 - 1 - 2.5 =
       76.5 m closing at 10 m/s -> 7.65 s (beyond 60 m). B at 8 m/s: 15 / 2 = 7.5 s.
    3. A 22.5 m ahead, standing, facing the AV: gap 17.5 m at 10 m/s -> 1.75 s. B 10 m ahead at 5 m/s:
       gap 5 m -> 1 s.

    C, every frame: no TTC (it crosses the AV's path far behind it), ACT: gap
    65 - 1 - 2.5 = 61.5 m closing at 20 m/s -> 3.075 s, but it is 65 m away.
    """
    scene = _Scene([AV_ID, 1, 2, 3], cbvs=[1])
    recorder = MetricsRecorder(interaction_radius=radius)
    recorder.reset(scene)
    av = (0.0, 0.0, 0.0, 10.0, 0.0)
    c = (0.0, -65.0, np.pi / 2, 20.0)
    scene.frame({AV_ID: av, 1: (30.0, 0.0, np.pi, 10.0, 4.0), 2: (20.0, 0.0, 0.0, 5.0, 3.0), 3: (*c, 0.5)})
    recorder.update(scene)
    scene.frame({AV_ID: av, 1: (0.0, 80.0, -np.pi / 2, 10.0, -3.5), 2: (20.0, 0.0, 0.0, 8.0, -3.2), 3: (*c, 0.5)})
    recorder.update(scene)
    scene.frame({AV_ID: av, 1: (22.5, 0.0, np.pi, 0.0, 3.0), 2: (10.0, 0.0, 0.0, 5.0, 1.0), 3: (*c, 3.01)})
    recorder.update(scene)
    return recorder.end_episode()


def test_the_hand_worked_pairs():
    record = hand_worked_record(radius=100.0)
    got = {(int(s), int(a)): (t, x) for s, a, t, x in zip(record.pair_step, record.pair_actor, record.pair_ttc,
                                                          record.pair_act, strict=True)}
    expected = {(1, 1): (1.25, 1.25), (1, 2): (3.0, 3.0), (1, 3): (np.nan, 3.075),
                (2, 1): (np.nan, 7.65), (2, 2): (7.5, 7.5), (2, 3): (np.nan, 3.075),
                (3, 1): (1.75, 1.75), (3, 2): (1.0, 1.0), (3, 3): (np.nan, 3.075)}
    assert set(got) == set(expected)
    for key, values in expected.items():
        np.testing.assert_allclose(got[key], values, atol=1e-9, err_msg=str(key))
    assert record.pair_cbv.tolist() == [a == 1 for a in record.pair_actor.tolist()]
    np.testing.assert_allclose(record.pair_distance[record.pair_actor == 3], 65.0)


def test_paper_and_cbv_pair_conventions_by_hand():
    record = hand_worked_record()  # radius 60 m: C is left out, A only where it is a driven CBV
    # paper: per-frame minima TTC 1.25, 7.5 (>= 5 s: dropped), 1.0; ACT 1.25, 7.5 (dropped), 1.0
    paper = describe(record)
    assert paper.mean["2D-TTC"] == pytest.approx((1.25 + 1.0) / 2) and paper.count["2D-TTC"] == 2
    assert paper.mean["ACT"] == pytest.approx((1.25 + 1.0) / 2) and paper.count["ACT"] == 2
    # one value per (step, CBV), capped at 5 s and kept: TTC 1.25, 1.75; ACT 1.25, 5 (7.65), 1.75
    pairs = describe(record, CBV_PAIRS)
    assert pairs.mean["2D-TTC"] == pytest.approx(1.5) and pairs.count["2D-TTC"] == 2
    assert pairs.mean["ACT"] == pytest.approx((1.25 + 5.0 + 1.75) / 3) and pairs.count["ACT"] == 3
    # a lower threshold drops more frames; a larger radius needs records made with it
    assert describe(record, MetricOptions(ttc_threshold=1.1)).mean["2D-TTC"] == pytest.approx(1.0)
    with pytest.raises(ValueError, match="exceeds the 60"):
        describe(record, MetricOptions(interaction_radius=100.0))
    wide = describe(hand_worked_record(radius=100.0), MetricOptions(interaction_radius=100.0))
    assert wide.mean["2D-TTC"] == pytest.approx(1.125)  # C has no TTC
    assert wide.mean["ACT"] == pytest.approx((1.25 + 3.075 + 1.0) / 3)  # frame 2: C's 3.075 s

    # CBV A: a_long 4, -3.5, 3 -> HA 2 of 3 (3 is not above 3); jerk -, -75, +65 m/s3
    assert paper.mean["HA"] == pytest.approx(200.0 / 3) and paper.count["HA"] == 3
    assert paper.mean["Jerk"] == pytest.approx(-5.0) and paper.mean["|Jerk|"] == pytest.approx(70.0)
    # BVs B (3, -3.2, 1) and C (0.5, 0.5, 3.01): 2 of 6 samples above 3 m/s2
    assert (record.bv_samples, record.bv_harsh) == (6, 2)
    assert paper.mean["HA-BV"] == pytest.approx(100.0 / 3) and paper.count["HA-BV"] == 6
    with pytest.raises(ValueError, match="HA-BV"):
        describe(record, MetricOptions(harsh_acceleration=2.0))
    assert describe(record, MetricOptions(harsh_acceleration=2.0), keys=["HA"]).mean["HA"] == 100.0
    # A-Lim: none of A's 4, -3.5, 3 is at the 5 m/s2 limit; with a 3.5 m/s2 limit -3.5 is, 4 is beyond it
    assert paper.mean["A-Lim"] == 0.0 and paper.count["A-Lim"] == 3
    assert describe(record, MetricOptions(acceleration_limit=3.5), keys=["A-Lim"]).mean["A-Lim"] == pytest.approx(200 / 3)
    # A-SW: Shapiro-Wilk of |a| (paper) or of the signed a
    assert paper.mean["A-SW"] == pytest.approx(scipy.stats.shapiro([4.0, 3.5, 3.0]).statistic)
    assert pairs.mean["A-SW"] == pytest.approx(scipy.stats.shapiro([4.0, -3.5, 3.0]).statistic)


def test_the_registry_is_the_one_source_and_options_are_checked():
    assert tuple(METRICS) == METRIC_KEYS
    assert {k: s.unit for k, s in METRICS.items()} == dict(METRIC_UNITS)
    assert {k: s.description for k, s in METRICS.items()} == dict(METRIC_DESCRIPTIONS)
    assert {"HA", "HA-BV", "Jerk", "|Jerk|"} <= set(METRICS) and METRICS["HA-BV"].subject == "bv"
    assert CONVENTIONS["paper"] == MetricOptions() and CONVENTIONS["cbv-pairs"].interaction == "cbv-pairs"
    assert MetricOptions.from_dict(CBV_PAIRS.to_dict()) == CBV_PAIRS
    for bad in ({"interaction": "pairs"}, {"acceleration_normality": "square"}, {"ttc_threshold": 0.0},
                {"interaction_radius": float("nan")}, {"max_samples": 2}):
        with pytest.raises(ValueError):
            MetricOptions(**bad)
    with pytest.raises(ValueError, match="unknown metric"):
        describe(hand_worked_record(), keys=["TTC"])
    # the descriptions name the convention in use
    assert "within 60 m" in metric_description("2D-TTC") and "driven CBV" in metric_description("ACT", CBV_PAIRS)
    assert "|a_long|" in metric_description("A-SW") and "signed" in metric_description("A-SW", CBV_PAIRS)
    with pytest.raises(ValueError, match="harsh_acceleration"):
        MetricsRecorder(harsh_acceleration=-1.0)


# --- the AV's infractions in scripted scenes (CARLA leaderboard driving score) -----------------------
def run_with_events(sim, recorder, av_control, max_steps=1000):
    world = sim.world
    steps = 0
    while not world.scenario_over and steps < max_steps:
        events = world.advance({}, av_control=av_control)
        recorder.update(sim, events)
        steps += 1
    return recorder.end_episode(sim)


@pytest.mark.parametrize("backend", ["python", "compiled"])
def test_the_av_drives_on_after_collisions_and_each_counts(backend):
    """end_on_av_collision=False: the AV hits two standing BVs in turn, drives on to its goal; each hit
    costs 0.6, so DS = 100 * 0.36."""
    sim, recorder = scripted_sim(end_on_av_collision=False, traffic_backend=backend), MetricsRecorder()
    world = sim.world
    world.reset(0, populate=False)
    world.place(AV_ROUTE, 20.0, 10.0, role="av")
    crawl = DriverParams(speed_factor=0.01)  # about 0.1 m/s: they stay where they are
    first, second = world.place(AV_ROUTE, 60.0, 0.0, params=crawl), world.place(AV_ROUTE, 100.0, 0.0, params=crawl)
    recorder.reset(sim)
    record = run_with_events(sim, recorder, (1.0, 0.0))
    assert record.end_reason == "av_goal" and record.route_completion == 100.0
    assert record.av_collisions == 2 and first.vehicle_id not in world.vehicles and second.vehicle_id not in world.vehicles
    assert not world.av.crashed and record.infractions.counts() == {
        "collision_vehicle": 2, "offroad": 0, "right_of_way": 0, "blocked": 0, "route_timeout": 0}
    assert record.driving_score == pytest.approx(100.0 * 0.6 ** 2)
    # the default ends the scenario at the first collision: the documented variant
    sim, recorder = scripted_sim(traffic_backend=backend), MetricsRecorder()
    sim.world.reset(0, populate=False)
    sim.world.place(AV_ROUTE, 20.0, 10.0, role="av")
    sim.world.place(AV_ROUTE, 60.0, 0.0)
    recorder.reset(sim)
    record = run_with_events(sim, recorder, (1.0, 0.0))
    assert record.end_reason == "av_collision" and record.av_collisions == 1
    assert record.driving_score == pytest.approx(record.route_completion * 0.6)


def test_leaving_the_road_counts_once_per_exit():
    """The AV steers off its lane and drives on beside the road for 2 s: one off-road infraction (0.65),
    not one per step."""
    sim, recorder = scripted_sim(), MetricsRecorder()
    world = sim.world
    world.reset(0, populate=False)
    world.place(AV_ROUTE, 20.0, 8.0, role="av")
    recorder.reset(sim)
    for step in range(40):  # turn towards the road's edge; it is left at about step 19, off-road from then on
        steer = 0.3 if step < 10 else 0.0
        events = world.advance({}, av_control=(0.0, steer))
        recorder.update(sim, events)
    record = recorder.end_episode(sim)
    assert sim.is_offroad(AV_ID) and record.av_offroad == 1
    assert record.driving_score == pytest.approx(record.route_completion * 0.65)


def test_entering_a_junction_without_right_of_way_counts_and_a_granted_entry_does_not():
    """A vehicle stands in the crossing movement: the externally driven AV that drives into its own
    movement 4 m later fails to yield (0.7); the rule-based AV, 40 m before the junction, waits for its
    grant and enters with right of way."""
    movement, crossing = AV_ROUTE[1], BV_ROUTE[1]
    for av_control, before, expected in (((0.0, 0.0), 4.0, 1), (None, 40.0, 0)):
        sim, recorder = scripted_sim(), MetricsRecorder()
        world = sim.world
        world.reset(0, populate=False)
        approach_length = world.graph.lengths[AV_ROUTE[0]]
        world.place(AV_ROUTE, approach_length - before, 8.0, role="av")
        world.place([crossing, BV_ROUTE[2]], world.graph.lengths[crossing] - 3.0, 0.0)
        recorder.reset(sim)
        for _ in range(150):
            events = world.advance({}, av_control=av_control)
            recorder.update(sim, events)
            if world.scenario_over or world.av.lane_index == AV_ROUTE[2]:
                break
        record = recorder.end_episode(sim)
        assert world.av.lane_index == AV_ROUTE[2]  # it went through
        assert movement in world.junction.lanes and record.av_collisions == 0
        assert record.av_right_of_way == expected, av_control
        assert record.driving_score == pytest.approx(record.route_completion * 0.7 ** expected)


def test_a_cbv_standing_in_front_of_the_blocked_av_counts_for_br():
    """The AV stands 12 m behind a standing CBV for more than 3 s: blocked by a CBV (BR); with the CBV
    9 m behind it, it is blocked, but not by a CBV."""
    for cbv_s, by_cbv in ((32.0, True), (11.0, False)):
        sim, recorder = scripted_sim(), MetricsRecorder()
        world = sim.world
        world.reset(0, populate=False)
        world.place(AV_ROUTE, 20.0, 0.0, role="av")
        bv = world.place(AV_ROUTE, cbv_s, 0.0)
        world.cbvs[bv.vehicle_id] = CBVState(bv.vehicle_id, None, 0)  # a CBV by hand (the selection is not tested)
        bv.role = "cbv"
        recorder.reset(sim)
        while not world.scenario_over:
            recorder.update(sim, world.advance({bv.vehicle_id: (0.0, 0.0)}, av_control=(0.0, 0.0)))
        record = recorder.end_episode(sim)
        assert record.end_reason == "av_blocked" and record.blocked and record.cbv_blocked == by_cbv
        summary = describe([record])
        assert summary.mean["BR"] == (100.0 if by_cbv else 0.0) and summary.mean["Blocked"] == 1.0


def test_the_compiled_box_separation_is_the_array_formulation_bit_for_bit():
    """``box_separation`` (one compiled pass over the 32 vertex-edge pairs) against the same minimum
    written as array operations, on broadcast shapes, identical and random boxes."""
    from rift_env.metrics import interaction as inter
    from rift_env.sim.geometry import box_corners

    def by_arrays(box_a, box_b):
        ca, cb = np.broadcast_arrays(box_corners(box_a), box_corners(box_b))
        lead = ca.shape[:-2]
        q_ab = inter._point_segment(ca[..., :, None, :], cb[..., None, :, :], np.roll(cb, -1, axis=-2)[..., None, :, :])
        q_ba = inter._point_segment(cb[..., :, None, :], ca[..., None, :, :], np.roll(ca, -1, axis=-2)[..., None, :, :])
        seps = np.concatenate([(q_ab - ca[..., :, None, :]).reshape(*lead, 16, 2),
                               (cb[..., :, None, :] - q_ba).reshape(*lead, 16, 2)], axis=-2)
        dist = np.linalg.norm(seps, axis=-1)
        k = np.argmin(dist, axis=-1)
        return (np.take_along_axis(dist, k[..., None], axis=-1)[..., 0],
                np.take_along_axis(seps, k[..., None, None], axis=-2)[..., 0, :])

    rng = np.random.default_rng(0)

    def boxes(shape):
        b = np.empty(shape + (5,))
        b[..., :2], b[..., 2] = rng.normal(0, 8, shape + (2,)), rng.uniform(-4, 4, shape)
        b[..., 3], b[..., 4] = rng.uniform(3, 6, shape), rng.uniform(1.5, 2.5, shape)
        return b

    for shape_a, shape_b in [((), ()), ((), (7,)), ((3, 4), (3, 4)), ((), (0,)), ((2, 1), (1, 3))]:
        for trial in range(100):
            a, b = boxes(shape_a), boxes(shape_b)
            if trial % 10 == 0:
                b = np.broadcast_to(a, np.broadcast_shapes(a.shape, b.shape)).copy()
            for got, expected in zip(inter.box_separation(a, b), by_arrays(a, b), strict=True):
                assert got.shape == expected.shape
                np.testing.assert_array_equal(got, expected)
