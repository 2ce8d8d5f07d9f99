"""Record demonstrations of the rule-based drivers for imitation pre-training (SPEC section 11).

Usage::

    python examples/collect_demos.py --episodes 60 --seed 0 --output outputs/demos.npz
    python examples/collect_demos.py --scenarios merge highway --episodes 10 --output outputs/fast.npz

Each sample: a vehicle-centric observation (as a CBV would see it) and the vehicle's realised next 8 s,
with its scenario and that scenario's candidate top speed. Every scenario of ``--scenarios`` (default:
the five built-in ones) runs ``--episodes`` episodes scaled to its episode length (40 s: as given;
the Town's 150 s: 4/15 of it). Seeded and reproducible; the episode index of every sample allows a
train/validation split by episode.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import tyro

from rift_agents.imitation import DemoConfig, collect_demos, save_demos
from rift_agents.scenarios import BUILTIN_SCENARIOS


@dataclass(frozen=True)
class Args:
    episodes: int = 60
    """episodes per scenario of 40 s (episode i uses seed + i); longer scenarios run proportionally fewer"""
    seed: int = 0
    """seed of the first episode of every scenario and of the vehicle sampling"""
    scenarios: tuple[str, ...] = BUILTIN_SCENARIOS
    """scenarios to record (registered names or highway-env:ENV_ID)"""
    samples_per_scenario: int | None = None
    """instead of --episodes: run episodes of every scenario until it holds at least this many samples"""
    record_every: int = 5
    """steps between recordings"""
    per_step: int = 4
    """vehicles observed per recording"""
    demonstrators: str = "traffic"
    """whose driving is recorded: traffic (every vehicle, for the CBV planner) or av (the AV's rule-based
    planner alone, for a planner AV)"""
    output: str = "outputs/demos.npz"
    """where to write the compressed samples"""


def main(args: Args) -> dict:
    start = time.time()
    samples = collect_demos(DemoConfig(episodes=args.episodes, seed=args.seed, record_every=args.record_every,
                                 per_step=args.per_step, scenarios=tuple(args.scenarios),
                                 samples_per_scenario=args.samples_per_scenario, demonstrators=args.demonstrators))
    path = Path(args.output)
    path.parent.mkdir(parents=True, exist_ok=True)
    save_demos(samples, path)
    n = len(samples["episode"])
    per_scenario = {}
    for name in args.scenarios:
        mask = samples["scenario"] == name
        per_scenario[name] = {"samples": int(mask.sum()), "episodes": int(len(np.unique(samples["episode"][mask])))}
        print(f"  {name}: {per_scenario[name]['samples']} samples from {per_scenario[name]['episodes']} episodes")
    episodes = len(np.unique(samples["episode"]))
    print(f"wrote {n} samples from {episodes} episodes to {path} ({path.stat().st_size / 1e6:.1f} MB, "
          f"{time.time() - start:.0f} s)")
    return {"samples": n, "path": str(path), "per_scenario": per_scenario}


if __name__ == "__main__":
    main(tyro.cli(Args))
