"""Steps per second of RIFT's traffic against highway-env's traffic on the matching road, per scenario.

For every registered RIFT scenario (``--scenarios``, default all) and number of background vehicles N
(10, 20, 40 by default), at ``dt = 0.1`` s:

* **RIFT traffic**: ``RiftSimulation(make_config(scenario=NAME, num_vehicles=N, cbv_warmup_s=1e5))``,
  i.e. no CBV selection ever runs; after ``sim.reset_traffic(seed)`` the timed call is
  ``sim.world.advance({})`` (rule-based AV and BVs, junction reservations, collisions, vehicles
  leaving and entering, history). When the scenario ends the world is reset with the next seed,
  outside the timer.
* **highway-env traffic**: the road of the matching highway-env environment (``COUNTERPARTS``:
  intersection-v0's ``RegulatedRoad``, roundabout-v0's, merge-v0's and highway-v0's ``Road``) emptied
  of the vehicles ``reset()`` placed (the controlled vehicle included), then filled with highway-env
  ``IDMVehicle`` objects until it holds N vehicles, or as many as fit: at candidate positions
  ``SLOT_SPACING`` apart along the network's lanes (the intersection's approach and exit lanes; every
  lane of the others; highway-v0's four lanes over the length of RIFT's Highway), ``MIN_SPACING``
  (IntersectionEnv's spawn distance) from the vehicles on the same lane (on the intersection: from every
  vehicle driving in the same direction) and overlapping no other vehicle or object. Each vehicle
  gets a route to a random exit its lane reaches, about the initial speed of that environment's own
  vehicles and ``randomize_behavior()``. The timed calls are ``road.act();
  road.step(0.1)``. Outside the timer, vehicles leaving the network (IntersectionEnv's
  ``_clear_vehicles`` rule: on an exit lane, ``4 * Vehicle.LENGTH`` before its end; on highway-v0, past
  the section) or crashed are replaced, at a free entrance first, so that the road keeps N vehicles
  where there is room.
* **RIFT env.step**: the full Gymnasium ``env.step`` of the scenario's ``RIFT-<Name>-v0`` with the
  default CBV selection (observation, action conversion and tracking, reward, info); actions come from
  ``rift_env.ReferenceLineFollower`` and are computed outside the timer, as are the resets between
  episodes.

The Town has no highway-env counterpart: its rows give RIFT's figures only. ``highway-env:ENV_ID``
scenarios of the four environments above can be named too (RIFT on highway-env's own road, against
highway-env on the same road).

Every figure is the median over ``--repeats`` runs (each with its own seed) of ``--steps`` timed
steps after ``--warmup`` untimed ones; the runs of the benchmarks are interleaved. ``--selection-analysis``
adds RIFT traffic with ``delta=1e-6`` instead (the CBV-selection analysis runs, selecting nothing), the
method of this benchmark's earlier intersection-only figures. The vehicle
counts are means over the timed steps, taken before each step (RIFT: ``len(world.vehicles) - 1``, i.e.
without the AV). The ratio RIFT / highway-env compares runs of the same invocation.

Usage::

    python benchmarks/bench_env.py                                   # 600 timed steps per run
    python benchmarks/bench_env.py --quick                           # a fast, noisier run
    python benchmarks/bench_env.py --scenarios intersection merge    # some scenarios only
"""

from __future__ import annotations

import cProfile
import io
import os
import platform
import pstats
import statistics
import sys
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import tyro

from rift_env.scenario import SCENARIOS

DT = 0.1  # [s] the step of every simulation measured here
MIN_SPACING = 15.0  # [m] highway-env's IntersectionEnv spawns a vehicle only this far from all others
OVERLAP_MARGIN = 0.5  # [m] a new vehicle's box, grown by this on every side, overlaps no other vehicle's
SLOT_SPACING = 15.0  # [m] spacing of the candidate positions along highway-env's lanes
REQUIRED_RATIO_AT = (20, 40)  # the project requires ours / highway-env >= 1.0 at these counts
COUNTERPARTS = {"intersection": "intersection-v0", "roundabout": "roundabout-v0", "merge": "merge-v0",
                "highway": "highway-v0", "town": None}
"""The highway-env environment whose road matches each RIFT scenario (None: none does)."""
HIGHWAY_ENV_PREFIX = "highway-env:"


