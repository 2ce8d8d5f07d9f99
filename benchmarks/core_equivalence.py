"""Traffic statistics of the two traffic backends over many seeds: does the compiled core drive the same
traffic as the Python world?

For every registered scenario and seeds ``--seed .. --seed + --seeds - 1``, one whole episode of
``rift_env.parallel_env(scenario=NAME, traffic_backend=B)`` for ``B`` = ``"python"`` and ``"compiled"``,
the CBVs driven by :class:`rift_env.ReferenceLineFollower` at the scenario's cruise speed (the planner-free
policy of ``examples/evaluate.py --policy follow``), every world step observed (reset warm-up and
fast-forwards included, :meth:`rift_env.envs.core.RiftSimulation.add_observer`). Per episode:

* ``mean_speed`` [m/s]: the mean speed over the background vehicles' (BVs') steps;
* ``flow`` [veh/min]: vehicles that left the road at an exit per simulated minute;
* ``lane_changes_per_km``: BV lane changes (the lane index moved to another lane of the same road) per km
  the BVs drove;
* ``bv_collisions_per_km``: BVs that crashed per km the BVs drove;
* ``cbv_selections_per_min``: vehicles selected as CBVs per simulated minute;
* ``duration_s``: the episode's simulated seconds.

Prints per scenario and statistic the mean and the seed-to-seed standard deviation on each backend, the
mean of the paired (same seed) differences compiled - python with its 95 % interval (t distribution),
and whether the difference of the means lies within the seed-to-seed spread; writes everything, the
per-episode values included, to ``--output`` as JSON.

    .venv/bin/python benchmarks/core_equivalence.py --seeds 50 --output docs/data/core_equivalence.json
"""

from __future__ import annotations

import dataclasses
import math
import os
import platform
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import tyro
from scipy import stats

from rift_env.scenario import SCENARIOS

BACKENDS = ("python", "compiled")
STATISTICS = ("mean_speed", "flow", "lane_changes_per_km", "bv_collisions_per_km", "cbv_selections_per_min",
              "duration_s")


@dataclass(frozen=True)
class Args:
    """Traffic statistics of the two traffic backends over many seeds: does the compiled core drive the same
    traffic as the Python world?"""

    seeds: int = 50
    """episodes per scenario and backend"""
    seed: int = 3_000_000
    """first seed"""
    scenarios: tuple[str, ...] = tuple(SCENARIOS)
    """the scenarios (default: every registered one)"""
    output: str | None = None
    """JSON file for the table and the per-episode values"""


def parse_args(argv: list[str] | None = None) -> Args:
    """Command-line arguments from the fields of :class:`Args` (their docstrings are the help)."""
    return tyro.cli(Args, args=argv)


def command_line(args: Args) -> str:
    """The command that reproduces ``args``, every flag spelled out (whatever the defaults become)."""
    words = ["benchmarks/core_equivalence.py"]
    for field in dataclasses.fields(Args):
        value = getattr(args, field.name)
        if value is not None:
            words += [f"--{field.name.replace('_', '-')}", *map(str, value if isinstance(value, tuple) else (value,))]
    return " ".join(words)


class TrafficTally:
    """An observer of every world step that counts the statistics of the module docstring."""

    def __init__(self) -> None:
        self.on_world_reset(None)

    def on_world_reset(self, sim) -> None:
        self.speed_sum = self.bv_steps = self.metres = 0.0
        self.lane_changes = self.crashes = self.selections = self.exits = 0
        self.lanes: dict[int, tuple] = {}
        self.crashed: set[int] = set()
        self.present: set[int] = set()
        self.steps = 0

    def on_advance(self, sim, events=None) -> None:
        world, dt = sim.world, sim.config.episode.dt
        self.steps += 1
        now = set()
        for v in world.road.vehicles:
            vid = v.vehicle_id
            now.add(vid)
            if v.role != "bv":
                continue
            self.speed_sum += v.speed
            self.bv_steps += 1
            self.metres += v.speed * dt
            lane = v.lane_index
            before = self.lanes.get(vid)
            if before is not None and before[:2] == lane[:2] and before[2] != lane[2]:
                self.lane_changes += 1
            self.lanes[vid] = lane
            if v.crashed and vid not in self.crashed:
                self.crashed.add(vid)
                self.crashes += 1
        gone = self.present - now
        self.exits += len(gone - self.crashed)  # crashed vehicles are removed, not leaving at an exit
        self.present = now
        if events is not None:
            self.selections += len(events.new_cbvs)

    def episode(self) -> dict[str, float]:
        minutes = self.steps * 0.1 / 60.0
        km = max(self.metres / 1000.0, 1e-9)
        return {"mean_speed": self.speed_sum / max(self.bv_steps, 1), "flow": self.exits / minutes,
                "lane_changes_per_km": self.lane_changes / km, "bv_collisions_per_km": self.crashes / km,
                "cbv_selections_per_min": self.selections / minutes, "duration_s": self.steps * 0.1}


