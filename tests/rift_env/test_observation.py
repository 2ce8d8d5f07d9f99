"""Observations (SPEC section 5)."""

import numpy as np
import pytest

import rift_env
from rift_env.features.observation import CATEGORY


@pytest.fixture(scope="module")
def env_and_obs():
    env = rift_env.parallel_env()
    obs, _ = env.reset(seed=11)
    return env, obs[env.agents[0]]


def test_observation_is_in_its_space_and_finite(env_and_obs):
    env, obs = env_and_obs
    space = env.observation_space(env.agents[0])
    assert space.contains(obs)
    assert all(np.all(np.isfinite(v)) for v in obs.values())


def test_ego_row_is_the_cbv_in_its_own_frame(env_and_obs):
    env, obs = env_and_obs
    vid = int(env.agents[0].split("_")[1])
    v = env.sim.world.vehicle(vid)
    now = obs["agent_history"][0, -1]
    np.testing.assert_allclose(now[:4], [0, 0, 1, 0], atol=1e-5)
    np.testing.assert_allclose(now[4:6], [v.speed, 0.0], atol=1e-4)
    np.testing.assert_allclose(now[6:], [v.LENGTH, v.WIDTH])
    assert obs["agent_category"][0] == CATEGORY["cbv"] and obs["agent_mask"][0] == 1
    np.testing.assert_allclose(obs["current_state"][0], v.speed, rtol=1e-6)


def test_neighbours_are_sorted_within_the_radius_and_transformed(env_and_obs):
    env, obs = env_and_obs
    world = env.sim.world
    vid = int(env.agents[0].split("_")[1])
    ego = world.vehicle(vid)
    rows = np.flatnonzero(obs["agent_mask"])
    xy = obs["agent_history"][rows, -1, :2]
    dist = np.linalg.norm(xy, axis=1)
    assert np.all(np.diff(dist) >= -1e-4) and np.all(dist <= world.config.observation.neighbour_radius + 1e-3)
    expected = sum(1 for v in world.road.vehicles if v is not ego
                   and np.linalg.norm(v.position - ego.position) <= world.config.observation.neighbour_radius)
    assert len(rows) == 1 + min(expected, world.config.observation.max_agents - 1)
    # an independent transform of the nearest neighbour
    others = sorted((v for v in world.road.vehicles if v is not ego), key=lambda v: np.linalg.norm(v.position - ego.position))
    nb = others[0]
    c, s = np.cos(ego.heading), np.sin(ego.heading)
    d = nb.position - ego.position
    np.testing.assert_allclose(xy[1], [c * d[0] + s * d[1], -s * d[0] + c * d[1]], atol=1e-3)
    assert obs["agent_category"][1] == CATEGORY[nb.role]
    assert np.all(obs["agent_history"][rows[-1] + 1:] == 0) and np.all(obs["agent_history_mask"][rows[-1] + 1:] == 0)


def test_history_frames_are_aligned_in_time(env_and_obs):
    env, obs = env_and_obs
    world = env.sim.world
    mask = obs["agent_history_mask"][0]
    assert mask[-1] == 1
    vid = int(env.agents[0].split("_")[1])
    frames = list(world.history[vid])
    assert mask.sum() == min(len(frames), world.config.observation.history_frames)
    # the frame one step back is the previous recorded pose
    prev = frames[-2]
    ego = world.vehicle(vid)
    c, s = np.cos(ego.heading), np.sin(ego.heading)
    d = np.array(prev[1:3]) - ego.position
    np.testing.assert_allclose(obs["agent_history"][0, -2, :2], [c * d[0] + s * d[1], -s * d[0] + c * d[1]], atol=1e-4)


def test_map_segments_route_flags_and_reference_lines(env_and_obs):
    env, obs = env_and_obs
    cfg = env.config
    m = obs["map_mask"] > 0
    assert m.sum() > 10
    pts = obs["map"][m, :, :2]
    assert np.all(np.linalg.norm(pts, axis=-1).min(axis=1) <= cfg.observation.map_radius + 1e-3)
    assert np.any(obs["map"][m, 0, 5] == 1) and np.any(obs["map"][m, 0, 5] == 0)  # on and off the route
    assert np.all(obs["map"][~m] == 0)
    np.testing.assert_allclose(np.hypot(obs["map"][m, :, 2], obs["map"][m, :, 3]), 1.0, atol=1e-5)
    lines = obs["reference_lines"]
    first = lines[0, 0, :2]
    assert np.linalg.norm(first) < 3.0  # the first line starts at the CBV's projection
    assert obs["reference_lines_mask"][0] == 1
    valid = obs["reference_line_points_mask"][0] > 0
    steps = np.linalg.norm(np.diff(lines[0, valid, :2], axis=0), axis=1)
    np.testing.assert_allclose(steps, 1.0, atol=1e-4)  # float32 of 1 m spacing