@dataclass(frozen=True)
class Args:
    """Steps per second of RIFT's traffic against highway-env's traffic on the matching road, per scenario."""

    scenarios: tuple[str, ...] = tuple(SCENARIOS)
    """RIFT scenarios to measure (default: every registered one); also highway-env:ENV_ID for ENV_ID in
    intersection-v0, roundabout-v0, merge-v0, highway-v0 (RIFT on highway-env's own road)"""
    steps: int | None = None
    """timed steps per run (None: 600, 100 with --quick)"""
    warmup: int | None = None
    """untimed steps before each run (None: 50, 20 with --quick)"""
    repeats: int = 3
    """runs per measurement; the median is reported"""
    counts: tuple[int, ...] = (10, 20, 40)
    """background vehicle counts"""
    seed: int = 0
    """seed of the first run (run r uses seed + 1000 r)"""
    quick: bool = False
    """a fast run: 100 timed and 20 warm-up steps"""
    selection_analysis: bool = False
    """also measure RIFT traffic with delta=1e-6 instead of cbv_warmup_s=1e5: the periodic CBV-selection
    analysis runs and selects nothing (the method of the earlier intersection-only figures)"""
    profile: bool = False
    """also print a cProfile (top 15) of RIFT's world stepping at the largest count, per scenario"""


def parse_args(argv: list[str] | None = None) -> Args:
    """Command-line arguments from the fields of :class:`Args` (their docstrings are the help)."""
    return tyro.cli(Args, args=argv)


@dataclass(frozen=True)
class BenchArgs:
    """What to measure and for how long (:class:`Args` with the defaults that depend on ``--quick``
    resolved, see :func:`settings`)."""

    scenarios: tuple[str, ...] = tuple(COUNTERPARTS)
    counts: tuple[int, ...] = (10, 20, 40)
    steps: int = 600
    warmup: int = 50
    repeats: int = 3
    seed: int = 0
    profile: bool = False
    selection_analysis: bool = False
    """Also measure RIFT traffic with ``delta=1e-6`` instead of ``cbv_warmup_s=1e5``: the periodic
    CBV-selection analysis runs (and selects nothing), as in this benchmark's intersection-only figures."""


@dataclass(frozen=True)
class Measurement:
    """Median steps per second over the repeats, vehicle counts over the timed steps, run counters."""

    steps_per_s: float
    vehicles: float
    """Mean vehicle count over all timed steps of all runs."""
    min_vehicles: int
    runs: tuple[float, ...]
    """Steps per second of each run."""
    counters: dict[str, int]
    """Counters of the runs (resets, crashes, ...), summed over the runs or their minimum."""


def timed_loop(step: Callable[[], None], prepare: Callable[[], int], steps: int, warmup: int,
               ) -> tuple[float, list[int]]:
    """Steps per second of ``step`` and the vehicle counts of the timed steps.

    ``prepare`` runs untimed before every call of ``step`` (resets, refills) and returns the number of
    vehicles the next step simulates.
    """
    for _ in range(warmup):
        prepare()
        step()
    elapsed, counts = 0.0, []
    for _ in range(steps):
        counts.append(prepare())
        start = time.perf_counter()
        step()
        elapsed += time.perf_counter() - start
    return steps / elapsed, counts


def counterpart(scenario: str) -> str | None:
    """The highway-env environment id measured against ``scenario``, or None."""
    if scenario.startswith(HIGHWAY_ENV_PREFIX):
        return scenario[len(HIGHWAY_ENV_PREFIX):]
    return COUNTERPARTS.get(scenario)


