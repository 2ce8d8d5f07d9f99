"""Gymnasium step and reset of ``RIFT-Intersection-v0`` against highway-env's ``intersection-v0`` and,
optionally, against an earlier checkout of this project, in one run.

For each repeat, interleaved so that machine load hits the columns alike:

* **RIFT step**: ``gymnasium.make("RIFT-Intersection-v0", num_vehicles=20, action_type="continuous",
  traffic_backend=B)`` for ``B`` = ``"python"`` and ``"compiled"``, actions from the seeded action space
  (``action_space.sample()``), ``--steps`` timed ``env.step`` calls, resets between episodes untimed.
  Simulated seconds are world steps x ``dt`` (a step may fast-forward to the next CBV).
* **RIFT AV view** (``--av-view``, on by default): ``gymnasium.make("RIFT-Intersection-AV-v0",
  num_vehicles=20, action_type="candidates", traffic_backend="compiled")``, the learner driving the AV
  with the lattice's discrete meta action (as highway-env's ego), CBVs by the rule-based follower.
* **RIFT reset**: the median of ``--resets`` timed ``env.reset(seed=s)`` calls (build the scenario and
  advance it to the first CBV), after one untimed reset.
* **gym.make**: the median of 10 timed ``gym.make`` calls of each env, after one untimed call (which
  builds what a process builds once per road network).
* **highway-env**: ``gymnasium.make("intersection-v0")`` with its default configuration (1 decision
  per simulated second, 15 Hz simulation, its own traffic), seeded action-space samples, the same
  counts; simulated seconds are steps / ``policy_frequency``.
* **baseline** (``--baseline-tree PATH``): the RIFT columns again with the project's packages imported
  from ``PATH/packages`` (e.g. a ``git worktree`` of an earlier commit), in a subprocess of this script.

Prints one markdown table (medians over the repeats) and the ratios: RIFT / highway-env in simulated
seconds per wall second, and this tree / baseline for steps and resets.

    .venv/bin/python benchmarks/bench_gym.py
    git worktree add /tmp/before <commit> && .venv/bin/python benchmarks/bench_gym.py --baseline-tree /tmp/before
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import tyro

BACKENDS = ("python", "compiled")
AV_VIEW = "AV view"
"""The column of ``RIFT-Intersection-AV-v0`` (the learner drives the AV), compiled traffic."""


@dataclass(frozen=True)
class Args:
    """Gymnasium step and reset of ``RIFT-Intersection-v0`` against highway-env's ``intersection-v0`` and,
    optionally, against an earlier checkout of this project, in one run."""

    steps: int = 500
    """timed env steps per run"""
    resets: int = 20
    """timed resets per run"""
    repeats: int = 3
    """runs of every column, interleaved; the medians are reported"""
    seed: int = 0
    """seed of the first repeat (repeat r uses seed + 1000 r)"""
    baseline_tree: str | None = None
    """a checkout whose packages/ are the baseline"""
    av_view: bool = True
    """also time the AV-training view, ``RIFT-Intersection-AV-v0`` with the ``candidates`` action (compiled
    traffic): the learner drives the AV, as in highway-env's intersection-v0"""
    worker: Literal["python", "compiled", "AV view"] | None = None
    """internal: run as a baseline subprocess on this backend and print one JSON line"""


def parse_args(argv: list[str] | None = None) -> Args:
    """Command-line arguments from the fields of :class:`Args` (their docstrings are the help)."""
    return tyro.cli(Args, args=argv)


def time_gym_env(env, steps: int, resets: int, seed: int, simulated_s) -> dict[str, float]:
    """Steps/s and simulated s per wall s of ``steps`` timed ``env.step`` calls on seeded action-space
    samples (resets between episodes untimed), then the median of ``resets`` timed resets [ms];
    ``simulated_s()`` is the simulated time so far [s]."""
    env.action_space.seed(seed)
    env.reset(seed=seed)
    total, done, simulated, episode = 0.0, 0, 0.0, seed
    while done < steps:
        action = env.action_space.sample()
        before = simulated_s()
        t = time.perf_counter()
        _, _, terminated, truncated, _ = env.step(action)
        total += time.perf_counter() - t
        done += 1
        simulated += simulated_s() - before
        if terminated or truncated:
            episode += 1
            env.reset(seed=episode)
    times = []
    for k in range(resets):
        t = time.perf_counter()
        env.reset(seed=seed + 10_000 + k)
        times.append(time.perf_counter() - t)
    env.close()
    return {"steps_per_s": done / total, "sim_s_per_s": simulated / total, "reset_ms": 1e3 * float(np.median(times))}


