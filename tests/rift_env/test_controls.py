"""The one action-to-controls conversion of the CBVs and the AV (rift_env.envs.controls)."""

import numpy as np
import pytest

import rift_env
from rift_env.envs.controls import ControlLimits, action_to_controls
from rift_env.sim.tracking import TrackingGains, TrackingState, track

LIMITS = ControlLimits(max_acceleration=5.0, max_steering=0.5, trajectory_length=80, num_candidates=3, dt=0.1)
POSE = (10.0, -4.0, np.pi / 2, 8.0)  # heading north at 8 m/s


def _no_candidates():
    raise AssertionError("the candidates are read only for a candidates action")


def test_a_continuous_action_is_scaled_by_the_limits_and_keeps_the_memory():
    c = action_to_controls(np.array([0.5, -1.0]), "continuous", POSE, TrackingState.zeros(1), LIMITS, TrackingGains(),
                           _no_candidates, agent="cbv_1")
    assert (c.acceleration, c.steering) == (2.5, -0.5)  # 0.5 x 5 m/s2, -1 x 0.5 rad
    assert c.trajectory is None and c.tracking is None


def test_a_trajectory_action_is_tracked_in_the_world_frame():
    t = np.arange(1, 81) * 0.1
    local = np.stack([8.0 * t, np.zeros_like(t)], axis=1)  # straight ahead at the current speed
    c = action_to_controls(local, "trajectory", POSE, TrackingState.zeros(1), LIMITS, TrackingGains(), _no_candidates,
                           agent="cbv_1")
    # heading north: the vehicle frame's x axis is the world's y axis
    np.testing.assert_allclose(c.trajectory[:, 0], 10.0, atol=1e-12)
    np.testing.assert_allclose(c.trajectory[:, 1], -4.0 + 8.0 * t, atol=1e-12)
    acc, steer, memory = track(np.array([10.0]), np.array([-4.0]), np.array([np.pi / 2]), np.array([8.0]),
                               c.trajectory[None], TrackingState.zeros(1), 0.1, TrackingGains())
    assert (c.acceleration, c.steering) == (float(acc[0]), float(steer[0]))
    np.testing.assert_array_equal(c.tracking.integral, memory.integral)
    assert abs(c.steering) < 1e-9  # on the line, aligned with it


def test_a_candidate_index_picks_that_candidate():
    t = np.arange(1, 81) * 0.1
    candidates = np.stack([np.stack([v * t, np.zeros_like(t)], axis=1) for v in (0.0, 8.0, 16.0)])
    picked = action_to_controls(2, "candidates", POSE, TrackingState.zeros(1), LIMITS, TrackingGains(),
                                lambda: candidates, agent="cbv_1")
    direct = action_to_controls(candidates[2], "trajectory", POSE, TrackingState.zeros(1), LIMITS, TrackingGains(),
                                _no_candidates, agent="cbv_1")
    assert (picked.acceleration, picked.steering) == (direct.acceleration, direct.steering)
    with pytest.raises(ValueError, match="cbv_1"):
        action_to_controls(3, "candidates", POSE, TrackingState.zeros(1), LIMITS, TrackingGains(), lambda: candidates,
                           agent="cbv_1")


def test_bad_actions_are_refused_by_name():
    with pytest.raises(ValueError, match="action_type must be"):
        action_to_controls(np.zeros(2), "steer", POSE, TrackingState.zeros(1), LIMITS, TrackingGains(), _no_candidates,
                           agent="the AV")
    with pytest.raises(ValueError, match="the AV"):
        action_to_controls(np.array([2.0, 0.0]), "continuous", POSE, TrackingState.zeros(1), LIMITS, TrackingGains(),
                           _no_candidates, agent="the AV")


def test_the_simulation_converts_cbv_and_av_actions_alike():
    env = rift_env.parallel_env()
    env.reset(seed=0)
    sim, agent = env.sim, env.agents[0]
    vid = env.vehicle_of(agent)
    action = np.array([0.3, 0.1])
    cbv = sim.plan_control(vid, action, "continuous", agent)
    av = sim.plan_av_action(action, "continuous")
    assert (cbv.acceleration, cbv.steering) == av.control == (0.3 * sim.config.action.max_acceleration,
                                                              0.1 * sim.config.action.max_steering)