# --- RIFT ------------------------------------------------------------------------------------------
class RiftTraffic:
    """RIFT's world stepping with rule-based traffic only: CBV selection never runs, or with
    ``selection_analysis`` runs and never selects (``delta=1e-6``, which only the environments refuse)."""

    def __init__(self, scenario: str, num_vehicles: int, seed: int, selection_analysis: bool = False) -> None:
        from rift_env.config import make_config
        from rift_env.envs.core import RiftSimulation

        no_cbv = {"delta": 1e-6} if selection_analysis else {"cbv_warmup_s": 1e5}
        self.sim = RiftSimulation(make_config(scenario=scenario, num_vehicles=num_vehicles, **no_cbv))
        self.world = self.sim.world
        self.seed = seed
        self.sim.reset_traffic(self.seed)
        self.resets = 0
        self.max_cbvs = 0

    def prepare(self) -> int:
        if self.world.scenario_over:
            self.seed += 1
            self.resets += 1
            self.sim.reset_traffic(self.seed)
        self.max_cbvs = max(self.max_cbvs, len(self.world.cbvs))
        return len(self.world.vehicles) - 1  # without the AV

    def step(self) -> None:
        self.world.advance({})

    def counters(self) -> dict[str, int]:
        return {"scenario resets": self.resets, "CBVs (max)": self.max_cbvs}

    def close(self) -> None:
        pass


class RiftGymSteps:
    """The full Gymnasium ``env.step`` of the scenario with the default CBV selection."""

    def __init__(self, scenario: str, num_vehicles: int, seed: int) -> None:
        import gymnasium

        import rift_env
        from rift_env.scenario import SCENARIOS

        if scenario in SCENARIOS and SCENARIOS[scenario].env_id is not None:
            self.env = gymnasium.make(SCENARIOS[scenario].env_id, num_vehicles=num_vehicles)
        else:  # a highway-env road: any RIFT id with the scenario overridden
            self.env = gymnasium.make("RIFT-Intersection-v0", scenario=scenario, num_vehicles=num_vehicles)
        self.world = self.env.unwrapped.sim.world
        self.policy = rift_env.ReferenceLineFollower()
        self.seed = seed
        self.obs, _ = self.env.reset(seed=self.seed)
        self.action = None
        self.done = False
        self.episodes = 1

    def prepare(self) -> int:
        if self.done:
            self.seed += 1
            self.episodes += 1
            self.obs, _ = self.env.reset(seed=self.seed)
            self.done = False
        self.action = self.policy(self.obs)
        return len(self.world.vehicles) - 1  # BVs and CBVs, without the AV

    def step(self) -> None:
        self.obs, _, terminated, truncated, _ = self.env.step(self.action)
        self.done = terminated or truncated

    def counters(self) -> dict[str, int]:
        return {"episodes": self.episodes}

    def close(self) -> None:
        self.env.close()