def time_make(make, count: int = 10) -> float:
    """The median of ``count`` timed ``make()`` calls [ms], after one untimed call (which builds what a
    process builds once per road network)."""
    make().close()
    times = []
    for _ in range(count):
        t = time.perf_counter()
        env = make()
        times.append(time.perf_counter() - t)
        env.close()
    return 1e3 * float(np.median(times))


def time_rift(backend: str, steps: int, resets: int, seed: int) -> dict[str, float]:
    """:func:`time_gym_env` of the RIFT Gymnasium env on ``backend`` (or of the AV view, ``AV_VIEW``;
    simulated time: world steps x dt), and the median time of its ``gym.make`` (``make_ms``)."""
    import gymnasium as gym

    import rift_env  # noqa: F401  (registers the envs)

    def make():
        if backend == AV_VIEW:
            return gym.make("RIFT-Intersection-AV-v0", num_vehicles=20, action_type="candidates",
                            traffic_backend="compiled")
        return gym.make("RIFT-Intersection-v0", num_vehicles=20, action_type="continuous", traffic_backend=backend)

    made = time_make(make)
    env = make()
    sim = env.unwrapped.sim
    return {**time_gym_env(env, steps, resets, seed, lambda: sim.world.step_count * sim.config.episode.dt),
            "make_ms": made}


def time_highway_env(steps: int, resets: int, seed: int) -> dict[str, float]:
    """The same figures for highway-env's ``intersection-v0`` in its default configuration (simulated
    time: its ``time``, which a decision advances by ``1 / policy_frequency`` s)."""
    import warnings

    import gymnasium as gym
    import highway_env  # noqa: F401

    def make():
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return gym.make("intersection-v0")

    made = time_make(make)
    env = make()
    return {**time_gym_env(env, steps, resets, seed, lambda: env.unwrapped.time), "make_ms": made}


def _baseline(tree: str, backend: str, steps: int, resets: int, seed: int) -> dict[str, float]:
    """:func:`time_rift` run in a subprocess with ``tree``'s packages first on the path."""
    env = {**os.environ, "PYTHONPATH": str(Path(tree) / "packages")}
    out = subprocess.run([sys.executable, __file__, "--worker", backend, "--steps", str(steps), "--resets",
                          str(resets), "--seed", str(seed)], env=env, cwd=tree, check=True, capture_output=True,
                         text=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(args: Args) -> int:
    if args.worker is not None:  # a baseline subprocess: one JSON line, after loading the kernels untimed
        time_rift(args.worker, 5, 1, args.seed)
        print(json.dumps(time_rift(args.worker, args.steps, args.resets, args.seed)))
        return 0
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"load {os.getloadavg()[0]:.2f}; {args.steps} timed steps and {args.resets} resets x {args.repeats} repeats")
    time_rift("compiled", 5, 1, args.seed)  # compile or load the kernels outside the timings
    columns: dict[str, list[dict[str, float]]] = {"highway-env": []}
    kinds = (*BACKENDS, AV_VIEW) if args.av_view else BACKENDS
    for backend in kinds:
        columns[f"RIFT {backend}"] = []
        if args.baseline_tree:
            columns[f"baseline {backend}"] = []
    for r in range(args.repeats):
        seed = args.seed + 1000 * r
        columns["highway-env"].append(time_highway_env(args.steps, args.resets, seed))
        for backend in kinds:
            columns[f"RIFT {backend}"].append(time_rift(backend, args.steps, args.resets, seed))
            if args.baseline_tree:
                columns[f"baseline {backend}"].append(_baseline(args.baseline_tree, backend, args.steps,
                                                                args.resets, seed))
    med = {name: {k: float(np.median([run[k] for run in runs])) for k in runs[0]} for name, runs in columns.items()}
    hw = med["highway-env"]["sim_s_per_s"]
    print()
    print("| env | steps/s | simulated s per wall s | / highway-env | reset median [ms] | gym.make median [ms] |")
    print("|---|---:|---:|---:|---:|---:|")
    for name, m in med.items():
        print(f"| {name} | {m['steps_per_s']:,.1f} | {m['sim_s_per_s']:.1f} | {m['sim_s_per_s'] / hw:.2f} "
              f"| {m['reset_ms']:.1f} | {m.get('make_ms', float('nan')):.1f} |")
    if args.baseline_tree:
        print()
        print("| backend | step: this tree / baseline | reset: baseline / this tree | gym.make: baseline / this tree |")
        print("|---|---:|---:|---:|")
        for backend in kinds:
            now, base = med[f"RIFT {backend}"], med[f"baseline {backend}"]
            print(f"| {backend} | {now['sim_s_per_s'] / base['sim_s_per_s']:.2f} | {base['reset_ms'] / now['reset_ms']:.2f} "
                  f"| {base['make_ms'] / now['make_ms']:.2f} |")
    print(f"\nload at the end {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main(parse_args()))
