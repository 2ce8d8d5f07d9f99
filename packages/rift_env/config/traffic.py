"""The background vehicles: :class:`TrafficConfig`."""

from __future__ import annotations

import functools
from dataclasses import dataclass

from rift_env.sim.vehicles import IDM_DELTA_RANGE
from rift_env.validation import check_choice, check_int, check_interval, check_range, store_field

TRAFFIC_BACKENDS = ("python", "compiled")
"""Values of :attr:`TrafficConfig.traffic_backend`."""


@dataclass(frozen=True)
class TrafficConfig:
    """How many background vehicles (BVs) drive, how their drivers are drawn, where they enter and how
    the traffic is stepped.

    Every BV draws its driver (:class:`~rift_env.sim.vehicles.DriverParams`) from the ``bv_*`` ranges,
    uniformly and in the order of the fields, from the episode's random generator.
    """

    num_vehicles: int = 24
    """Background vehicles (BVs and CBVs) kept on the road; new ones enter at the entrances."""
    bv_speed_factor: tuple[float, float] = (0.8, 1.1)
    """Per-BV desired speed as a factor of the lane speed limit (uniform range)."""
    bv_time_headway: tuple[float, float] = (1.0, 2.0)
    """Per-BV IDM time headway [s] (uniform range)."""
    bv_politeness: tuple[float, float] = (0.0, 0.5)
    """Per-BV MOBIL politeness (uniform range)."""
    bv_acceleration_exponent: tuple[float, float] = IDM_DELTA_RANGE
    """Per-BV IDM acceleration exponent ``delta`` (uniform range; default highway-env's
    ``IDMVehicle.DELTA_RANGE``, the range of its ``randomize_behavior``)."""
    spawn_min_gap: float = 20.0
    """A new BV enters only if the entrance is free over this distance [m]."""
    entrance_speed_factor: float = 0.8
    """A BV entering at an entrance starts at this fraction of its desired speed (speed factor times
    the lane's speed limit)."""
    initial_spawn_attempts: int = 30
    """At reset, the BVs are spread over the scenario's lanes by rejection sampling: each gets at most
    this many draws of a place, and is left out when none is free."""
    initial_spawn_gap_factor: float = 0.6
    """A place drawn at reset is free when it is at least this fraction of ``spawn_min_gap`` from every
    vehicle placed before ..."""
    initial_spawn_av_clearance: float = 15.0
    """... and at least this far from the AV [m]."""
    initial_spawn_end_margin: float = 10.0
    """Places are drawn uniformly along a lane up to this distance before its end [m] (on a lane shorter
    than that, within its first ``MIN_SPAWN_RANGE`` of :mod:`rift_env.sim.world`)."""
    initial_speed_factor: tuple[float, float] = (0.6, 1.0)
    """A BV placed at reset starts at its desired speed times a factor drawn from this range."""
    max_vehicle_ids: int = 400
    """Cap on vehicles spawned in one episode (at least ``num_vehicles + 2``); sizes ``possible_agents``
    of the PettingZoo env."""
    traffic_backend: str = "python"
    """How :class:`rift_env.sim.world.World` steps the traffic: "python" (highway-env vehicle objects) or
    "compiled" (the array core :mod:`rift_env.sim.core`, numba kernels; the vehicle objects are
    refreshed from the arrays after every step). Both give the same episodes (docs/performance.md)."""

    def __post_init__(self) -> None:
        set_ = functools.partial(store_field, self)
        set_("num_vehicles", check_int("num_vehicles", self.num_vehicles, 0, 200))
        set_("bv_speed_factor", check_interval("bv_speed_factor", self.bv_speed_factor, 0.1, 2.0))
        set_("bv_time_headway", check_interval("bv_time_headway", self.bv_time_headway, 0.3, 5.0))
        set_("bv_politeness", check_interval("bv_politeness", self.bv_politeness, 0.0, 1.0))
        set_("bv_acceleration_exponent", check_interval("bv_acceleration_exponent", self.bv_acceleration_exponent,
                                                        1.0, 10.0))
        set_("spawn_min_gap", check_range("spawn_min_gap", self.spawn_min_gap, 6.0, 200.0))
        set_("entrance_speed_factor", check_range("entrance_speed_factor", self.entrance_speed_factor, 0.0, 2.0))
        set_("initial_spawn_attempts", check_int("initial_spawn_attempts", self.initial_spawn_attempts, 1, 10_000))
        set_("initial_spawn_gap_factor", check_range("initial_spawn_gap_factor", self.initial_spawn_gap_factor,
                                                     0.0, 10.0))
        set_("initial_spawn_av_clearance", check_range("initial_spawn_av_clearance",
                                                       self.initial_spawn_av_clearance, 0.0, 1000.0))
        set_("initial_spawn_end_margin", check_range("initial_spawn_end_margin", self.initial_spawn_end_margin,
                                                     0.0, 1000.0))
        set_("initial_speed_factor", check_interval("initial_speed_factor", self.initial_speed_factor, 0.0, 2.0))
        set_("max_vehicle_ids", check_int("max_vehicle_ids", self.max_vehicle_ids, self.num_vehicles + 2, 100_000))
        set_("traffic_backend", check_choice("traffic_backend", self.traffic_backend, TRAFFIC_BACKENDS))