# --- highway-env -----------------------------------------------------------------------------------
class HighwayEnvTraffic:
    """The road of a highway-env environment holding N ``IDMVehicle`` objects.

    Subclasses name the environment, its entrance and exit lanes, the lanes new vehicles may start on,
    their destinations and initial speed.
    """

    ENV_ID = ""
    ENV_CONFIG: dict = {}

    def __init__(self, num_vehicles: int, seed: int) -> None:
        import gymnasium
        import highway_env  # noqa: F401  (registers the highway-env environments)

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # "...-v0 is out of date": v0 is the one asked for
            self.env = gymnasium.make(self.ENV_ID, config=dict(self.ENV_CONFIG)) if self.ENV_CONFIG \
                else gymnasium.make(self.ENV_ID)
            self.env.reset(seed=seed)
        self.road = self.env.unwrapped.road
        self.network = self.road.network
        self.seed = seed
        self.rng = np.random.default_rng(seed)
        self.target = num_vehicles
        # The controlled vehicle goes, and so do reset()'s IDM vehicles: the road is filled from empty,
        # so that how many vehicles fit does not depend on where reset() happened to put them. Objects
        # (merge-v0's obstacle at the end of its acceleration lane) stay.
        self.road.vehicles.clear()
        self.entrances = self.entrance_lanes()
        self.exits = self.exit_lanes()
        self.slots = []  # (lane index, longitudinal position) candidates for new vehicles
        for lane_index in self.slot_lanes():
            lane = self.network.get_lane(lane_index)
            end = self.leaving_at(lane_index) if lane_index in self.exits else lane.length
            self.slots += [(lane_index, float(s)) for s in np.arange(2.0, end - 1.0, SLOT_SPACING)]
        self.initial = self._fill(entrances_first=False)
        self.strict_capacity = self._strict_capacity()
        self.left = self.crashed = 0

    # --- what each environment defines ---
    def entrance_lanes(self) -> list[tuple]:
        raise NotImplementedError

    def exit_lanes(self) -> list[tuple]:
        raise NotImplementedError

    def slot_lanes(self) -> list[tuple]:
        """Lanes with candidate positions for new vehicles (default: every lane of the network)."""
        return sorted(self.network.lanes_dict())

    def initial_speed(self) -> float:
        raise NotImplementedError

    def destinations(self, lane_index) -> list[str]:
        """Nodes a vehicle starting on ``lane_index`` may plan its route to (none: it follows its lane)."""
        raise NotImplementedError

    def leaving_at(self, lane_index) -> float:
        """Where IntersectionEnv._clear_vehicles removes a vehicle from an exit lane."""
        from highway_env.vehicle.kinematics import Vehicle

        return self.network.get_lane(lane_index).length - 4 * Vehicle.LENGTH

    SPACING_PER_LANE = True
    """``MIN_SPACING`` applies to vehicles on the new vehicle's lane (True) or to every vehicle driving in
    about the same direction, side by side included (False: IntersectionEnv's rule, less the opposite
    direction)."""

    # --- filling and refilling ---
    def _same_stream(self, lane, vehicle) -> bool:
        """Whether ``vehicle`` (driving in about the direction of ``lane``) counts for ``MIN_SPACING``."""
        if not self.SPACING_PER_LANE:
            return True
        s, lateral = lane.local_coordinates(vehicle.position)
        return abs(lateral) < lane.width_at(s) / 2

    def _reaches(self, lane_index, node: str) -> bool:
        return lane_index[1] == node or bool(self.network.shortest_path(lane_index[1], node))

    def _free(self, lane_index, s: float) -> bool:
        """Whether a new vehicle fits at ``s`` on ``lane_index``: ``MIN_SPACING`` from every vehicle
        driving in about the same direction (on its lane, see ``SPACING_PER_LANE``), and overlapping no
        other vehicle or object (with a margin)."""
        from highway_env.utils import rotated_rectangles_intersect

        lane = self.network.get_lane(lane_index)
        position, heading = lane.position(s, 0.0), lane.heading_at(s)
        for v in self.road.vehicles + self.road.objects:
            if np.linalg.norm(v.position - position) >= MIN_SPACING - 1e-6:
                continue
            if v in self.road.vehicles and np.cos(v.heading - heading) > 0.0 and self._same_stream(lane, v):
                return False
            size = (v.LENGTH + 2 * OVERLAP_MARGIN, v.WIDTH + 2 * OVERLAP_MARGIN)
            if rotated_rectangles_intersect((position, *size, heading), (v.position, *size, v.heading)):
                return False
        return True

    def _add(self, lane_index, s: float) -> None:
        from highway_env.vehicle.behavior import IDMVehicle

        vehicle = IDMVehicle.make_on_lane(self.road, lane_index, longitudinal=s, speed=self.initial_speed())
        destinations = self.destinations(lane_index)
        if destinations:
            vehicle.plan_route_to(str(self.rng.choice(destinations)))
        else:
            vehicle.route = [lane_index]
        vehicle.randomize_behavior()
        self.road.vehicles.append(vehicle)

    def _fill(self, entrances_first: bool = True) -> int:
        """Add vehicles at free slots (entrance starts first) until the road holds N; return the count."""
        order = [self.slots[k] for k in self.rng.permutation(len(self.slots))]
        if entrances_first:
            starts = [(idx, 2.0) for idx in self.entrances]
            order = [starts[k] for k in self.rng.permutation(len(starts))] + order
        for lane_index, s in order:
            if len(self.road.vehicles) >= self.target:
                break
            if self._free(lane_index, s):
                self._add(lane_index, s)
        return len(self.road.vehicles)

    def _strict_capacity(self) -> int:
        """How many slots, taken in order, IntersectionEnv's own spawn rule fills (15 m from all others)."""
        taken: list[np.ndarray] = []
        for lane_index, s in self.slots:
            position = self.network.get_lane(lane_index).position(s, 0.0)
            if all(np.linalg.norm(p - position) >= MIN_SPACING - 1e-6 for p in taken):
                taken.append(position)
        return len(taken)

    def _leaving(self, vehicle) -> bool:
        return (vehicle.lane_index in self.exits
                and vehicle.lane.local_coordinates(vehicle.position)[0] >= self.leaving_at(vehicle.lane_index))

    def prepare(self) -> int:
        kept = []
        for vehicle in self.road.vehicles:
            if vehicle.crashed:
                self.crashed += 1
            elif self._leaving(vehicle) or vehicle.route is None:
                self.left += 1
            else:
                kept.append(vehicle)
        self.road.vehicles[:] = kept
        return self._fill()

    def step(self) -> None:
        self.road.act()
        self.road.step(DT)

    def counters(self) -> dict[str, int]:
        return {"placed at start (min)": self.initial, "spawn-rule capacity (min)": self.strict_capacity,
                "crashed": self.crashed, "left": self.left}

    def close(self) -> None:
        self.env.close()


