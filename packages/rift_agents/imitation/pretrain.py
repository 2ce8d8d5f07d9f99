"""Imitation pre-training (SPEC section 11): targets, loss and quality metrics.

Target candidate from the realised future (not from predictions): ``r*`` = the valid reference line
closest to the realised 8 s endpoint (laterally), ``m*`` = the longitudinal mode of the endpoint's
progress along ``r*``, with 12 bins spread over ``0 .. horizon x top_speed``. ``top_speed`` is per
sample: the top speed of the candidate lattice on the sample's scenario (``1.25 x speed_limit``,
:func:`rift_agents.imitation.demos.top_speed_of`; stored in the demonstrations). Loss: smooth-L1 (beta 1) on
that candidate's 80 x 6 trajectory plus the cross-entropy of the scores over all valid candidates.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from rift_agents.planner.batch import PlannerBatch, collate
from rift_agents.planner.model import PlannerOutput, PlutoPolicy

HORIZON_S = 8.0  # [s]
NON_OBSERVATION_KEYS = ("future", "episode", "scenario", "top_speed")
"""Keys of a demonstration set that are not planner inputs."""


@dataclass(frozen=True)
class Targets:
    """Per sample: target line ``(B,)``, mode ``(B,)`` and flat candidate index ``line * M + mode``."""

    line: torch.Tensor
    mode: torch.Tensor
    index: torch.Tensor


def progress_along(points: torch.Tensor, valid: torch.Tensor, xy: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Distance to and progress along polylines ``(B, R, N, 2)`` of points ``(B, 2)``.

    Progress is the arc length of the nearest valid point, plus the distance beyond the last point
    along the line's last direction when the point lies past the line's end.

    Returns:
        ``(distance (B, R), progress (B, R))``.
    """
    d = torch.linalg.norm(points - xy[:, None, None, :], dim=-1)  # [B, R, N]
    d = d.masked_fill(~valid, float("inf"))
    dist, k = d.min(dim=-1)  # [B, R]
    seg = torch.linalg.norm(torch.diff(points, dim=2), dim=-1) * (valid[..., 1:] & valid[..., :-1])
    cum = torch.cat([torch.zeros_like(seg[..., :1]), seg.cumsum(-1)], dim=-1)  # [B, R, N]
    arc = torch.gather(cum, 2, k[..., None]).squeeze(-1)
    last = (valid.sum(-1) - 1).clamp(min=1)  # [B, R]
    p_last = torch.gather(points, 2, last[..., None, None].expand(-1, -1, 1, 2)).squeeze(2)
    p_prev = torch.gather(points, 2, (last - 1)[..., None, None].expand(-1, -1, 1, 2)).squeeze(2)
    direction = F.normalize(p_last - p_prev, dim=-1)
    beyond = ((xy[:, None] - p_last) * direction).sum(-1).clamp(min=0.0)
    arc = arc + torch.where(k == last, beyond, torch.zeros_like(beyond))
    return dist, arc


def make_targets(batch: PlannerBatch, future: torch.Tensor, n_lon: int, top_speed: float | torch.Tensor,
                 horizon_s: float = HORIZON_S) -> Targets:
    """Target candidates from realised futures ``(B, T, 6)``.

    Args:
        batch: the planner inputs of the ``B`` samples (their reference lines).
        future: ``(B, T, 6)`` realised futures in the vehicle frame; the last point decides.
        n_lon: longitudinal modes per line.
        top_speed: the top speed the modes span [m/s], one for all samples or ``(B,)`` per sample
            (the candidate lattice's top speed on each sample's scenario).
        horizon_s: the futures' duration [s].
    """
    end = future[:, -1, :2]
    dist, progress = progress_along(batch.reference_lines[..., :2], batch.reference_line_points_mask, end)
    dist = dist.masked_fill(~batch.reference_lines_mask, float("inf"))
    line = dist.argmin(dim=1)
    progress = progress.gather(1, line[:, None]).squeeze(1)
    bin_size = horizon_s * torch.as_tensor(top_speed, dtype=progress.dtype) / n_lon
    mode = torch.clamp((progress / bin_size).long(), 0, n_lon - 1)
    return Targets(line=line, mode=mode, index=line * n_lon + mode)


