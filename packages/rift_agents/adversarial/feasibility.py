"""The AV feasibility value ``V_h``: a small network fitted to the AV's discounted reachability value.

FREA pre-computes the AV's *largest feasible region* ``{s : V_h(s) <= 0}`` from offline data by
Hamilton-Jacobi reachability: ``h(s) > 0`` marks a constraint violation (the AV closer than a threshold
to another vehicle), and ``V_h`` is the discounted worst ``h`` ahead,
``V_h(s) = (1 - gamma) h(s) + gamma max(h(s), V_h(s'))``. Here ``V_h`` is fitted on the transitions a
fine-tuning collection records (:attr:`~rift_agents.collection.transitions.Transitions.av_features` and the AV's gaps,
:mod:`rift_env.av_context`) by fitted value iteration: every sweep recomputes the targets
(:func:`~rift_agents.adversarial.rewards.reachability_targets`) with the network of the sweep before and
regresses on them (an expectile loss; least squares by default). Without the AV's actions in the data this
is the value of the AV's own policy, a subset of FREA's largest feasible region (docs/adversarial.md).
"""

from __future__ import annotations

import math
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch
from torch import nn

from rift_agents.adversarial.config import FeasibilityConfig
from rift_agents.adversarial.rewards import constraint, reachability_targets
from rift_agents.run_state import CorruptFileError, load_tensor_file, save_tensor_file

FEASIBILITY_KIND = "feasibility-value"
DEFAULT_FEASIBILITY = FeasibilityConfig()


class FeasibilityValue(nn.Module):
    """``V_h`` of AV feature vectors ``(B, F)`` -> ``(B,)``, an MLP."""

    def __init__(self, feature_size: int, config: FeasibilityConfig = DEFAULT_FEASIBILITY) -> None:
        super().__init__()
        if isinstance(feature_size, bool) or not isinstance(feature_size, int) or feature_size < 1:
            raise ValueError(f"feature_size must be an int >= 1, got {feature_size!r}")
        self.feature_size, self.config = feature_size, config
        layers: list[nn.Module] = []
        width = feature_size
        for hidden in config.hidden:
            layers += [nn.Linear(width, hidden), nn.ReLU()]
            width = hidden
        last = nn.Linear(width, 1)
        with torch.no_grad():  # start at the safe value everywhere: the fitted sweeps raise it where violations lie ahead
            last.weight.zero_()
            last.bias.fill_(config.safe_value)
        self.mlp = nn.Sequential(*layers, last)

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        """``V_h`` ``(B,)`` of feature vectors ``(B, F)``."""
        return self.mlp(features).squeeze(-1)

    @torch.no_grad()
    def values(self, features: torch.Tensor) -> np.ndarray:
        """``V_h`` as float64 numpy, in eval mode."""
        self.eval()
        return self(features.float()).double().numpy()


def expectile_loss(prediction: torch.Tensor, target: torch.Tensor, expectile: float) -> torch.Tensor:
    """``mean(w (target - prediction)^2)`` with ``w = expectile`` where the target lies below the
    prediction and ``1 - expectile`` above (0.5: half the squared error)."""
    diff = target - prediction
    weight = torch.where(diff < 0, torch.full_like(diff, expectile), torch.full_like(diff, 1.0 - expectile))
    return (weight * diff ** 2).mean()


