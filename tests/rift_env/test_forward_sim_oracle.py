"""``forward_simulate`` (SPEC section 7) against the pure-Python oracle of ``tests/forward_sim_oracle.py``.

Every field of the :class:`~rift_env.sim.forward.RolloutResult` is checked (``compare``: the float fields
to 1e-9, the yaw acceleration to 1e-6, collision, off-road, first collision and reference line exactly;
the speed to 1e-9 as well), on

* the scene of ``benchmarks/bench_forward_sim.py`` (30 neighbours, obstacles on the reference lines and
  swerving candidates), whose candidates collide, go off-road, or do neither;
* real scenes of every scenario (town's, slower to build, is marked slow): the first CBV of ``parallel_env(scenario=..., action_type="candidates")``
  after a few closed-loop steps, with the lattice candidates of its observation.
"""

from __future__ import annotations

import dataclasses
import functools
import os

import numpy as np
import pytest
from example_loader import load_example
from forward_sim_oracle import TOLERANCE, compare, reference_rollout

import rift_env
from rift_env.envs.actions import trajectory_to_world
from rift_env.sim.forward import ForwardConfig, forward_simulate

HORIZON = 40
WARM_STEPS = 3  # closed-loop steps before the snapshot (PID memory, a yaw rate and a speed) ...
MAX_STEPS = 100  # ... continued, where no CBV is selected yet, until one is, for at most this many steps


@functools.cache
def bench():
    """``benchmarks/bench_forward_sim.py``, imported once; the environment variables it sets on import (it
    pins numba and BLAS to one thread) are restored, so that the other tests run as before."""
    before = os.environ.copy()
    try:
        return load_example("bench_forward_sim", folder="benchmarks")
    finally:
        for key in set(os.environ) - set(before):
            del os.environ[key]
        os.environ.update(before)


def assert_agrees(fast, slow: dict) -> None:
    ok, report = compare(fast, slow)
    assert ok, "forward_simulate disagrees with the Python oracle:\n" + "\n".join(report)
    assert fast.speed.shape == slow["speed"].shape
    np.testing.assert_allclose(fast.speed, slow["speed"], rtol=0, atol=TOLERANCE)


@pytest.mark.parametrize("seed", [0, 1])
def test_the_benchmark_scene(seed):
    module = bench()
    scene = module.build_scene(seed)
    args = module.forward_args(scene)
    slow = reference_rollout(*args)
    collide, offroad = slow["collision"].any(axis=1), slow["offroad"].any(axis=1)
    # The scene is meant to exercise all three cases; without them the check below proves less.
    assert collide.any(), "no candidate collides"
    assert offroad.any(), "no candidate goes off-road"
    assert (~collide & ~offroad).any(), "every candidate collides or goes off-road"
    assert len(slow["neighbour_states"]) == module.NEIGHBOURS
    assert_agrees(forward_simulate(*args), slow)


def follow(obs: dict) -> int:
    """The ``ReferenceLineFollower`` action as a ``"candidates"`` action: the valid candidate nearest to
    its trajectory (mean distance of the points)."""
    plan = rift_env.ReferenceLineFollower()(obs)
    distance = np.linalg.norm(obs["candidates"] - plan[None], axis=2).mean(axis=1)
    distance[obs["candidates_mask"] <= 0] = np.inf
    return int(np.argmin(distance))


@pytest.mark.parametrize("scenario", ["intersection", "roundabout", "highway", "merge",
                                      pytest.param("town", marks=pytest.mark.slow)])  # town: about 6 s
def test_real_scenes(scenario):
    env = rift_env.parallel_env(scenario=scenario, action_type="candidates")
    obs, _ = env.reset(seed=0)
    steps = 0
    while steps < WARM_STEPS or not env.agents:
        assert steps < MAX_STEPS, f"{scenario}: no CBV after {MAX_STEPS} steps"
        obs, *_ = env.step({agent: follow(obs[agent]) for agent in env.agents})
        steps += 1
    agent = sorted(env.agents)[0]
    vid = int(agent[len("cbv_"):])
    sim = env.sim
    vehicle = sim.world.vehicle(vid)
    lines = sim.reference_lines(vid)
    local = obs[agent]["candidates"][obs[agent]["candidates_mask"] > 0]
    trajectories = trajectory_to_world(local.astype(np.float64), vehicle.position, vehicle.heading)
    config = ForwardConfig(horizon=HORIZON, neighbour_radius=sim.config.observation.neighbour_radius)
    args = (sim.snapshot(vid), trajectories, lines.points, lines.point_mask, lines.mask, sim.drivable,
            sim.reward_model, config, sim.gains)
    fast = forward_simulate(*args)
    # The inputs are the env's own: RiftParallelEnv.forward_simulate gives the very same result.
    by_env = env.forward_simulate(agent, local, horizon=HORIZON)
    for field in dataclasses.fields(fast):
        np.testing.assert_array_equal(getattr(fast, field.name), getattr(by_env, field.name), err_msg=field.name)
    slow = reference_rollout(*args)
    assert len(slow["neighbour_states"]) > 0, f"{scenario}: no neighbour within the radius, no collision test"
    assert_agrees(fast, slow)
    env.close()