def _last_segment(points: torch.Tensor, valid: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Last valid point ``(..., 2)`` and unit direction of the last valid segment ``(..., 2)`` of
    polylines ``(..., N, 2)`` with validity ``(..., N)`` (valid points first)."""
    n_valid = valid.sum(-1).clamp(min=2)
    last = (n_valid - 1)[..., None, None].expand(*points.shape[:-2], 1, 2)
    p_last = torch.gather(points, -2, last).squeeze(-2)
    p_prev = torch.gather(points, -2, last - 1).squeeze(-2)
    return p_last, F.normalize(p_last - p_prev, dim=-1)


def line_keeping(output: PlannerOutput, batch: PlannerBatch, time_stride: int = 8, point_stride: int = 2) -> torch.Tensor:
    """Mean distance of every valid candidate's points (every ``time_stride``-th) to its own reference
    line (every ``point_stride``-th point), smooth-L1 shaped: keeps non-target modes on their line.

    A reference line ends after its points (120 m at 1 m spacing), while a fast candidate drives on:
    8 s at the Highway's 31.25 m/s top speed is 250 m. Beyond the line's end a point's distance is its
    lateral distance to the line's last segment extended straight ahead, so fast modes are not pulled
    back towards the end of the line."""
    traj = output.trajectories[:, :, :, ::time_stride, :2]  # [B, R, M, T', 2]
    pts = batch.reference_lines[:, :, ::point_stride, :2]  # [B, R, N', 2]
    valid = batch.reference_line_points_mask[:, :, ::point_stride]  # [B, R, N']
    d = torch.linalg.norm(traj[:, :, :, :, None, :] - pts[:, :, None, None, :, :], dim=-1)  # [B, R, M, T', N']
    d, nearest = d.masked_fill(~valid[:, :, None, None, :], float("inf")).min(dim=-1)  # [B, R, M, T']
    p_last, direction = _last_segment(batch.reference_lines[..., :2], batch.reference_line_points_mask)  # [B, R, 2]
    rel = traj - p_last[:, :, None, None]  # [B, R, M, T', 2]
    ahead = (rel * direction[:, :, None, None]).sum(-1)
    lateral = (rel[..., 0] * direction[:, :, None, None, 1] - rel[..., 1] * direction[:, :, None, None, 0]).abs()
    at_end = nearest == (valid.sum(-1) - 1).clamp(min=0)[:, :, None, None]
    d = torch.where(at_end & (ahead > 0), torch.minimum(d, lateral), d)
    line_ok = batch.reference_lines_mask & valid.any(-1)  # [B, R]
    d = torch.where(line_ok[:, :, None, None], d, torch.zeros_like(d))
    # half a point spacing is the resolution of this term along the line
    shaped = F.smooth_l1_loss(d, torch.zeros_like(d), beta=1.0, reduction="none")
    count = line_ok[:, :, None, None].expand_as(d).sum().clamp(min=1)
    return shaped.sum() / count


def imitation_loss(output: PlannerOutput, targets: Targets, future: torch.Tensor, batch: PlannerBatch | None = None,
                   line_weight: float = 0.0) -> dict[str, torch.Tensor]:
    """``{"loss", "regression", "classification"[, "line_keeping"]}``: smooth-L1 on the target candidate
    + CE of scores (+ ``line_weight`` x :func:`line_keeping` when ``batch`` is given)."""
    chosen = PlutoPolicy.gather(output, targets.index)  # [B, T, 6]
    regression = F.smooth_l1_loss(chosen, future, beta=1.0)
    classification = F.cross_entropy(output.logits, targets.index)
    out = {"loss": regression + classification, "regression": regression, "classification": classification}
    if batch is not None and line_weight > 0:
        keep = line_keeping(output, batch)
        out["line_keeping"] = keep
        out["loss"] = out["loss"] + line_weight * keep
    return out


def quality(output: PlannerOutput, targets: Targets, future: torch.Tensor) -> dict[str, torch.Tensor]:
    """Per-sample ADE/FDE of the top-scored candidate, best-of-G FDE and top-1 accuracy."""
    top = output.logits.argmax(dim=1)
    pred = PlutoPolicy.gather(output, top)[..., :2]
    err = torch.linalg.norm(pred - future[..., :2], dim=-1)  # [B, T]
    b = output.trajectories.shape[0]
    all_end = output.trajectories.reshape(b, -1, *output.trajectories.shape[-2:])[:, :, -1, :2]  # [B, G, 2]
    end_err = torch.linalg.norm(all_end - future[:, None, -1, :2], dim=-1)
    end_err = end_err.masked_fill(~output.candidate_mask, float("inf"))
    return {"ade": err.mean(dim=1), "fde": err[:, -1], "best_fde": end_err.min(dim=1).values,
            "top1": (top == targets.index).float()}


def sample_batches(samples: dict[str, np.ndarray], size: int,
                   rng: np.random.Generator | None = None) -> Iterator[np.ndarray]:
    """Index arrays of minibatches over a demonstration set: every sample once, shuffled when ``rng``
    is given."""
    n = len(samples["episode"])
    order = rng.permutation(n) if rng is not None else np.arange(n)
    for start in range(0, n, size):
        yield order[start:start + size]


def sample_inputs(samples: dict[str, np.ndarray], idx: np.ndarray,
                  policy: PlutoPolicy) -> tuple[PlannerBatch, torch.Tensor, torch.Tensor]:
    """Planner batch, futures ``(B, 80, 6)`` and top speeds ``(B,)`` [m/s] of samples ``idx``."""
    obs = {k: v[idx] for k, v in samples.items() if k not in NON_OBSERVATION_KEYS}
    return (collate(obs, policy.config), torch.as_tensor(samples["future"][idx], dtype=torch.float32),
            torch.as_tensor(samples["top_speed"][idx], dtype=torch.float32))


@torch.no_grad()
def open_loop_quality(policy: PlutoPolicy, samples: dict[str, np.ndarray], batch_size: int = 256,
                      line_weight: float = 0.0) -> dict[str, np.ndarray]:
    """Per-sample open-loop figures of the planner (eval mode) on demonstrations: ``ade``, ``fde``,
    ``best_fde`` [m], ``top1`` (0/1) of :func:`quality`, ``cv_ade``, ``cv_fde`` [m] of
    :func:`constant_velocity_baseline`, and ``loss`` (the batch's :func:`imitation_loss`), each ``(N,)``."""
    policy.eval()
    parts: dict[str, list[torch.Tensor]] = {}
    for idx in sample_batches(samples, batch_size):
        batch, future, top_speed = sample_inputs(samples, idx, policy)
        out = policy(batch)
        targets = make_targets(batch, future, policy.config.n_lon, top_speed)
        for k, v in quality(out, targets, future).items():
            parts.setdefault(k, []).append(v)
        for k, v in constant_velocity_baseline(batch, future).items():
            parts.setdefault(f"cv_{k}", []).append(v)
        loss = imitation_loss(out, targets, future, batch, line_weight)["loss"]
        parts.setdefault("loss", []).append(loss.expand(len(idx)))
    return {k: torch.cat(v).numpy() for k, v in parts.items()}


def summarize_quality(per_sample: dict[str, np.ndarray], scenario: np.ndarray) -> dict[str, dict[str, float]]:
    """Means of :func:`open_loop_quality` over all samples (``"all"``) and per scenario, with the
    sample counts (``"samples"``)."""
    groups = {"all": np.ones(len(scenario), dtype=bool)}
    groups.update({str(name): scenario == name for name in sorted(np.unique(scenario))})
    return {name: {"samples": int(mask.sum()), **{k: float(v[mask].mean()) for k, v in per_sample.items()}}
            for name, mask in groups.items() if mask.any()}


def constant_velocity_baseline(batch: PlannerBatch, future: torch.Tensor, dt: float = 0.1) -> dict[str, torch.Tensor]:
    """ADE/FDE of driving along reference line 0 at the current speed."""
    speed = batch.current_state[:, 0].clamp(min=0.0)
    t = torch.arange(1, future.shape[1] + 1, dtype=future.dtype) * dt
    s = speed[:, None] * t[None]  # [B, T]
    pts = batch.reference_lines[:, 0, :, :2]  # [B, N, 2]
    valid = batch.reference_line_points_mask[:, 0]
    seg = torch.linalg.norm(torch.diff(pts, dim=1), dim=-1) * (valid[:, 1:] & valid[:, :-1])
    cum = torch.cat([torch.zeros_like(seg[:, :1]), seg.cumsum(-1)], dim=-1)  # [B, N]
    total = cum.max(dim=1).values
    n_valid = valid.sum(dim=1).clamp(min=2)
    last = pts[torch.arange(len(pts)), n_valid - 1]
    prev = pts[torch.arange(len(pts)), n_valid - 2]
    direction = F.normalize(last - prev, dim=-1)
    idx = torch.searchsorted(cum.contiguous(), s.contiguous()).clamp(1, pts.shape[1] - 1)
    c0, c1 = cum.gather(1, idx - 1), cum.gather(1, idx)
    p0 = pts.gather(1, (idx - 1)[..., None].expand(-1, -1, 2))
    p1 = pts.gather(1, idx[..., None].expand(-1, -1, 2))
    frac = ((s - c0) / (c1 - c0).clamp(min=1e-6)).clamp(0, 1)[..., None]
    pred = p0 + frac * (p1 - p0)
    beyond = (s > total[:, None])[..., None]
    pred = torch.where(beyond, last[:, None] + (s - total[:, None])[..., None] * direction[:, None], pred)
    err = torch.linalg.norm(pred - future[..., :2], dim=-1)
    return {"ade": err.mean(dim=1), "fde": err[:, -1]}
