"""rift_env.av_context on a hand-built scene: the AV and vehicles ahead of it on its straight route."""

import subprocess
import sys

import numpy as np
import pytest

from rift_env.av_context import (
    FEATURE_SIZE,
    NEIGHBOURS,
    RADIUS,
    SLOT_WIDTH,
    SPEED_SCALE,
    av_features,
    av_gap,
    cbv_distance,
    touches_av,
)
from rift_env.config import make_config
from rift_env.sim.world import World

AV_ROUTE = [("o0", "ir0", 0), ("ir0", "il2", 0), ("il2", "o2", 0)]  # straight through the intersection


@pytest.fixture
def scene(scenario):
    """The AV at 8 m/s, a vehicle 10 m ahead (centres) at 5 m/s, and one overlapping the AV."""
    world = World(make_config(num_vehicles=0), scenario)
    world.reset(0, populate=False)
    av = world.place(AV_ROUTE, 20.0, 8.0, role="av")
    ahead = world.place(AV_ROUTE, 30.0, 5.0)
    touching = world.place(AV_ROUTE, 23.0, 8.0)
    return world, av, ahead, touching


def test_distances_gaps_and_contact_by_hand(scene):
    world, av, ahead, touching = scene
    assert cbv_distance(world, ahead.vehicle_id) == pytest.approx(10.0)
    assert touches_av(world, touching.vehicle_id) and not touches_av(world, ahead.vehicle_id)
    assert av_gap(world) == 0.0  # the overlapping vehicle
    world.road.vehicles.remove(touching)
    del world.vehicles[touching.vehicle_id]
    assert av_gap(world) == pytest.approx(10.0 - av.LENGTH)  # bumper to bumper on one lane
    assert cbv_distance(world, touching.vehicle_id) == float("inf")  # gone
    assert not touches_av(world, touching.vehicle_id)


def test_features_put_the_cbv_first_in_the_avs_frame(scene):
    world, av, ahead, touching = scene
    f = av_features(world, ahead.vehicle_id)
    assert f.shape == (FEATURE_SIZE,) and f.dtype == np.float32
    assert f[0] == pytest.approx(8.0 / SPEED_SCALE)
    cbv = f[3:3 + SLOT_WIDTH]
    # present, 10 m straight ahead, same heading, 3 m/s slower, gap 10 m - one length
    np.testing.assert_allclose(cbv, [1.0, 10.0 / RADIUS, 0.0, 1.0, 0.0, -3.0 / SPEED_SCALE, 0.0,
                                     (10.0 - av.LENGTH) / RADIUS], atol=1e-5)
    other = f[3 + SLOT_WIDTH:3 + 2 * SLOT_WIDTH]
    np.testing.assert_allclose(other[:3], [1.0, 3.0 / RADIUS, 0.0], atol=1e-5)  # the touching vehicle, next
    assert np.all(f[3 + 2 * SLOT_WIDTH:] == 0.0)  # no more vehicles: empty slots
    assert FEATURE_SIZE == 3 + (1 + NEIGHBOURS) * SLOT_WIDTH
    empty = av_features(world, None)
    assert np.all(empty[3:3 + SLOT_WIDTH] == 0.0) and empty[3 + SLOT_WIDTH] == 1.0  # the others fill from slot 2


def test_av_context_imports_no_torch():
    code = "import sys, rift_env.av_context\nassert 'torch' not in sys.modules, 'torch imported'\n"
    subprocess.run([sys.executable, "-c", code], check=True)