class IntersectionTraffic(HighwayEnvTraffic):
    """intersection-v0's ``RegulatedRoad``: vehicles on its approach and exit lanes, routes to another arm."""

    ENV_ID = "intersection-v0"
    SPACING_PER_LANE = False

    def entrance_lanes(self) -> list[tuple]:
        return [(f"o{i}", f"ir{i}", 0) for i in range(4)]

    def exit_lanes(self) -> list[tuple]:
        return [(f"il{i}", f"o{i}", 0) for i in range(4)]

    def slot_lanes(self) -> list[tuple]:
        return self.entrances + self.exits

    def initial_speed(self) -> float:
        return 8.0 + float(self.rng.normal())

    def destinations(self, lane_index) -> list[str]:
        if lane_index not in self.entrances:
            return []
        origin = int(lane_index[0][1:])
        return [f"o{k}" for k in range(4) if k != origin]


class RoundaboutTraffic(HighwayEnvTraffic):
    """roundabout-v0's ``Road``: vehicles on every lane (arms and ring), routes to any exit."""

    ENV_ID = "roundabout-v0"
    ARMS = ("s", "e", "n", "w")

    def entrance_lanes(self) -> list[tuple]:
        return [(f"{a}er", f"{a}es", 0) for a in self.ARMS]

    def exit_lanes(self) -> list[tuple]:
        return [(f"{a}xs", f"{a}xr", 0) for a in self.ARMS]

    def initial_speed(self) -> float:
        return 16.0 + 2.0 * float(self.rng.normal())  # RoundaboutEnv._make_vehicles's speeds

    def destinations(self, lane_index) -> list[str]:
        if lane_index in self.exits:
            return []
        return [f"{a}xr" for a in self.ARMS if self._reaches(lane_index, f"{a}xr")]


class MergeTraffic(HighwayEnvTraffic):
    """merge-v0's ``Road``: a two-lane road, an on-ramp whose acceleration lane ends at an obstacle."""

    ENV_ID = "merge-v0"

    def entrance_lanes(self) -> list[tuple]:
        return [("a", "b", 0), ("a", "b", 1), ("j", "k", 0)]

    def exit_lanes(self) -> list[tuple]:
        return [("c", "d", 0), ("c", "d", 1)]

    def initial_speed(self) -> float:
        return 30.0 + float(self.rng.uniform(-1.5, 1.5))  # about MergeEnv's 29, 31 and 31.5 m/s, each +-1

    def destinations(self, lane_index) -> list[str]:
        return [] if lane_index in self.exits else ["d"]


class HighwayTraffic(HighwayEnvTraffic):
    """highway-v0's four-lane ``Road`` over the length of RIFT's Highway (vehicles leave past it)."""

    ENV_ID = "highway-v0"
    ENV_CONFIG = {"lanes_count": 4, "vehicles_count": 0}

    def __init__(self, num_vehicles: int, seed: int) -> None:
        from rift_env.scenario import build_scenario, default_config

        config = default_config("highway")
        graph = build_scenario("highway", config).graph
        self.section = sum(graph.lengths.values()) / config.lanes  # [m] RIFT's Highway, along a lane
        super().__init__(num_vehicles, seed)

    def entrance_lanes(self) -> list[tuple]:
        return sorted(self.network.lanes_dict())

    def exit_lanes(self) -> list[tuple]:
        return self.entrance_lanes()

    def initial_speed(self) -> float:
        return float(self.rng.uniform(23.0, 25.0))  # Vehicle.DEFAULT_INITIAL_SPEEDS, as create_random

    def destinations(self, lane_index) -> list[str]:
        return []

    def leaving_at(self, lane_index) -> float:
        return self.section


