"""Evaluate a CBV policy: the metrics of SPEC section 13 over seeded RIFT Intersection episodes.

Episode ``i`` runs ``rift_env.parallel_env(...)`` from seed ``seed_offset + i`` (by default from
1_000_000, disjoint from training seeds, which start at 0) with every CBV driven by the chosen policy
and the rule-based AV as the system under test. A :class:`rift_env.metrics.MetricsRecorder` is
attached to the env's simulation, so it records every simulation step, also those the env advances
on its own; the table gives the mean and, where it makes sense, the standard deviation of each metric.

Policies (``--policy``):

* ``follow``: :class:`rift_env.ReferenceLineFollower` (IDM speed along the first reference line);
* ``rule``: the CBVs' rule-based driver. The env hands every CBV to the agent and its actions
  (there is no option to leave a CBV to its IDM/MOBIL driver and the junction's yielding), so this
  is :class:`rift_env.ReferenceLineFollower` as well until the env offers it;
* ``module:attr``: any importable callable from a CBV's observation to its action (a class is
  instantiated without arguments), e.g. ``rift_env.policies:ReferenceLineFollower``.

Usage::

    python examples/evaluate.py --episodes 10 --policy follow
    python examples/evaluate.py --policy mypkg.policies:MyPolicy --max-cbvs 3 --output outputs/eval.json
"""

from __future__ import annotations

import dataclasses
import importlib
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import tyro

import rift_env
from rift_env.io import atomic_write_json
from rift_env.metrics import (
    METRIC_DESCRIPTIONS,
    METRIC_KEYS,
    METRIC_UNITS,
    MetricsRecorder,
    Summary,
    describe,
)

BUILTIN_POLICIES = ("rule", "follow")


@dataclass(frozen=True)
class Args:
    episodes: int = 10
    """number of evaluation episodes"""
    seed_offset: int = 1_000_000
    """episode ``i`` runs from seed ``seed_offset + i`` (keep it disjoint from the training seeds)"""
    policy: str = "follow"
    """CBV policy: "rule", "follow", or an importable callable "module:attr" (observation -> action)"""
    max_cbvs: int = 2
    """at most this many CBVs at a time (2 for evaluation in the paper)"""
    style: str = "normal"
    """reward style of the env, "normal" or "aggressive" (it changes the CBVs' rewards, not the metrics)"""
    metrics_seed: int = 0
    """seed of the subsamples of S-SW, S-WD and A-SW"""
    output: str | None = None
    """optional JSON path for the metrics (mean, std, count) and the per-episode results"""
    quiet: bool = False
    """do not print the per-episode lines and the table"""


def parse_args(argv: list[str] | None = None) -> Args:
    """Command-line arguments from the fields of :class:`Args` (their docstrings are the help)."""
    return tyro.cli(Args, args=argv)


def load_policy(name: str) -> Callable[[dict], Any]:
    """The CBV policy named by ``--policy`` (see the module docstring)."""
    if name in BUILTIN_POLICIES:
        return rift_env.ReferenceLineFollower()
    module_name, sep, attr = name.partition(":")
    if not sep or not module_name or not attr:
        raise ValueError(f"--policy must be one of {list(BUILTIN_POLICIES)} or 'module:attr', got {name!r}")
    try:
        target = importlib.import_module(module_name)
    except ImportError as exc:
        raise ValueError(f"--policy {name!r}: cannot import module {module_name!r}: {exc}") from None
    for part in attr.split("."):
        if not hasattr(target, part):
            raise ValueError(f"--policy {name!r}: {module_name!r} has no attribute {attr!r}")
        target = getattr(target, part)
    policy = target() if isinstance(target, type) else target
    if not callable(policy):
        raise ValueError(f"--policy {name!r} is not callable")
    return policy


def _fmt(x: float) -> str:
    return "nan" if not math.isfinite(x) else f"{x:.4g}" if abs(x) < 1e4 else f"{x:.0f}"


