"""Imitation pre-training (SPEC section 11): targets, loss and quality metrics.

Target candidate from the realised future (not from predictions): ``r*`` = the valid reference line
closest to the realised 8 s endpoint (laterally), ``m*`` = the longitudinal mode of the endpoint's
progress along ``r*``, with 12 bins spread over ``0 .. horizon x top_speed``. Loss: smooth-L1 (beta 1)
on that candidate's 80 x 6 trajectory plus the cross-entropy of the scores over all valid candidates.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F

from rift_agents.batch import PlannerBatch
from rift_agents.planner.model import PlannerOutput, PlutoPolicy

TOP_SPEED = 17.4  # [m/s] 1.25 x the Intersection's 13.9 m/s limit
HORIZON_S = 8.0  # [s]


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


def make_targets(batch: PlannerBatch, future: torch.Tensor, n_lon: int, top_speed: float = TOP_SPEED,
                 horizon_s: float = HORIZON_S) -> Targets:
    """Target candidates from realised futures ``(B, T, 6)``."""
    end = future[:, -1, :2]
    dist, progress = progress_along(batch.reference_lines[..., :2], batch.reference_line_points_mask, end)
    dist = dist.masked_fill(~batch.reference_lines_mask, float("inf"))
    line = dist.argmin(dim=1)
    progress = progress.gather(1, line[:, None]).squeeze(1)
    bin_size = horizon_s * top_speed / n_lon
    mode = torch.clamp((progress / bin_size).long(), 0, n_lon - 1)
    return Targets(line=line, mode=mode, index=line * n_lon + mode)


def line_keeping(output: PlannerOutput, batch: PlannerBatch, time_stride: int = 8, point_stride: int = 2) -> torch.Tensor:
    """Mean distance of every valid candidate's points (every ``time_stride``-th) to its own reference
    line (every ``point_stride``-th point), smooth-L1 shaped: keeps non-target modes on their line."""
    traj = output.trajectories[:, :, :, ::time_stride, :2]  # [B, R, M, T', 2]
    pts = batch.reference_lines[:, :, ::point_stride, :2]  # [B, R, N', 2]
    valid = batch.reference_line_points_mask[:, :, ::point_stride]  # [B, R, N']
    d = torch.linalg.norm(traj[:, :, :, :, None, :] - pts[:, :, None, None, :, :], dim=-1)  # [B, R, M, T', N']
    d = d.masked_fill(~valid[:, :, None, None, :], float("inf")).min(dim=-1).values  # [B, R, M, T']
    line_ok = batch.reference_lines_mask & valid.any(-1)  # [B, R]
    d = torch.where(line_ok[:, :, None, None], d, torch.zeros_like(d))
    # beyond the line's end the distance grows with progress, not with lateral error: half a point
    # spacing is the resolution of this term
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
