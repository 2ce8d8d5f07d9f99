"""Does RIFT's dual clip bind? One round of the bundled planner, updated with RIFT (dual clip c = 3) and
with RIFT without it (``rift-ppo-clip``) from the same start, at the default budget and at learning
rates and epoch counts that spread the ratios.

The dual clip only acts on a candidate with a negative advantage whose ratio exceeds ``c``; where that
never happens the two updates are bit-identical, and the "PPO-clip" ablation cannot differ from RIFT.
For each setting this prints the largest ratio, the round's clip fraction and dual-clip fraction
(mean and largest over minibatches) and whether the two final scoring heads are identical, and writes
the table as JSON (docs/data/dual_clip_probe.json is its output for the command below).

    python examples/dual_clip_probe.py --steps 512 --out docs/data/dual_clip_probe.json
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import torch
import tyro

from rift_agents import PlutoPolicy
from rift_agents.collection import CollectConfig, collect
from rift_agents.finetune import training_seeds
from rift_agents.methods import get_method
from rift_agents.planner.model import DEFAULT_PRETRAINED
from rift_agents.update import TrainConfig, trainable_parameters, update

SETTINGS = ((16, 1e-4), (16, 1e-3), (16, 1e-2), (64, 1e-2))
"""(epochs, learning rate): the default, then larger steps."""


@dataclass(frozen=True)
class Args:
    """Does RIFT's dual clip bind? One round of the bundled planner, updated with RIFT (dual clip c = 3) and
    with RIFT without it (``rift-ppo-clip``) from the same start."""

    steps: int = 512
    """CBV steps collected (one round)"""
    out: str | None = None
    """write the table as JSON here"""
    pretrained: str = DEFAULT_PRETRAINED
    """the bundled planner to probe ('scenarios' or 'intersection')"""


def parse_args(argv: list[str] | None = None) -> Args:
    """Command-line arguments from the fields of :class:`Args` (their docstrings are the help)."""
    return tyro.cli(Args, args=argv)


def _run(start: dict, data, method_name: str, epochs: int, lr: float, pretrained: str) -> tuple[dict, dict]:
    policy = PlutoPolicy.from_pretrained(pretrained)
    policy.load_state_dict(start)
    method = get_method(method_name)
    optimizer = torch.optim.AdamW(trainable_parameters(policy, method, None), lr=lr, weight_decay=1e-5)
    log = update(policy, data, optimizer, TrainConfig(epochs=epochs, lr=lr), method, 0, torch.Generator().manual_seed(0))
    return log, {k: v.clone() for k, v in policy.scorer.state_dict().items()}


def main(args: Args) -> None:
    torch.manual_seed(0)
    policy = PlutoPolicy.from_pretrained(args.pretrained)
    start = {k: v.clone() for k, v in policy.state_dict().items()}
    t0 = time.monotonic()
    data, _ = collect(policy, args.steps, training_seeds(0, 0), CollectConfig())
    print(f"collected {len(data)} CBV steps in {time.monotonic() - t0:.0f} s")
    rows = []
    for epochs, lr in SETTINGS:
        rift, rift_head = _run(start, data, "rift", epochs, lr, args.pretrained)
        plain, plain_head = _run(start, data, "rift-ppo-clip", epochs, lr, args.pretrained)
        identical = all(torch.equal(v, plain_head[k]) for k, v in rift_head.items())
        row = {"epochs": epochs, "lr": lr, "ratio_max": rift["ratio_max"], "clip_fraction": rift["clip_fraction"],
               "dual_clip_fraction": rift["dual_clip_fraction"],
               "dual_clip_fraction_max": rift["dual_clip_fraction_max"],
               "ppo_clip_ratio_max": plain["ratio_max"],
               "ppo_clip_would_bind_max": plain["dual_clip_fraction_max"],
               "identical_to_ppo_clip": identical}
        rows.append(row)
        print(f"epochs {epochs:3d} lr {lr:.0e}: ratio max {row['ratio_max']:.3f}, clip fraction "
              f"{row['clip_fraction']:.3f}, dual-clip fraction {row['dual_clip_fraction']:.2e} (max "
              f"{row['dual_clip_fraction_max']:.2e}); rift-ppo-clip ratio max {row['ppo_clip_ratio_max']:.3f}, "
              f"ratios above 3 with A < 0 {row['ppo_clip_would_bind_max']:.2e}; identical: {identical}")
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps({"command": f"python examples/dual_clip_probe.py --steps {args.steps} --pretrained {args.pretrained}",
                                              "cbv_steps": len(data), "rows": rows}, indent=1) + "\n")


if __name__ == "__main__":
    main(parse_args())
