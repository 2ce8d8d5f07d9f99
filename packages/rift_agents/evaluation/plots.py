"""Figures of evaluation runs (matplotlib, headless)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from rift_env.metrics import EpisodeRecord


def distribution_figure(groups: Mapping[str, Sequence[EpisodeRecord]], path: str | Path) -> None:
    """Density histograms of CBV speed and signed longitudinal acceleration, one line per group.

    Args:
        groups: label -> the episode records of one evaluation (groups without samples are skipped).
        path: the image file (its folder is created).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 3.8))
    for label, records in groups.items():
        if not records:
            continue
        speed = np.concatenate([r.speed for r in records])
        acc = np.concatenate([r.acceleration for r in records])
        axes[0].hist(speed, bins=40, range=(0, 20), density=True, histtype="step", label=label)
        axes[1].hist(acc, bins=40, range=(-6, 6), density=True, histtype="step", label=label)
    axes[0].set_xlabel("CBV speed [m/s]")
    axes[1].set_xlabel("CBV longitudinal acceleration [m/s²]")
    for ax in axes:
        ax.set_ylabel("density")
    axes[1].legend(fontsize=7, loc="upper right")
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
