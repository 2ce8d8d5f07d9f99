"""Steps per second of rule-based traffic (the object-based world, the array traffic core, SUMO) and of
the full PettingZoo step on both traffic backends.

In one run, for each traffic case (scenario, vehicle count):

* **world**: ``World.advance({})`` of ``make_config(scenario=NAME, num_vehicles=N, cbv_warmup_s=1e5)``
  (rule-based AV and BVs, junction reservations, collisions, vehicles leaving and entering; no CBV
  selection), reset with the next seed outside the timer when a scenario ends;
* **core**: :meth:`rift_env.sim.core.stepper.TrafficCore.advance` of a core built from the same world
  just reset (the same traffic: it reproduces the world's episode), after the kernels are compiled
  (numba, cached on disk);
* **SUMO** (``pip install eclipse-sumo libsumo``): ``libsumo.simulationStep()`` on a 3 x 3 grid of
  2-lane priority junctions (``netgenerate --grid --grid.number 3 --grid.length 100
  --default.lanenumber 2 --default-junction-type priority``), ``--step-length 0.1``, default car
  following (Krauss) and lane changing (LC2013), N vehicles on random routes (``simulation.findRoute``
  between random edges); vehicles that arrive are replaced outside the timer, so that N drive.

and for each env case (scenario, vehicle count), ``RiftParallelEnv.step`` (actions converted and
tracked, the world step, the fast-forward to the next CBV when none is left, observations with
reference lines, rewards and infos of every agent) of ``rift_env.parallel_env(scenario=NAME,
num_vehicles=N, traffic_backend=B)`` for ``B`` = ``"python"`` and ``"compiled"``, the CBVs driven by
:class:`rift_env.ReferenceLineFollower` (its actions computed outside the timer), reset with the next
seed outside the timer when the episode ends. Besides env steps/s it reports simulated seconds per
wall second (world steps x dt over the timed time) and, per world step, the time of ``World.advance``
and, on the compiled backend, of the core's step and of the mirroring of the arrays into the vehicle
objects (``World._sync_from_core``).

The columns are interleaved per repeat so that machine load hits them alike; each figure is the median
over the repeats of timed steps / summed ``time.perf_counter`` of the timed calls only.

    .venv/bin/python benchmarks/bench_traffic.py                 # intersection 20, 40; town 200; env cases
    .venv/bin/python benchmarks/bench_traffic.py --steps 100 --repeats 1 --cases intersection:20 --env-cases
"""

from __future__ import annotations

import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass

import numpy as np
import tyro

DT = 0.1  # [s]


@dataclass(frozen=True)
class Args:
    """Steps per second of rule-based traffic (the object-based world, the array traffic core, SUMO) and of
    the full PettingZoo step on both traffic backends."""

    cases: tuple[str, ...] = ("intersection:20", "intersection:40", "town:200")
    """SCENARIO:VEHICLES of the traffic table"""
    steps: int = 300
    """timed steps per run"""
    repeats: int = 3
    """runs of every column, interleaved; the medians are reported"""
    seed: int = 0
    """seed of the first repeat (repeat r uses seed + 1000 r)"""
    sumo: bool = True
    """measure SUMO; --no-sumo skips it (e.g. where it is not installed)"""
    env_cases: tuple[str, ...] = ("intersection:20", "roundabout:24", "town:60")
    """SCENARIO:VEHICLES of the full PettingZoo step on both backends (none: skip)"""


def parse_args(argv: list[str] | None = None) -> Args:
    """Command-line arguments from the fields of :class:`Args` (their docstrings are the help)."""
    return tyro.cli(Args, args=argv)


@dataclass(frozen=True)
class Case:
    scenario: str
    vehicles: int


def _world(scenario: str, vehicles: int, seed: int):
    from rift_env.config import make_config
    from rift_env.scenario import build_scenario
    from rift_env.sim.world import World

    cfg = make_config(scenario=scenario, num_vehicles=vehicles, cbv_warmup_s=1e5, dt=DT)
    world = World(cfg, build_scenario(cfg.scenario, cfg.scenario_config))
    world.reset(seed)
    return world


def time_world(case: Case, steps: int, seed: int) -> tuple[float, float]:
    """(steps/s, mean vehicles on the road) of ``World.advance``."""
    world, total, done, count = _world(case.scenario, case.vehicles, seed), 0.0, 0, 0
    while done < steps:
        if world.scenario_over:
            seed += 1
            world = _world(case.scenario, case.vehicles, seed)
        t = time.perf_counter()
        world.advance({})
        total += time.perf_counter() - t
        done += 1
        count += len(world.road.vehicles)
    return done / total, count / done


