"""Steps per second of RIFT's traffic against highway-env's ``RegulatedRoad`` on its intersection.

For each number of background vehicles N (10, 20, 40 by default), at ``dt = 0.1`` s:

* **RIFT traffic**: ``RIFT-Intersection-v0`` built with ``delta=1e-6`` so that no CBV is ever
  selected; the timed call is ``env.unwrapped.sim.world.advance({})`` (rule-based AV and BVs, junction
  reservations, collisions, vehicles leaving and entering). When the scenario ends the world is reset
  with the next seed, outside the timer.
* **highway-env traffic**: ``intersection-v0``'s ``RegulatedRoad`` emptied of the vehicles ``reset()``
  placed (the controlled vehicle included), then filled with highway-env ``IDMVehicle`` objects on its
  approach and exit lanes until it holds N vehicles, or as many as fit: ``MIN_SPACING`` from vehicles
  driving in the same direction (highway-env's spawn distance) and overlapping no other vehicle.
  The timed calls are ``road.act(); road.step(0.1)``. Outside the timer, vehicles leaving the network
  (highway-env's ``_clear_vehicles`` rule) or crashed are replaced, so that the road keeps N vehicles
  where there is room.
* **RIFT env.step**: the full Gymnasium ``env.step`` with the default CBV selection (observation,
  action conversion and tracking, reward, info); actions come from ``rift_env.ReferenceLineFollower``
  and are computed outside the timer, as are the resets between episodes.

Every figure is the median over ``--repeats`` runs (each with its own seed) of ``--steps`` timed
steps after ``--warmup`` untimed ones. The vehicle counts are means over the timed steps, taken before
each step (RIFT: ``len(world.vehicles) - 1``, i.e. without the AV).

Usage::

    python benchmarks/bench_env.py            # 600 timed steps per run
    python benchmarks/bench_env.py --quick    # a fast, noisier run
"""

from __future__ import annotations

import argparse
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

DT = 0.1  # [s] the step of every simulation measured here
MIN_SPACING = 15.0  # [m] highway-env's IntersectionEnv spawns a vehicle only this far from all others
OVERLAP_MARGIN = 0.5  # [m] a new vehicle's box, grown by this on every side, overlaps no other vehicle's
SLOT_SPACING = 15.0  # [m] spacing of the candidate positions on highway-env's approach and exit lanes
REQUIRED_RATIO_AT = (20, 40)  # the project requires ours / highway-env >= 1.0 at these counts


@dataclass(frozen=True)
class BenchArgs:
    """What to measure and for how long."""

    counts: tuple[int, ...] = (10, 20, 40)
    steps: int = 600
    warmup: int = 50
    repeats: int = 3
    seed: int = 0
    profile: bool = False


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


# --- RIFT ------------------------------------------------------------------------------------------
class RiftTraffic:
    """RIFT's world stepping with rule-based traffic only (no CBV is ever selected)."""

    def __init__(self, num_vehicles: int, seed: int) -> None:
        import gymnasium

        import rift_env  # noqa: F401  (registers RIFT-Intersection-v0)

        self.env = gymnasium.make("RIFT-Intersection-v0", num_vehicles=num_vehicles, delta=1e-6)
        self.world = self.env.unwrapped.sim.world
        self.seed = seed
        self.world.reset(self.seed)
        self.resets = 0
        self.max_cbvs = 0

    def prepare(self) -> int:
        if self.world.scenario_over:
            self.seed += 1
            self.resets += 1
            self.world.reset(self.seed)
        self.max_cbvs = max(self.max_cbvs, len(self.world.cbvs))
        return len(self.world.vehicles) - 1  # without the AV

    def step(self) -> None:
        self.world.advance({})

    def counters(self) -> dict[str, int]:
        return {"scenario resets": self.resets, "CBVs (max)": self.max_cbvs}

    def close(self) -> None:
        self.env.close()