HIGHWAY_ENV_TRAFFIC = {cls.ENV_ID: cls for cls in (IntersectionTraffic, RoundaboutTraffic, MergeTraffic,
                                                   HighwayTraffic)}


# --- measurements ----------------------------------------------------------------------------------
def benchmarks(scenario: str, args: BenchArgs) -> dict[str, Callable[[int, int], object]]:
    """The benchmarks of ``scenario``: name -> factory ``(num_vehicles, seed)``."""
    result: dict[str, Callable[[int, int], object]] = {
        "rift": lambda n, seed: RiftTraffic(scenario, n, seed)}
    if args.selection_analysis:
        result["analysis"] = lambda n, seed: RiftTraffic(scenario, n, seed, selection_analysis=True)
    env_id = counterpart(scenario)
    if env_id is not None:
        result["highway"] = HIGHWAY_ENV_TRAFFIC[env_id]
    result["gym"] = lambda n, seed: RiftGymSteps(scenario, n, seed)
    return result


def measure_count(scenario: str, n: int, args: BenchArgs) -> dict[str, Measurement]:
    """Every benchmark of ``scenario`` at ``n`` vehicles; the repeats are interleaved so that load
    changes hit all alike."""
    factories = benchmarks(scenario, args)
    rates: dict[str, list[float]] = {name: [] for name in factories}
    counts: dict[str, list[int]] = {name: [] for name in factories}
    counters: dict[str, dict[str, int]] = {name: {} for name in factories}
    for repeat in range(args.repeats):
        for name, factory in factories.items():
            bench = factory(n, args.seed + 1000 * repeat)
            rate, run_counts = timed_loop(bench.step, bench.prepare, args.steps, args.warmup)
            rates[name].append(rate)
            counts[name] += run_counts
            for key, value in bench.counters().items():
                total = counters[name]
                if key.endswith("(min)"):
                    total[key] = min(total.get(key, value), value)
                elif key.endswith("(max)"):
                    total[key] = max(total.get(key, value), value)
                else:
                    total[key] = total.get(key, 0) + value
            bench.close()
    return {name: Measurement(statistics.median(rates[name]), float(np.mean(counts[name])), min(counts[name]),
                              tuple(rates[name]), counters[name]) for name in factories}


def profile_rift(scenario: str, n: int, args: BenchArgs, top: int = 15) -> str:
    bench = RiftTraffic(scenario, n, args.seed)
    for _ in range(args.warmup):
        bench.prepare()
        bench.step()
    profiler = cProfile.Profile()
    for _ in range(args.steps):
        bench.prepare()
        profiler.enable()
        bench.step()
        profiler.disable()
    bench.close()
    out = io.StringIO()
    pstats.Stats(profiler, stream=out).sort_stats("cumulative").print_stats(top)
    return out.getvalue()


def machine() -> str:
    import gymnasium
    import highway_env

    return (f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPU cores, "
            f"Python {platform.python_version()}, numpy {np.__version__}, gymnasium {gymnasium.__version__}, "
            f"highway-env {getattr(highway_env, '__version__', '?')}")


def load_average() -> str:
    try:
        return "/".join(f"{x:.2f}" for x in os.getloadavg())
    except OSError:  # not available on this platform
        return "?"


Row = tuple[str, int, Measurement, Measurement | None, Measurement, Measurement | None]
"""Scenario, N, RIFT traffic, highway-env traffic (None: no counterpart), RIFT env.step, RIFT traffic with
the selection analysis (None: not measured)."""