def run_episode(scenario: str, backend: str, seed: int) -> dict[str, float]:
    """One whole episode's statistics (see the module docstring)."""
    import rift_env
    from rift_env.scenario import build_scenario, default_config

    cruise = build_scenario(scenario, default_config(scenario)).cruise_speed
    env = rift_env.parallel_env(scenario=scenario, traffic_backend=backend)
    tally = TrafficTally()
    env.sim.add_observer(tally)
    policy = rift_env.ReferenceLineFollower(target_speed=cruise)
    obs, _ = env.reset(seed=seed)
    while env.agents:
        obs, *_ = env.step({a: policy(obs[a]) for a in env.agents})
    return tally.episode()


def summarise(python: list[float], compiled: list[float]) -> dict[str, float | bool]:
    """Means, seed-to-seed standard deviations, the paired difference and its 95 % t interval."""
    a, b = np.asarray(python, dtype=float), np.asarray(compiled, dtype=float)
    diff = b - a
    n = diff.size
    half = float(stats.t.ppf(0.975, n - 1) * diff.std(ddof=1) / math.sqrt(n)) if n > 1 else float("nan")
    spread = float(max(a.std(ddof=1), b.std(ddof=1))) if n > 1 else float("nan")
    return {"python_mean": float(a.mean()), "python_std": float(a.std(ddof=1)) if n > 1 else float("nan"),
            "compiled_mean": float(b.mean()), "compiled_std": float(b.std(ddof=1)) if n > 1 else float("nan"),
            "paired_difference": float(diff.mean()), "ci_low": float(diff.mean()) - half,
            "ci_high": float(diff.mean()) + half, "identical_episodes": int(np.sum(diff == 0.0)),
            "within_spread": bool(abs(float(diff.mean())) <= spread)}


def main(args: Args) -> int:
    if not args.scenarios:
        raise ValueError("--scenarios needs at least one scenario")
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, load "
          f"{os.getloadavg()[0]:.2f}; {args.seeds} seeds per scenario from {args.seed}", flush=True)
    start = time.time()
    episodes: dict[str, dict[str, list[dict[str, float]]]] = {}
    for scenario in args.scenarios:
        episodes[scenario] = {b: [] for b in BACKENDS}
        for seed in range(args.seed, args.seed + args.seeds):
            for backend in BACKENDS:
                episodes[scenario][backend].append(run_episode(scenario, backend, seed))
        print(f"{scenario}: {args.seeds} seeds done ({time.time() - start:.0f} s)", flush=True)
    table = {s: {k: summarise([e[k] for e in per["python"]], [e[k] for e in per["compiled"]]) for k in STATISTICS}
             for s, per in episodes.items()}
    print()
    print("| scenario | statistic | python mean (std) | compiled mean (std) | paired difference [95 % CI] "
          "| identical episodes | within the spread |")
    print("|---|---|---|---|---|---|---|")
    for scenario, rows in table.items():
        for key, r in rows.items():
            print(f"| {scenario} | {key} | {r['python_mean']:.4g} ({r['python_std']:.3g}) | {r['compiled_mean']:.4g} "
                  f"({r['compiled_std']:.3g}) | {r['paired_difference']:+.3g} [{r['ci_low']:+.3g}, {r['ci_high']:+.3g}] "
                  f"| {r['identical_episodes']} of {args.seeds} | {'yes' if r['within_spread'] else 'no'} |")
    wall = time.time() - start
    print(f"\n{wall:.0f} s; load at the end {os.getloadavg()[0]:.2f}")
    if args.output:
        from rift_env.io import atomic_write_json

        atomic_write_json(Path(args.output), {"command": command_line(args),
                                              "seeds": args.seeds, "first_seed": args.seed, "wall_s": wall,
                                              "table": table, "episodes": episodes}, indent=1)
    return 0 if all(r["within_spread"] for rows in table.values() for r in rows.values()) else 1


if __name__ == "__main__":
    sys.exit(main(parse_args()))