def time_core(case: Case, steps: int, seed: int) -> tuple[float, float]:
    """(steps/s, mean vehicles on the road) of ``TrafficCore.advance``."""
    from rift_env.sim.core.stepper import TrafficCore

    core, total, done, count = TrafficCore.from_world(_world(case.scenario, case.vehicles, seed)), 0.0, 0, 0
    while done < steps:
        if core.scenario_over:
            seed += 1
            core = TrafficCore.from_world(_world(case.scenario, case.vehicles, seed))
        t = time.perf_counter()
        core.advance()
        total += time.perf_counter() - t
        done += 1
        count += core.n
    return done / total, count / done


class _Timer:
    """Summed wall time of the calls of a wrapped function."""

    def __init__(self) -> None:
        self.total, self.calls = 0.0, 0

    def wrap(self, fn):
        def timed(*args, **kwargs):
            t = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                self.total += time.perf_counter() - t
                self.calls += 1
        return timed


@dataclass(frozen=True)
class EnvTiming:
    steps_per_s: float
    sim_s_per_s: float
    advance_ms: float
    """``World.advance`` per world step [ms]."""
    core_ms: float
    """``TrafficCore.advance`` per world step [ms] (compiled backend, else NaN)."""
    sync_ms: float
    """``World._sync_from_core`` per world step [ms] (compiled backend, else NaN)."""
    vehicles: float


def time_env(case: Case, backend: str, steps: int, seed: int) -> EnvTiming:
    """Full PettingZoo steps of ``case`` on ``backend`` (see the module docstring)."""
    import rift_env
    from rift_env.sim.core import stepper
    from rift_env.sim.world import World

    timers = {name: _Timer() for name in ("advance", "core", "sync")}
    saved = World.advance, stepper.TrafficCore.advance, World._sync_from_core
    World.advance = timers["advance"].wrap(saved[0])
    stepper.TrafficCore.advance = timers["core"].wrap(saved[1])
    World._sync_from_core = timers["sync"].wrap(saved[2])
    try:
        env = rift_env.parallel_env(scenario=case.scenario, num_vehicles=case.vehicles, traffic_backend=backend)
        policy = rift_env.ReferenceLineFollower()
        obs, _ = env.reset(seed=seed)
        total, done, world_steps, count = 0.0, 0, 0, 0
        for timer in timers.values():
            timer.total, timer.calls = 0.0, 0
        while done < steps:
            if not env.agents:
                seed += 1
                saved_totals = [(t.total, t.calls) for t in timers.values()]
                obs, _ = env.reset(seed=seed)
                for t, (tot, calls) in zip(timers.values(), saved_totals, strict=True):
                    t.total, t.calls = tot, calls
                continue
            actions = {a: policy(obs[a]) for a in env.agents}
            before = env.sim.world.step_count
            t = time.perf_counter()
            obs, _, _, _, _ = env.step(actions)
            total += time.perf_counter() - t
            done += 1
            world_steps += env.sim.world.step_count - before
            count += len(env.sim.world.road.vehicles)
    finally:
        World.advance, stepper.TrafficCore.advance, World._sync_from_core = saved
    per_step = {name: 1e3 * t.total / max(t.calls if name != "sync" else timers["advance"].calls, 1)
                for name, t in timers.items()}
    compiled = backend == "compiled"
    return EnvTiming(done / total, world_steps * DT / total, per_step["advance"],
                     per_step["core"] if compiled else float("nan"), per_step["sync"] if compiled else float("nan"),
                     count / done)


class SumoGrid:
    """A libsumo simulation of the 3 x 3 grid, kept at ``vehicles`` running vehicles."""

    def __init__(self, vehicles: int, seed: int, workdir: str) -> None:
        import libsumo

        self.sumo = libsumo
        self.vehicles = vehicles
        self.rng = np.random.default_rng(seed)
        net = os.path.join(workdir, "grid.net.xml")
        if not os.path.exists(net):
            netgenerate = shutil.which("netgenerate") or os.path.join(os.path.dirname(sys.executable), "netgenerate")
            subprocess.run([netgenerate, "--grid", "--grid.number", "3", "--grid.length", "100",
                            "--default.lanenumber", "2", "--default-junction-type", "priority", "-o", net],
                           check=True, capture_output=True)
        libsumo.start(["sumo", "-n", net, "--step-length", str(DT), "--no-step-log", "true", "--no-warnings", "true",
                       "--seed", str(seed), "--collision.action", "warn", "--time-to-teleport", "-1"])
        self.edges = [e for e in libsumo.edge.getIDList() if not e.startswith(":")]
        self._next = 0
        self.top_up()
        for _ in range(200):  # until the requested count drives
            libsumo.simulationStep()
            self.top_up()
            if libsumo.vehicle.getIDCount() >= vehicles:
                break

    def top_up(self) -> None:
        sumo = self.sumo
        missing = self.vehicles - sumo.vehicle.getIDCount() - sumo.simulation.getPendingVehicles().__len__()
        for _ in range(max(missing, 0)):
            for _attempt in range(20):
                a, b = self.rng.choice(len(self.edges), 2, replace=False)
                route = sumo.simulation.findRoute(self.edges[a], self.edges[b])
                if route.edges:
                    break
            rid, vid = f"r{self._next}", f"v{self._next}"
            self._next += 1
            sumo.route.add(rid, list(route.edges))
            sumo.vehicle.add(vid, rid, departPos="random_free", departSpeed="max", departLane="best")

    def close(self) -> None:
        self.sumo.close()