def table(rows: list[Row]) -> str:
    with_analysis = any(row[5] is not None for row in rows)
    extra = " RIFT traffic with selection analysis steps/s | its ratio |" if with_analysis else ""
    lines = [
        "| scenario | highway-env env | N | RIFT vehicles | RIFT traffic steps/s | highway-env vehicles "
        "| highway-env steps/s | ratio RIFT / highway-env | RIFT env.step steps/s | env.step vehicles |" + extra,
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|" + ("---:|---:|" if with_analysis else ""),
    ]
    for scenario, n, ours, theirs, gym_steps, analysis in rows:
        env_id, their_vehicles, their_rate, ratio = "—", "—", "—", "—"
        if theirs is not None:
            env_id, their_vehicles = counterpart(scenario), f"{theirs.vehicles:.1f}"
            their_rate, ratio = f"{theirs.steps_per_s:.0f}", f"{ours.steps_per_s / theirs.steps_per_s:.2f}"
        line = (f"| {scenario} | {env_id} | {n} | {ours.vehicles:.1f} | {ours.steps_per_s:.0f} "
                f"| {their_vehicles} | {their_rate} | {ratio} | {gym_steps.steps_per_s:.0f} "
                f"| {gym_steps.vehicles:.1f} |")
        if with_analysis:
            analysis_ratio = "—" if theirs is None else f"{analysis.steps_per_s / theirs.steps_per_s:.2f}"
            line += f" {analysis.steps_per_s:.0f} | {analysis_ratio} |"
        lines.append(line)
    return "\n".join(lines)


LEGEND = """\
* highway-env env: the highway-env environment whose road the highway-env columns use (— : none).
* RIFT vehicles / highway-env vehicles: mean number of background vehicles during the timed steps
  (RIFT: `len(world.vehicles) - 1`, without the AV; highway-env: `len(road.vehicles)`).
* RIFT traffic steps/s: `sim.world.advance({})` of `RiftSimulation(make_config(scenario=...,
  num_vehicles=N, cbv_warmup_s=1e5))` (no CBV selection): rule-based AV and BVs only.
* highway-env steps/s: `road.act(); road.step(0.1)` of the environment's road holding IDMVehicles.
* ratio: RIFT traffic steps/s divided by highway-env steps/s (same dt = 0.1 s, same run).
* RIFT env.step steps/s: the full Gymnasium `env.step` with the default CBV selection (CBV actions
  from ReferenceLineFollower, computed outside the timer; resets excluded); env.step vehicles: its
  mean background vehicles (BVs and CBVs)."""


def settings(args: Args) -> BenchArgs:
    """The measurement of ``args``: the defaults of ``--steps`` and ``--warmup`` resolved, the scenarios
    checked and without repeats; a ValueError for invalid arguments."""
    steps = args.steps if args.steps is not None else (100 if args.quick else 600)
    warmup = args.warmup if args.warmup is not None else (20 if args.quick else 50)
    if steps < 1 or warmup < 0 or args.repeats < 1 or not args.counts or min(args.counts) < 1:
        raise ValueError("--steps, --repeats and --counts must be positive and --warmup non-negative")
    if not args.scenarios:
        raise ValueError("--scenarios needs at least one scenario")
    for name in args.scenarios:
        if name.startswith(HIGHWAY_ENV_PREFIX):
            if counterpart(name) not in HIGHWAY_ENV_TRAFFIC:
                raise ValueError(f"{name}: highway-env traffic is measured on {', '.join(HIGHWAY_ENV_TRAFFIC)} only")
        elif name not in SCENARIOS:
            raise ValueError(f"unknown scenario {name!r}; registered: {', '.join(SCENARIOS)}")
    return BenchArgs(scenarios=tuple(dict.fromkeys(args.scenarios)), counts=tuple(args.counts), steps=steps,
                     warmup=warmup, repeats=args.repeats, seed=args.seed, profile=args.profile,
                     selection_analysis=args.selection_analysis)