def test_each_env_gets_its_own_observation_space_built_once():
    """The spaces are built once per setting and copied: equal, with generators of their own (seeding
    one changes no other's samples), bounds read-only; every layout and the slots' flag included."""
    import gymnasium as gym

    from rift_env.features.observation import agent_nested_space, observation_space

    for overrides in ({}, {"observation_layout": "flat"}, {"observation_layout": "box", "agent_ids": "slots"},
                      {"action_type": "candidates"}):
        a, b = rift_env.parallel_env(**overrides), rift_env.parallel_env(**overrides)
        sa, sb = a.observation_space("cbv_1"), b.observation_space("cbv_1")
        assert sa == sb and sa is not sb
        sa.seed(1)
        first = sa.sample()
        sa.seed(1)
        sb.seed(2)
        sb.sample()
        again = sa.sample()
        for key in (first if isinstance(first, dict) else {"": None}):
            left, right = (first[key], again[key]) if key else (first, again)
            np.testing.assert_array_equal(left, right)
        boxes = sa.spaces.values() if isinstance(sa, gym.spaces.Dict) else [sa]
        assert all(not box.low.flags.writeable and not box.high.flags.writeable for box in boxes)
    cfg = rift_env.parallel_env().config
    assert observation_space(cfg) == observation_space(cfg) and agent_nested_space(cfg) is not agent_nested_space(cfg)


def _near_by_arrays(polylines, origin, radius, limit):
    """``MapPolylines.near`` as numpy array operations (the implementation the compiled pass replaced)."""
    gap = np.linalg.norm(polylines._centres - origin, axis=-1) - polylines._radii
    maybe = np.flatnonzero(gap <= radius + 1e-6)
    d_poly = np.linalg.norm(polylines.points[maybe] - origin, axis=-1).min(axis=1)
    near = maybe[d_poly <= radius]
    return near[np.argsort(d_poly[d_poly <= radius], kind="stable")][:limit]


@pytest.mark.parametrize("name", ["intersection", "roundabout", "town"])
def test_map_segments_near_a_point_are_the_array_computation(name):
    env = rift_env.parallel_env(scenario=name)
    env.reset(seed=0)
    polylines = env.unwrapped.sim.polylines
    rng = np.random.default_rng(0)
    centres = polylines.points.reshape(-1, 2)
    for _ in range(300):
        origin = centres[rng.integers(len(centres))] + rng.normal(0.0, 20.0, 2)
        radius, limit = float(rng.choice([5.0, 30.0, 60.0])), int(rng.choice([4, 32, 500]))
        np.testing.assert_array_equal(polylines.near(origin, radius, limit),
                                      _near_by_arrays(polylines, origin, radius, limit))


def test_history_arrays_follow_the_tracks_as_they_grow():
    env = rift_env.parallel_env(traffic_backend="compiled")
    env.reset(seed=1)
    world = env.unwrapped.sim.world
    for _ in range(30):
        for vid, track in world.history.items():
            np.testing.assert_array_equal(world.history_array(vid), np.array(track, dtype=np.float64).reshape(-1, 7))
        if not env.agents:
            break
        env.step({a: env.action_space(a).sample() for a in env.agents})


def test_the_agent_history_is_the_array_formulation_of_the_frames():
    """The observation's ``agent_history`` (one compiled pass over the frames) against the same rows
    written as array operations over ``world.history``, for every CBV of 20 steps of an episode."""
    from rift_env.sim.geometry import to_frame

    env = rift_env.parallel_env(traffic_backend="compiled", max_cbvs=3)
    obs, _ = env.reset(seed=4)
    sim = env.unwrapped.sim
    checked = 0
    for _ in range(20):
        for agent, o in obs.items():
            vid = env.unwrapped.vehicle_of(agent)
            if vid is None or vid not in sim.world.vehicles:
                continue
            ego = sim.world.vehicle(vid)
            a_max, t_max = o["agent_history"].shape[:2]
            others = [v for v in sim.world.road.vehicles if v is not ego]
            d = np.array([np.linalg.norm(v.position - ego.position) for v in others])
            agents = [ego] + [others[i] for i in np.argsort(d, kind="stable")
                              if d[i] <= sim.config.observation.neighbour_radius][: a_max - 1]
            expected = np.zeros((a_max, t_max, 8), np.float32)
            for r, v in enumerate(agents):
                frames = np.array(sim.world.history[v.vehicle_id], dtype=np.float64).reshape(-1, 7)
                cols = t_max - 1 - (sim.world.step_count - frames[:, 0]).astype(int)
                keep = (cols >= 0) & (cols < t_max)
                frames, cols = frames[keep], cols[keep]
                rel = frames[:, 3] - ego.heading
                expected[r, cols, 0:2] = to_frame(frames[:, 1:3], ego.position, ego.heading)
                expected[r, cols, 2], expected[r, cols, 3] = np.cos(rel), np.sin(rel)
                expected[r, cols, 4], expected[r, cols, 5] = frames[:, 4] * np.cos(rel), frames[:, 4] * np.sin(rel)
                expected[r, cols, 6], expected[r, cols, 7] = v.LENGTH, v.WIDTH
            np.testing.assert_array_equal(o["agent_history"], expected)
            checked += 1
        if not env.agents:
            break
        obs, *_ = env.step({a: env.action_space(a).sample() for a in env.agents})
    assert checked >= 10
