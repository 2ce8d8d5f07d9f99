"""Record demonstrations of the rule-based drivers for imitation pre-training (SPEC section 11).

Usage::

    python examples/collect_demos.py --episodes 60 --seed 0 --output outputs/demos.npz

Each sample: a vehicle-centric observation (as a CBV would see it) and the vehicle's realised next 8 s.
Seeded and reproducible; the episode index of every sample allows a train/validation split by episode.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import tyro

from rift_agents.demos import DemoConfig, collect, save


@dataclass(frozen=True)
class Args:
    episodes: int = 60
    """scenarios to run (scenario i uses seed + i)"""
    seed: int = 0
    """seed of the first scenario and of the vehicle sampling"""
    record_every: int = 5
    """steps between recordings"""
    per_step: int = 4
    """vehicles observed per recording"""
    output: str = "outputs/demos.npz"
    """where to write the compressed samples"""


def main(args: Args) -> dict:
    start = time.time()
    samples = collect(DemoConfig(episodes=args.episodes, seed=args.seed, record_every=args.record_every,
                                 per_step=args.per_step))
    path = Path(args.output)
    path.parent.mkdir(parents=True, exist_ok=True)
    save(samples, path)
    n = len(samples["episode"])
    print(f"wrote {n} samples from {args.episodes} episodes to {path} ({path.stat().st_size / 1e6:.1f} MB, "
          f"{time.time() - start:.0f} s)")
    return {"samples": n, "path": str(path)}


if __name__ == "__main__":
    main(tyro.cli(Args))