def run_details(scenario: str, n: int, ours: Measurement, theirs: Measurement | None,
                gym_steps: Measurement) -> list[str]:
    """What happened in the runs at ``n`` vehicles, and anything that makes the figures less comparable."""
    c_ours = ours.counters
    head = f"{scenario}, N = {n}"
    text = (f"{head}: RIFT traffic: vehicles min {ours.min_vehicles}, {c_ours['scenario resets']} scenario "
            "reset(s); ")
    if theirs is not None:
        c_theirs = theirs.counters
        text += (f"highway-env: vehicles min {theirs.min_vehicles}, {c_theirs['crashed']} crashed and "
                 f"{c_theirs['left']} left the network (replaced outside the timer); ")
    text += f"RIFT env.step: {gym_steps.counters['episodes']} episode(s), vehicles min {gym_steps.min_vehicles}."
    lines = [text]
    if c_ours["CBVs (max)"]:
        lines.append(f"{head}: WARNING: {c_ours['CBVs (max)']} CBV(s) were selected in the RIFT traffic runs.")
    if theirs is None:
        return lines
    env_id = counterpart(scenario)
    placed = c_theirs["placed at start (min)"]
    if placed < n:
        lines.append(f"{head}: {env_id}'s road fits only {placed} vehicles without overlaps; the "
                     f"highway-env column uses {theirs.vehicles:.1f} on average, not {n}.")
    capacity = c_theirs["spawn-rule capacity (min)"]
    if env_id == "intersection-v0" and capacity < n:
        lines.append(f"{head}: under IntersectionEnv._spawn_vehicle's own rule ({MIN_SPACING:.0f} m from every "
                     f"vehicle, either direction) the approach and exit lanes take only {capacity} vehicles: "
                     "each road's two opposite lanes are side by side, so the rule forbids vehicles abreast. "
                     f"This benchmark keeps {MIN_SPACING:.0f} m to vehicles in the same direction and no overlap "
                     "with the others.")
    return lines


def main(args: Args) -> int:
    args = settings(args)
    warnings.filterwarnings("ignore", message=".*is out of date")  # highway-env's v0 ids are the ones asked for
    print(f"# Environment step benchmark (dt = {DT} s)\n")
    print(f"Machine: {machine()}")
    print(f"Load average (1/5/15 min) at start: {load_average()}")
    print(f"Runs: {args.repeats} x {args.steps} timed steps after {args.warmup} warm-up steps, median reported\n",
          flush=True)
    rows: list[Row] = []
    details: list[str] = []
    for scenario in args.scenarios:
        for n in args.counts:
            print(f"measuring {scenario}, N = {n} ...", file=sys.stderr, flush=True)
            results = measure_count(scenario, n, args)
            ours, theirs, gym_steps = results["rift"], results.get("highway"), results["gym"]
            analysis = results.get("analysis")
            rows.append((scenario, n, ours, theirs, gym_steps, analysis))
            details += run_details(scenario, n, ours, theirs, gym_steps)
            per_run = f"RIFT traffic {[round(r) for r in ours.runs]}, "
            if analysis is not None:
                per_run += f"with selection analysis {[round(r) for r in analysis.runs]}, "
                if analysis.counters["CBVs (max)"]:
                    details.append(f"{scenario}, N = {n}: WARNING: {analysis.counters['CBVs (max)']} CBV(s) "
                                   "were selected with the selection analysis.")
            if theirs is not None:
                per_run += f"highway-env {[round(r) for r in theirs.runs]}, "
            details.append(f"{scenario}, N = {n}: steps/s of each run: {per_run}"
                           f"RIFT env.step {[round(r) for r in gym_steps.runs]}.")
    print(table(rows))
    print()
    print(LEGEND)
    if args.selection_analysis:
        print("* RIFT traffic with selection analysis: built with `delta=1e-6` instead of `cbv_warmup_s=1e5`: the\n"
              "  periodic CBV-selection analysis runs every 2 steps and selects nothing; its ratio: its steps/s\n"
              "  divided by highway-env steps/s.")
    print(f"\nLoad average (1/5/15 min) at the end: {load_average()}")
    print("\nDetails:")
    for line in details:
        print(f"* {line}")
    checked = [(s, n) for s, n, _, theirs, *_ in rows if theirs is not None and n in REQUIRED_RATIO_AT]
    failing = [(s, n) for s, n, ours, theirs, *_ in rows
               if (s, n) in checked and ours.steps_per_s < theirs.steps_per_s]
    if checked:
        verdict = ("FAILED at " + ", ".join(f"{s} N = {n}" for s, n in failing)) if failing else "met"
        print(f"\nRequirement ratio >= 1.0 at N = {', '.join(map(str, REQUIRED_RATIO_AT))} "
              f"(scenarios with a highway-env counterpart): {verdict}")
    if args.profile:
        n = max(args.counts)
        for scenario in args.scenarios:
            print(f"\n## cProfile of RIFT world stepping, {scenario}, N = {n} (top 15 by cumulative time)\n")
            print("```\n" + profile_rift(scenario, n, args).rstrip() + "\n```")
    return 1 if failing else 0


if __name__ == "__main__":
    sys.exit(main(parse_args()))
