"""Fingerprint of closed-loop episodes, to show that a refactoring leaves them unchanged.

Usage::

    python benchmarks/episode_fingerprint.py record before.json      # before the change
    python benchmarks/episode_fingerprint.py record after.json       # after it
    python benchmarks/episode_fingerprint.py compare before.json after.json

``record`` runs, for every registered scenario, both traffic backends (``traffic_backend="python"``
and ``"compiled"``), seeds ``--seeds`` and two CBV policies (the reference-line follower on the
candidate actions, and its continuous action), each for ``--cycles`` env steps, and stores for every
step the state of every vehicle (id, x, y, heading, speed, crashed, role), the rewards, the
termination flags and the step's collisions, then the episode's recorded metrics
(:class:`rift_env.metrics.MetricsRecorder`) and one forward simulation of the first CBV's candidates
(states, collisions, returns) of nine variants of its plan at its first step. Floats are stored exactly (``float.hex``).

``compare`` prints, per episode, whether it is bit-identical, else the first step and vehicle that
differ and the largest absolute difference of any float; exit status 1 when anything differs.
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys
from dataclasses import dataclass
from typing import Annotated, Any

import numpy as np
import tyro

import rift_env
from rift_env.metrics import MetricsRecorder
from rift_env.scenario import SCENARIOS

BACKENDS = ("python", "compiled")
POLICIES = ("follower", "continuous")


@dataclass(frozen=True)
class Record:
    """Run the episodes of every scenario, backend, seed and policy and write their fingerprint."""

    path: tyro.conf.Positional[str]
    """the JSON file to write"""
    seeds: tuple[int, ...] = (0, 1)
    """the episodes' seeds"""
    cycles: int = 60
    """env steps of each episode (max_cycles)"""


@dataclass(frozen=True)
class Compare:
    """Compare two fingerprints episode by episode; exit status 1 when anything differs."""

    a: tyro.conf.Positional[str]
    """the first fingerprint (e.g. before the change)"""
    b: tyro.conf.Positional[str]
    """the second fingerprint (e.g. after it)"""


@dataclass(frozen=True)
class Args:
    """Fingerprint of closed-loop episodes, to show that a refactoring leaves them unchanged."""

    command: Annotated[Record, tyro.conf.subcommand("record")] | Annotated[Compare, tyro.conf.subcommand("compare")]
    """record a fingerprint, or compare two"""


def parse_args(argv: list[str] | None = None) -> Args:
    """Command-line arguments from the fields of :class:`Args` and its subcommands (their docstrings are the
    help): ``record PATH [--seeds ...] [--cycles N]`` or ``compare A B``."""
    return tyro.cli(Args, args=argv, config=(tyro.conf.OmitSubcommandPrefixes,
                                             tyro.conf.PositionalMetavarFromFieldName))


def _plain(x: Any) -> Any:
    """JSON-ready value with floats as exact hex strings."""
    if isinstance(x, dict):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    if isinstance(x, np.ndarray):
        return _plain(x.tolist())
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        return "f:" + float(x).hex()
    return x


def episode(scenario: str, backend: str, seed: int, policy_kind: str, cycles: int) -> dict:
    """The fingerprint of one episode (see the module docstring)."""
    options = {"action_type": "continuous"} if policy_kind == "continuous" else {}
    policy = rift_env.ReferenceLineFollower(**options)
    env = rift_env.parallel_env(scenario=scenario, traffic_backend=backend, max_cycles=cycles, **options)
    recorder = MetricsRecorder()
    recorder.attach(env.sim)
    obs, _ = env.reset(seed=seed)
    world = env.sim.world
    forward = None
    steps = []
    while env.agents:
        if forward is None and policy_kind == "follower":
            agent = env.agents[0]
            base = np.asarray(policy(obs[agent]), dtype=np.float64)  # the follower's plan, (T, C)
            scale = np.linspace(0.0, 2.0, 9)[:, None, None]  # slower / faster along it, and steering off it
            cands = np.repeat(base[None], 9, axis=0)
            cands[..., 0] *= scale[..., 0]
            cands[..., 1] += (scale[..., 0] - 1.0) * np.linspace(0.0, 8.0, base.shape[0])
            res = env.forward_simulate(agent, cands, horizon=40)
            forward = {"states": res.states, "collision": res.collision, "returns": res.returns}
        obs, rewards, terms, truncs, _ = env.step({a: policy(obs[a]) for a in env.agents})
        vehicles = [(v.vehicle_id, float(v.position[0]), float(v.position[1]), float(v.heading), float(v.speed),
                     bool(v.crashed), str(v.role)) for v in world.road.vehicles]
        steps.append({"vehicles": vehicles, "rewards": rewards, "terms": terms, "truncs": truncs})
    if not recorder.episodes:
        recorder.end_episode(env.sim)
    records = [{f.name: getattr(r, f.name) for f in dataclasses.fields(r)} for r in recorder.episodes]
    return _plain({"steps": steps, "records": records, "forward": forward,
                   "end": [world.step_count, world.scenario_over, world.end_reason], "cbvs": sorted(world.ever_cbv)})


def record(path: str, seeds: tuple[int, ...] | list[int], cycles: int) -> None:
    out = {}
    for scenario in sorted(SCENARIOS):
        for backend in BACKENDS:
            for seed in seeds:
                for kind in POLICIES:
                    key = f"{scenario}/{backend}/seed{seed}/{kind}"
                    out[key] = episode(scenario, backend, seed, kind, cycles)
                    print(key, len(out[key]["steps"]), "steps", flush=True)
    with open(path, "w") as fh:
        json.dump(out, fh)


def _diff(a: Any, b: Any, where: str, found: list[str]) -> float:
    """Largest absolute float difference between ``a`` and ``b``; structural differences go to ``found``."""
    if isinstance(a, str) and isinstance(b, str) and a.startswith("f:") and b.startswith("f:"):
        x, y = float.fromhex(a[2:]), float.fromhex(b[2:])
        if x == y or (math.isnan(x) and math.isnan(y)):
            return 0.0
        if not found:
            found.append(where)
        return abs(x - y) if math.isfinite(x - y) else math.inf
    if isinstance(a, dict) and isinstance(b, dict) and list(a) == list(b):
        return max((_diff(a[k], b[k], f"{where}/{k}", found) for k in a), default=0.0)
    if isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        return max((_diff(x, y, f"{where}[{k}]", found) for k, (x, y) in enumerate(zip(a, b, strict=True))), default=0.0)
    if a != b:
        found.append(f"{where} (structure: {str(a)[:80]} != {str(b)[:80]})")
        return math.inf
    return 0.0


def compare(path_a: str, path_b: str) -> int:
    with open(path_a) as fh:
        a = json.load(fh)
    with open(path_b) as fh:
        b = json.load(fh)
    changed = 0
    for key in a:
        if key not in b:
            print(f"{key}: missing in {path_b}")
            changed += 1
            continue
        found: list[str] = []
        worst = _diff(a[key], b[key], key, found)
        if found:
            changed += 1
            print(f"{key}: differs first at {found[0]}; max |diff| {worst:.3g}")
        else:
            print(f"{key}: identical")
    print(f"{len(a) - changed} of {len(a)} episodes identical")
    return 1 if changed else 0


def main(args: Args) -> int:
    """Run the subcommand; the exit status (``compare``: 1 when anything differs)."""
    command = args.command
    if isinstance(command, Record):
        if not command.seeds:
            raise ValueError("--seeds needs at least one seed")
        record(command.path, command.seeds, command.cycles)
        return 0
    return compare(command.a, command.b)


if __name__ == "__main__":
    sys.exit(main(parse_args()))