class RiftGymSteps:
    """The full Gymnasium ``env.step`` of RIFT-Intersection-v0 with the default CBV selection."""

    def __init__(self, num_vehicles: int, seed: int) -> None:
        import gymnasium

        import rift_env

        self.env = gymnasium.make("RIFT-Intersection-v0", num_vehicles=num_vehicles)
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
    """highway-env's ``RegulatedRoad`` of ``intersection-v0`` holding N ``IDMVehicle`` objects."""

    def __init__(self, num_vehicles: int, seed: int) -> None:
        import gymnasium
        import highway_env  # noqa: F401  (registers intersection-v0)

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # "intersection-v0 is out of date": v0 is the one asked for
            self.env = gymnasium.make("intersection-v0")
            self.env.reset(seed=seed)
        env = self.env.unwrapped
        self.road = env.road
        self.seed = seed
        self.rng = np.random.default_rng(seed)
        self.target = num_vehicles
        # The controlled vehicle goes, and so do reset()'s IDM vehicles: the road is filled from empty,
        # so that how many vehicles fit does not depend on where reset() happened to put them.
        self.road.vehicles.clear()
        network = self.road.network
        self.entrances = [(f"o{i}", f"ir{i}", 0) for i in range(4)]
        self.exits = [(f"il{i}", f"o{i}", 0) for i in range(4)]
        self.slots = []  # (lane index, longitudinal position) candidates for new vehicles
        for lane_index in self.entrances + self.exits:
            lane = network.get_lane(lane_index)
            end = lane.length if lane_index in self.entrances else self._leaving_at(lane)
            self.slots += [(lane_index, float(s)) for s in np.arange(2.0, end - 1.0, SLOT_SPACING)]
        self.initial = self._fill(entrances_first=False)
        self.strict_capacity = self._strict_capacity()
        self.left = self.crashed = 0

    @staticmethod
    def _leaving_at(lane) -> float:
        """Where IntersectionEnv._clear_vehicles removes a vehicle from an exit lane."""
        from highway_env.vehicle.kinematics import Vehicle

        return lane.length - 4 * Vehicle.LENGTH

    def _free(self, lane_index, s: float) -> bool:
        """Whether a new vehicle fits at ``s`` on ``lane_index``: ``MIN_SPACING`` from every vehicle
        driving in about the same direction, and overlapping no other (with a margin)."""
        from highway_env.utils import rotated_rectangles_intersect

        lane = self.road.network.get_lane(lane_index)
        position, heading = lane.position(s, 0.0), lane.heading_at(s)
        for v in self.road.vehicles:
            if np.linalg.norm(v.position - position) >= MIN_SPACING - 1e-6:
                continue
            if np.cos(v.heading - heading) > 0.0:
                return False
            size = (v.LENGTH + 2 * OVERLAP_MARGIN, v.WIDTH + 2 * OVERLAP_MARGIN)
            if rotated_rectangles_intersect((position, *size, heading), (v.position, *size, v.heading)):
                return False
        return True

    def _add(self, lane_index, s: float) -> None:
        from highway_env.vehicle.behavior import IDMVehicle

        vehicle = IDMVehicle.make_on_lane(self.road, lane_index, longitudinal=s,
                                          speed=8.0 + float(self.rng.normal()))
        if lane_index in self.entrances:
            origin = int(lane_index[0][1:])
            destination = int(self.rng.choice([k for k in range(4) if k != origin]))
            vehicle.plan_route_to(f"o{destination}")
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
            position = self.road.network.get_lane(lane_index).position(s, 0.0)
            if all(np.linalg.norm(p - position) >= MIN_SPACING - 1e-6 for p in taken):
                taken.append(position)
        return len(taken)

    def _leaving(self, vehicle) -> bool:
        lane = vehicle.lane
        return (vehicle.lane_index in self.exits
                and lane.local_coordinates(vehicle.position)[0] >= self._leaving_at(lane))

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


# --- measurements ----------------------------------------------------------------------------------
BENCHMARKS = {"rift": RiftTraffic, "highway": HighwayEnvTraffic, "gym": RiftGymSteps}


def measure_count(n: int, args: BenchArgs) -> dict[str, Measurement]:
    """Every benchmark at ``n`` vehicles; the repeats are interleaved so that load changes hit all alike."""
    rates: dict[str, list[float]] = {name: [] for name in BENCHMARKS}
    counts: dict[str, list[int]] = {name: [] for name in BENCHMARKS}
    counters: dict[str, dict[str, int]] = {name: {} for name in BENCHMARKS}
    for repeat in range(args.repeats):
        for name, factory in BENCHMARKS.items():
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
                              tuple(rates[name]), counters[name]) for name in BENCHMARKS}


def profile_rift(n: int, args: BenchArgs, top: int = 15) -> str:
    bench = RiftTraffic(n, args.seed)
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


