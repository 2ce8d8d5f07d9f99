"""Forward simulation (SPEC section 7): shapes, first-step equality, collisions, off-road, returns."""

import copy

import numpy as np
import pytest

import rift_env
from rift_env.road.drivable import DrivableArea
from rift_env.sim.forward import discounted_returns


def lattice_env(seed=3, **kw):
    env = rift_env.parallel_env(action_type="candidates", **kw)
    obs, _ = env.reset(seed=seed)
    return env, obs


def test_result_shapes_and_rewards_match_the_reward_model():
    env, obs = lattice_env()
    agent = env.agents[0]
    cands = obs[agent]["candidates"]
    res = env.forward_simulate(agent, cands, horizon=40)
    g = len(cands)
    assert res.states.shape == (g, 41, 4) and res.returns.shape == (g,)
    for name in ("collision", "offroad", "longitudinal_acceleration", "lateral_acceleration", "yaw_acceleration",
                 "speed", "lateral_offset", "heading_error", "rewards"):
        assert getattr(res, name).shape == (g, 40), name
    assert res.neighbour_states.shape[1:] == (41, 4)
    features = rift_env.StepFeatures(res.collision, res.offroad, res.speed,
                                     np.hypot(res.longitudinal_acceleration, res.lateral_acceleration),
                                     res.yaw_acceleration, res.heading_error, res.lateral_offset)
    np.testing.assert_allclose(res.rewards, env.sim.reward_model(features))
    long = env.forward_simulate(agent, cands, horizon=80)
    assert long.states.shape == (g, 81, 4)
    np.testing.assert_allclose(long.states[:, :41], res.states)  # same dynamics, longer horizon
    with pytest.raises(ValueError, match="horizon"):
        env.forward_simulate(agent, cands, horizon=81)


@pytest.mark.parametrize("k", [0, 5, 11, 17, 23])
def test_first_rolled_out_state_equals_the_closed_loop_step(k):
    env, obs = lattice_env(seed=4)
    agent = env.agents[0]
    vid = int(agent.split("_")[1])
    res = env.forward_simulate(agent, obs[agent]["candidates"])
    actions = {a: 0 for a in env.agents}
    actions[agent] = k
    env.step(actions)
    v = env.sim.world.vehicle(vid)
    np.testing.assert_allclose([v.position[0], v.position[1]], res.states[k, 1, :2], atol=1e-6, rtol=0)
    np.testing.assert_allclose([v.heading, v.speed], res.states[k, 1, 2:], atol=1e-9, rtol=0)


def test_the_live_simulation_is_not_changed():
    env, obs = lattice_env(seed=5)
    agent = env.agents[0]
    world = env.sim.world

    def state():
        return ([(vid, v.position.copy(), v.heading, v.speed, dict(v.action), list(v.route))
                 for vid, v in sorted(world.vehicles.items())],
                {vid: (s.tracking.integral.copy(), s.tracking.previous_error.copy()) for vid, s in world.cbvs.items()},
                world.step_count, copy.deepcopy(world.rng.bit_generator.state),
                {k: list(v) for k, v in world.history.items()})

    before = state()
    env.forward_simulate(agent, obs[agent]["candidates"], horizon=80)
    after = state()
    for (a, b) in zip(before[0], after[0], strict=True):
        assert a[0] == b[0] and np.array_equal(a[1], b[1]) and a[2:] == b[2:]
    for vid in before[1]:
        assert all(np.array_equal(x, y, equal_nan=True) for x, y in zip(before[1][vid], after[1][vid], strict=True))
    assert before[2:] == after[2:]


def test_collisions_end_the_return_and_are_detected():
    env, obs = lattice_env(seed=3, num_vehicles=40)
    agent = env.agents[0]
    res = env.forward_simulate(agent, obs[agent]["candidates"])
    hit = res.first_collision >= 0
    assert np.array_equal(hit, res.collision.any(axis=1))
    for g in np.flatnonzero(hit):
        t = res.first_collision[g]
        assert res.collision[g, t] and not res.collision[g, :t].any()
        expected = sum(0.98 ** i * res.rewards[g, i] for i in range(t + 1))
        assert res.returns[g] == pytest.approx(expected)


def test_discounted_returns_on_hand_made_sequences():
    rewards = np.array([[1.0, 1.0, 1.0, 1.0], [1.0, -2.0, 5.0, 7.0], [0.0, 0.0, 0.0, 3.0]])
    collision = np.array([[False] * 4, [False, True, False, True], [False, False, False, True]])
    out = discounted_returns(rewards, collision, 0.5)
    np.testing.assert_allclose(out, [1 + 0.5 + 0.25 + 0.125, 1 - 2 * 0.5, 3 * 0.125])


# the oriented-box overlap test: tests/rift_env/test_geometry.py


@pytest.fixture(scope="module")
def drivable(scenario):
    return DrivableArea.build(scenario.graph)


def test_lane_centres_are_on_road_and_beyond_the_edge_is_off_road(scenario, drivable):
    graph = scenario.graph
    for idx in graph.lane_indices:
        lane = graph.lanes[idx]
        s = np.linspace(0.0, lane.length, 50)
        centre = np.array([lane.position(x, 0.0) for x in s])
        assert drivable.is_drivable(centre).all(), idx
    outer = [(f"o{k}", f"ir{k}", 1) for k in range(4)] + [(f"il{k}", f"o{k}", 1) for k in range(4)]
    for idx in outer:  # the outer lanes' outer edge is the road's edge
        lane = graph.lanes[idx]
        s = np.linspace(5.0, lane.length - 5.0, 50)
        beyond = np.array([lane.position(x, lane.width / 2 + 1.0) for x in s])
        assert not drivable.is_drivable(beyond).any(), idx
    assert drivable.cell <= 0.25


def test_drivable_area_agrees_with_highway_env_on_lane(scenario, drivable):
    graph = scenario.graph
    rng = np.random.default_rng(1)
    lanes = graph.lane_indices
    pts = []
    for _ in range(10_000):
        lane = graph.lanes[lanes[rng.integers(len(lanes))]]
        pts.append(lane.position(rng.uniform(0.0, lane.length), rng.uniform(-6.0, 6.0)))
    pts = np.array(pts)
    reference = np.array([any(graph.lanes[i].on_lane(p) for i in lanes) for p in pts])
    agreement = float((drivable.is_drivable(pts) == reference).mean())
    print(f"agreement with highway-env on_lane: {agreement:.4f}")
    assert agreement >= 0.995
    np.testing.assert_array_equal(drivable.is_drivable(pts), drivable.exact(pts))


def test_a_prepared_rollout_run_later_gives_the_result_of_the_moment_it_was_prepared():
    """PendingRollout copies the scene: run after the env stepped on (or reset), it equals the forward
    simulation computed at the time, array for array."""
    env, obs = lattice_env(seed=6)
    agent = env.agents[0]
    cands = obs[agent]["candidates"]
    now = env.forward_simulate(agent, cands, horizon=40)
    pending = env.prepare_rollout(agent, cands, horizon=40)
    for _ in range(5):
        if not env.agents:
            break
        env.step({a: 0 for a in env.agents})
    env.reset(seed=7)
    later = pending.run()
    for name in ("states", "neighbour_states", "collision", "offroad", "rewards", "returns", "first_collision",
                 "reference_line"):
        np.testing.assert_array_equal(getattr(later, name), getattr(now, name), err_msg=name)
    with pytest.raises(ValueError, match="not driving a CBV"):
        env.prepare_rollout("cbv_no_such", cands)