def time_sumo(case: Case, steps: int, seed: int, workdir: str) -> tuple[float, float]:
    """(steps/s, mean running vehicles) of ``libsumo.simulationStep`` on the grid."""
    sim = SumoGrid(case.vehicles, seed, workdir)
    total, count = 0.0, 0
    try:
        for _ in range(steps):
            t = time.perf_counter()
            sim.sumo.simulationStep()
            total += time.perf_counter() - t
            count += sim.sumo.vehicle.getIDCount()
            sim.top_up()
    finally:
        sim.close()
    return steps / total, count / steps


def main(args: Args) -> int:
    if not args.cases:
        raise ValueError("--cases needs at least one SCENARIO:VEHICLES")
    cases = [Case(c.split(":")[0], int(c.split(":")[1])) for c in args.cases]
    try:
        import libsumo  # noqa: F401
        sumo_ok = args.sumo
    except ImportError:
        sumo_ok = False
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"load {os.getloadavg()[0]:.2f}; dt {DT} s; {args.steps} timed steps x {args.repeats} repeats")
    t = time.perf_counter()
    time_core(Case(cases[0].scenario, 4), 2, args.seed)  # compile (or load) the kernels
    print(f"kernel compile/load: {time.perf_counter() - t:.1f} s")
    rows = []
    with tempfile.TemporaryDirectory() as workdir:
        for case in cases:
            res: dict[str, list[tuple[float, float]]] = {"world": [], "core": [], "sumo": []}
            for r in range(args.repeats):
                seed = args.seed + 1000 * r
                res["world"].append(time_world(case, args.steps, seed))
                res["core"].append(time_core(case, args.steps, seed))
                if sumo_ok:
                    res["sumo"].append(time_sumo(case, args.steps, seed, workdir))
            med = {k: (float(np.median([x[0] for x in v])), float(np.mean([x[1] for x in v])))
                   for k, v in res.items() if v}
            rows.append((case, med))
    print()
    print("| scenario | N | world steps/s (veh) | core steps/s (veh) | SUMO grid steps/s (veh) | core / world | core / SUMO |")
    print("|---|---|---|---|---|---|---|")
    for case, med in rows:
        w, c = med["world"], med["core"]
        s = med.get("sumo")
        sumo_txt = f"{s[0]:,.0f} ({s[1]:.0f})" if s else "n/a"
        ratio = f"{c[0] / s[0]:.2f}" if s else "n/a"
        print(f"| {case.scenario} | {case.vehicles} | {w[0]:,.0f} ({w[1]:.0f}) | {c[0]:,.0f} ({c[1]:.0f}) | {sumo_txt} "
              f"| {c[0] / w[0]:.1f} | {ratio} |")
    print(f"\nload {os.getloadavg()[0]:.2f}; (veh): mean vehicles on the road during the timed steps")
    env_cases = [Case(c.split(":")[0], int(c.split(":")[1])) for c in args.env_cases]
    if env_cases:
        env_rows = []
        for case in env_cases:
            res: dict[str, list[EnvTiming]] = {"python": [], "compiled": []}
            for r in range(args.repeats):
                for backend in res:
                    res[backend].append(time_env(case, backend, args.steps, args.seed + 1000 * r))
            env_rows.append((case, {b: EnvTiming(*(float(np.median([getattr(x, f) for x in v]))
                                                   for f in EnvTiming.__dataclass_fields__)) for b, v in res.items()}))
        print()
        print("| scenario | N | python env steps/s (sim s/s) | compiled env steps/s (sim s/s) | compiled / python "
              "| World.advance python / compiled [ms] | of which core / sync [ms] | veh |")
        print("|---|---|---|---|---|---|---|---|")
        for case, med in env_rows:
            p, c = med["python"], med["compiled"]
            print(f"| {case.scenario} | {case.vehicles} | {p.steps_per_s:,.1f} ({p.sim_s_per_s:.1f}) "
                  f"| {c.steps_per_s:,.1f} ({c.sim_s_per_s:.1f}) | {c.steps_per_s / p.steps_per_s:.2f} "
                  f"| {p.advance_ms:.2f} / {c.advance_ms:.2f} | {c.core_ms:.2f} / {c.sync_ms:.2f} | {c.vehicles:.0f} |")
        print(f"\nload at the end {os.getloadavg()[0]:.2f}; env steps: RiftParallelEnv.step calls (a step may "
              "advance the world several times to reach the next CBV); sim s/s: simulated seconds per wall second")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(parse_args()))