def table(rows: list[tuple[int, Measurement, Measurement, Measurement]]) -> str:
    lines = [
        "| N | RIFT vehicles | RIFT traffic steps/s | highway-env vehicles | highway-env steps/s "
        "| ratio RIFT / highway-env | RIFT env.step steps/s | env.step vehicles |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for n, ours, theirs, gym_steps in rows:
        lines.append(f"| {n} | {ours.vehicles:.1f} | {ours.steps_per_s:.0f} | {theirs.vehicles:.1f} "
                     f"| {theirs.steps_per_s:.0f} | {ours.steps_per_s / theirs.steps_per_s:.2f} "
                     f"| {gym_steps.steps_per_s:.0f} | {gym_steps.vehicles:.1f} |")
    return "\n".join(lines)


LEGEND = """\
* RIFT vehicles / highway-env vehicles: mean number of background vehicles during the timed steps
  (RIFT: `len(world.vehicles) - 1`, without the AV; highway-env: `len(road.vehicles)`).
* RIFT traffic steps/s: `env.unwrapped.sim.world.advance({})` of RIFT-Intersection-v0 built with
  `delta=1e-6` (no CBV ever selected): rule-based AV and BVs only.
* highway-env steps/s: `road.act(); road.step(0.1)` of intersection-v0's RegulatedRoad holding IDMVehicles.
* ratio: RIFT traffic steps/s divided by highway-env steps/s (same dt = 0.1 s).
* RIFT env.step steps/s: the full Gymnasium `env.step` with the default CBV selection (CBV actions
  from ReferenceLineFollower, computed outside the timer; resets excluded); env.step vehicles: its
  mean background vehicles (BVs and CBVs)."""


def parse_args(argv: list[str] | None = None) -> BenchArgs:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=None, help="timed steps per run (default 600, 100 with --quick)")
    parser.add_argument("--warmup", type=int, default=None, help="untimed steps before each run (default 50)")
    parser.add_argument("--repeats", type=int, default=3, help="runs per measurement; the median is reported")
    parser.add_argument("--counts", type=int, nargs="+", default=[10, 20, 40], help="background vehicle counts")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--quick", action="store_true", help="a fast run: 100 timed and 20 warm-up steps")
    parser.add_argument("--profile", action="store_true",
                        help="also print a cProfile (top 15) of RIFT's world stepping at the largest count")
    ns = parser.parse_args(argv)
    steps = ns.steps if ns.steps is not None else (100 if ns.quick else 600)
    warmup = ns.warmup if ns.warmup is not None else (20 if ns.quick else 50)
    if steps < 1 or warmup < 0 or ns.repeats < 1 or min(ns.counts) < 1:
        parser.error("--steps, --repeats and --counts must be positive and --warmup non-negative")
    return BenchArgs(counts=tuple(ns.counts), steps=steps, warmup=warmup, repeats=ns.repeats, seed=ns.seed,
                     profile=ns.profile)


def run_details(n: int, ours: Measurement, theirs: Measurement, gym_steps: Measurement) -> list[str]:
    """What happened in the runs at ``n`` vehicles, and anything that makes the figures less comparable."""
    c_ours, c_theirs = ours.counters, theirs.counters
    lines = [f"N = {n}: RIFT traffic: vehicles min {ours.min_vehicles}, {c_ours['scenario resets']} scenario "
             f"reset(s); highway-env: vehicles min {theirs.min_vehicles}, {c_theirs['crashed']} crashed and "
             f"{c_theirs['left']} left the network (replaced outside the timer); RIFT env.step: "
             f"{gym_steps.counters['episodes']} episode(s), vehicles min {gym_steps.min_vehicles}."]
    if c_ours["CBVs (max)"]:
        lines.append(f"N = {n}: WARNING: {c_ours['CBVs (max)']} CBV(s) were selected in the RIFT traffic runs "
                     "despite delta=1e-6.")
    placed = c_theirs["placed at start (min)"]
    if placed < n:
        lines.append(f"N = {n}: highway-env's intersection fits only {placed} vehicles without overlaps; the "
                     f"highway-env column uses {theirs.vehicles:.1f} on average, not {n}.")
    capacity = c_theirs["spawn-rule capacity (min)"]
    if capacity < n:
        lines.append(f"N = {n}: under IntersectionEnv._spawn_vehicle's own rule ({MIN_SPACING:.0f} m from every "
                     f"vehicle, either direction) the approach and exit lanes take only {capacity} vehicles: "
                     "each road's two opposite lanes are side by side, so the rule forbids vehicles abreast. "
                     f"This benchmark keeps {MIN_SPACING:.0f} m to vehicles in the same direction and no overlap "
                     "with the others.")
    return lines


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    print(f"# Environment step benchmark (dt = {DT} s)\n")
    print(f"Machine: {machine()}")
    print(f"Runs: {args.repeats} x {args.steps} timed steps after {args.warmup} warm-up steps, median reported\n",
          flush=True)
    rows, details = [], []
    for n in args.counts:
        print(f"measuring N = {n} ...", file=sys.stderr, flush=True)
        results = measure_count(n, args)
        ours, theirs, gym_steps = results["rift"], results["highway"], results["gym"]
        rows.append((n, ours, theirs, gym_steps))
        details += run_details(n, ours, theirs, gym_steps)
        details.append(f"N = {n}: steps/s of each run: RIFT traffic {[round(r) for r in ours.runs]}, "
                       f"highway-env {[round(r) for r in theirs.runs]}, "
                       f"RIFT env.step {[round(r) for r in gym_steps.runs]}.")
    print(table(rows))
    print()
    print(LEGEND)
    print("\nDetails:")
    for line in details:
        print(f"* {line}")
    checked = [n for n, *_ in rows if n in REQUIRED_RATIO_AT]
    failing = [n for n, ours, theirs, _ in rows if n in checked and ours.steps_per_s < theirs.steps_per_s]
    if checked:
        verdict = f"FAILED at N = {', '.join(map(str, failing))}" if failing else "met"
        print(f"\nRequirement ratio >= 1.0 at N = {', '.join(map(str, checked))}: {verdict}")
    if args.profile:
        n = max(args.counts)
        print(f"\n## cProfile of RIFT world stepping, N = {n} (top 15 by cumulative time)\n")
        print("```\n" + profile_rift(n, args).rstrip() + "\n```")
    return 1 if failing else 0


if __name__ == "__main__":
    sys.exit(main())
