"""The rule-based teacher of SFT, RTR and RS: the BVs' driver model in a CBV's place on its route, with
junction yielding (``rift_env.policies.rule_based_plan``), against hand-worked numbers and hand-built scenes."""

import numpy as np
import pytest

from rift_env.cbv.selection import CBVSelection
from rift_env.config import make_config
from rift_env.policies import idm_speed_profile, route_desired_speed, rule_based_plan
from rift_env.sim.world import CBVState, World

AV_ROUTE = [("o0", "ir0", 0), ("ir0", "il2", 0), ("il2", "o2", 0)]  # straight through, x = 2
BV_ROUTE = [("o1", "ir1", 0), ("ir1", "il3", 0), ("il3", "o3", 0)]  # crossing it, y = 2


def test_free_road_at_the_desired_speed_keeps_it():
    speeds, distances = idm_speed_profile(10.0, 10.0, 5, 0.1)
    # IDM at v = v0 without a leader: a = 3 (1 - 1) = 0
    np.testing.assert_allclose(speeds, 10.0)
    np.testing.assert_allclose(distances, [1.0, 2.0, 3.0, 4.0, 5.0])


def test_first_step_from_standstill_by_hand():
    speeds, distances = idm_speed_profile(0.0, 10.0, 1, 0.1)
    # a = a_max (1 - 0) = 3 m/s2: v = 0.3 m/s, travelled 0.5 (0 + 0.3) 0.1 = 0.015 m
    assert speeds[0] == pytest.approx(0.3) and distances[0] == pytest.approx(0.015)


def test_a_stop_point_is_never_passed_and_a_standing_leader_never_reached():
    speeds, distances = idm_speed_profile(10.0, 10.0, 80, 0.1, stop_distance=20.0)
    assert 18.0 < distances[-1] < 20.0 and speeds[-1] == 0.0  # stopped just before it (about STOP_MARGIN)
    assert np.all(np.diff(distances) >= -1e-12)  # never reverses
    speeds, distances = idm_speed_profile(10.0, 10.0, 80, 0.1, leader_gap=30.0, leader_speed=0.0)
    assert distances[-1] < 30.0 - 5.0 and speeds[-1] == 0.0  # stops more than a car length behind


def _scene(scenario, av_lane_s, compiled=False):
    """The AV on its straight route (at ``av_lane_s``: lane, s) and a CBV 12 m before the crossing
    movement, at 8 m/s, on the crossing route."""
    world = World(make_config(num_vehicles=0, traffic_backend="compiled" if compiled else "python"), scenario)
    world.reset(0, populate=False)
    lane, s = av_lane_s
    world.place(AV_ROUTE[AV_ROUTE.index(lane):], s, 8.0, role="av")
    approach = BV_ROUTE[0]
    bv = world.place(BV_ROUTE, world.graph.lengths[approach] - 12.0, 8.0)
    selection = CBVSelection(bv.vehicle_id, bv.position, approach, float(bv.s), 0.0, 0.0, 0.0, 0.0, tuple(BV_ROUTE))
    world.cbvs[bv.vehicle_id] = CBVState(bv.vehicle_id, selection, 0, goal_road=BV_ROUTE[-1][:2])
    world.ever_cbv.add(bv.vehicle_id)
    bv.role, bv.enable_lane_change = "cbv", False
    world.invalidate_core()
    world.advance({bv.vehicle_id: (0.0, 0.0)})  # the junction sees the AV (a rule-based vehicle) inside
    return world, bv


@pytest.mark.parametrize("compiled", [False, True])
def test_the_teacher_yields_where_a_conflicting_movement_is_held(scenario, compiled):
    world, cbv = _scene(scenario, (AV_ROUTE[1], 3.0), compiled)  # the AV is in the crossing movement
    assert world.junction.holders.get(0) == AV_ROUTE[1]
    plan = rule_based_plan(world, cbv.vehicle_id, 40, target_speed=10.0)
    assert plan.stop_distance is not None and plan.stop_distance < 12.0
    assert plan.distances[-1] < plan.stop_distance and plan.speeds[-1] == 0.0  # it waits before the entry
    free_world, free_cbv = _scene(scenario, (AV_ROUTE[0], 20.0), compiled)  # the AV far back on its approach
    free = rule_based_plan(free_world, free_cbv.vehicle_id, 40, target_speed=10.0)
    assert free.stop_distance is None and free.mean_speed > 2 * plan.mean_speed
    assert cbv.vehicle_id in world.cbvs and world.junction.holders.get(cbv.vehicle_id) is None  # nothing changed


def test_the_teacher_aims_at_the_target_within_the_lane_limits_ahead(scenario):
    world, cbv = _scene(scenario, (AV_ROUTE[0], 20.0))
    limit = world.graph.lanes[cbv.lane_index].speed_limit
    assert route_desired_speed(cbv, 10.0) == pytest.approx(min(10.0, limit))
    assert route_desired_speed(cbv, 100.0) <= limit + 1e-9  # never above the lane's limit
    assert route_desired_speed(cbv) == pytest.approx(cbv.desired_speed())  # None: the driver's own