def format_table(summary: Summary) -> str:
    """The metrics as a plain-text table: metric, mean, std, samples, unit, description."""
    rows = [("metric", "mean", "std", "n", "unit", "definition")]
    for key in METRIC_KEYS:
        std = summary.std[key]
        rows.append((key, _fmt(summary.mean[key]), _fmt(std) if math.isfinite(std) else "-",
                     str(summary.count[key]), METRIC_UNITS[key] or "-", METRIC_DESCRIPTIONS[key]))
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(cell.rjust(w) if 0 < i < 4 else cell.ljust(w) for i, (cell, w) in
                       enumerate(zip(row, widths, strict=True))).rstrip() for row in rows]
    lines.insert(1, "-" * max(len(line) for line in lines))
    return "\n".join(lines)


def _json_floats(values: dict[str, float]) -> dict[str, float | None]:
    return {k: (v if math.isfinite(v) else None) for k, v in values.items()}


def main(args: Args) -> dict[str, float]:
    """Run the evaluation; returns the metrics (the keys of :data:`rift_env.metrics.METRIC_KEYS`)."""
    if args.episodes < 1:
        raise ValueError(f"--episodes must be >= 1, got {args.episodes}")
    policy = load_policy(args.policy)
    env = rift_env.parallel_env(max_cbvs=args.max_cbvs, reward_style=args.style)
    recorder = MetricsRecorder()
    detach = recorder.attach(env.sim)
    start = time.time()
    episodes = []
    releases: dict[str, int] = {}  # how CBVs left: route_end (completed), collision, lost, truncated
    try:
        for i in range(args.episodes):
            seed = args.seed_offset + i
            obs, _ = env.reset(seed=seed)
            steps = 0
            while env.agents:
                obs, _, terms, truncs, infos = env.step({agent: policy(obs[agent]) for agent in env.agents})
                steps += 1
                for agent in terms:
                    if terms[agent] or truncs[agent]:
                        reason = infos[agent].get("release_reason", "truncated")
                        releases[reason] = releases.get(reason, 0) + 1
            record = recorder.episodes[-1]
            episode = {"seed": seed, "env_steps": steps, "sim_steps": env.sim.world.step_count,
                       "end_reason": record.end_reason, "cbvs": len(env.sim.world.ever_cbv),
                       "cbv_samples": record.num_samples, "cbv_collisions": record.cbv_collisions,
                       "route_completion": record.route_completion, "driving_score": record.driving_score,
                       "blocked": record.blocked}
            episodes.append(episode)
            if not args.quiet:
                print(f"seed {seed}: {episode['sim_steps']} steps, end {record.end_reason}, "
                      f"{episode['cbvs']} CBVs ({record.num_samples} samples, {record.cbv_collisions} collisions), "
                      f"route {record.route_completion:.1f} %, DS {record.driving_score:.1f}")
    finally:
        detach()
        env.close()
    if len(recorder.episodes) != args.episodes:
        raise RuntimeError(f"recorded {len(recorder.episodes)} episodes for {args.episodes} run")
    summary = describe(recorder, np.random.default_rng(args.metrics_seed))
    if not args.quiet:
        print(f"\n{args.episodes} episodes, policy {args.policy!r}, max_cbvs {args.max_cbvs}, "
              f"seeds {args.seed_offset}..{args.seed_offset + args.episodes - 1} ({time.time() - start:.1f} s wall)")
        print(format_table(summary))
        total = sum(releases.values())
        print(f"CBVs: {total}; " + ", ".join(f"{k} {v} ({100 * v / max(total, 1):.1f} %)"
                                             for k, v in sorted(releases.items())))
    if args.output is not None:
        path = Path(args.output)
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_json(path, {"args": dataclasses.asdict(args), "mean": _json_floats(summary.mean),
                                 "std": _json_floats(summary.std),
                                 "count": summary.count, "cbv_releases": releases, "episodes": episodes},
                          indent=2)
    return summary.mean


if __name__ == "__main__":
    main(parse_args())