def fit_feasibility(features: torch.Tensor, next_features: torch.Tensor, gap: torch.Tensor, done: torch.Tensor,
                    config: FeasibilityConfig = DEFAULT_FEASIBILITY, generator: torch.Generator | None = None,
                    model: FeasibilityValue | None = None) -> tuple[FeasibilityValue, dict[str, float]]:
    """Fit ``V_h`` on ``N`` transitions of the AV.

    Args:
        features: ``(N, F)`` the AV's situation before each step.
        next_features: ``(N, F)`` the same after it.
        gap: ``(N,)`` the AV's smallest gap before the step [m] (``h`` is computed from it).
        done: ``(N,)`` bool, the row ends its CBV's life: its target is ``h`` alone.
        config: the network's and the fit's constants.
        generator: the torch generator of the minibatch order (and of the initial weights, when ``model``
            is None); None: a generator seeded with 0.
        model: a network to continue from (None: a new one).

    Returns:
        The fitted network (eval mode) and statistics: the last sweep's loss, the mean value, the share of
        rows it deems infeasible (``V_h > 0``) and the share violating the constraint (``h > 0``).

    Raises:
        ValueError: for empty or inconsistent inputs, or features without columns (transitions without
            an AV context).
    """
    n = features.shape[0]
    if n == 0 or features.ndim != 2 or features.shape[1] == 0:
        raise ValueError(f"need (N, F) AV features with N, F > 0 (transitions with an AV context), got shape "
                         f"{tuple(features.shape)}")
    if next_features.shape != features.shape or gap.shape != (n,) or done.shape != (n,):
        raise ValueError("features, next_features, gap and done must describe the same rows")
    generator = generator or torch.Generator().manual_seed(0)
    if model is None:
        with torch.random.fork_rng():
            torch.manual_seed(int(torch.randint(0, 2 ** 31 - 1, (1,), generator=generator)))
            model = FeasibilityValue(features.shape[1], config)
    elif model.feature_size != features.shape[1]:
        raise ValueError(f"the model reads {model.feature_size} features, the data has {features.shape[1]}")
    x, x1 = features.float(), next_features.float()
    h = constraint(gap.numpy(), config)
    done_np = done.numpy().astype(bool)
    optimizer = torch.optim.Adam(model.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    steps = math.ceil(n / config.batch_size)
    loss_sum, count = 0.0, 0
    for _ in range(config.sweeps):
        target = torch.as_tensor(reachability_targets(h, model.values(x1), done_np, config.gamma), dtype=torch.float32)
        model.train()
        loss_sum, count = 0.0, 0
        for _ in range(config.epochs_per_sweep):
            order = torch.randperm(n, generator=generator)
            for k in range(steps):
                idx = order[k * config.batch_size:(k + 1) * config.batch_size]
                loss = expectile_loss(model(x[idx]), target[idx], config.expectile)
                optimizer.zero_grad()
                loss.backward()
                optimizer.step()
                loss_sum, count = loss_sum + loss.item(), count + 1
    model.eval()
    v = model.values(x)
    return model, {"feasibility_loss": loss_sum / max(count, 1), "feasibility_value_mean": float(v.mean()),
                   "infeasible_share": float((v > 0).mean()), "violation_share": float((h > 0).mean())}


def save_feasibility(path: str | Path, model: FeasibilityValue, stats: dict[str, float] | None = None) -> None:
    """Write the network as a checksummed tensor file (atomically; nothing pickled but tensors)."""
    meta = {"feature_size": model.feature_size, "config": asdict(model.config), "stats": stats or {}}
    save_tensor_file(path, FEASIBILITY_KIND, meta, model.state_dict())


def load_feasibility(path: str | Path) -> tuple[FeasibilityValue, dict[str, float]]:
    """The network and fit statistics written by :func:`save_feasibility` (checksum verified).

    Raises:
        FileNotFoundError: no such file.
        CorruptFileError: (a ``ValueError``) the file is damaged or holds something else.
    """
    meta, tensors = load_tensor_file(path, FEASIBILITY_KIND)
    try:
        config = FeasibilityConfig(**{**meta["config"], "hidden": tuple(meta["config"]["hidden"])})
        model = FeasibilityValue(int(meta["feature_size"]), config)
        model.load_state_dict(tensors)
    except (KeyError, TypeError, ValueError, RuntimeError) as err:
        raise CorruptFileError(f"{path} is not a complete feasibility value ({type(err).__name__}: {err})") from None
    return model.eval(), dict(meta.get("stats", {}))
