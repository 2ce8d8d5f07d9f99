"""Collation between rift_env observations and planner tensors, and back to env actions."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields

import numpy as np
import torch

from rift_agents.planner.config import PlannerConfig

OBS_KEYS = ("agent_history", "agent_history_mask", "agent_mask", "agent_category", "current_state", "map",
            "map_mask", "reference_lines", "reference_lines_mask", "reference_line_points_mask")


@dataclass
class PlannerBatch:
    """Planner inputs for ``B`` vehicles (vehicle frame; shapes with the planner's sizes).

    Attributes:
        agent_history: ``(B, A, T, 8)`` x, y, cos, sin, vx, vy, length, width.
        agent_history_mask: ``(B, A, T)`` bool.
        agent_mask: ``(B, A)`` bool; row 0 is the planning vehicle.
        agent_category: ``(B, A)`` long (0 AV, 1 BV, 2 CBV).
        current_state: ``(B, 4)`` speed, acceleration, steering, yaw rate.
        map: ``(B, P, K, 7)``; map_mask: ``(B, P)`` bool.
        reference_lines: ``(B, R, N, 4)``; reference_lines_mask: ``(B, R)`` bool;
        reference_line_points_mask: ``(B, R, N)`` bool.
    """

    agent_history: torch.Tensor
    agent_history_mask: torch.Tensor
    agent_mask: torch.Tensor
    agent_category: torch.Tensor
    current_state: torch.Tensor
    map: torch.Tensor
    map_mask: torch.Tensor
    reference_lines: torch.Tensor
    reference_lines_mask: torch.Tensor
    reference_line_points_mask: torch.Tensor

    def to(self, device: torch.device | str) -> PlannerBatch:
        """The batch with every tensor on ``device``."""
        return PlannerBatch(**{f.name: getattr(self, f.name).to(device) for f in fields(self)})

    def __len__(self) -> int:
        return self.agent_history.shape[0]

    def index(self, idx) -> PlannerBatch:
        """Rows ``idx`` of the batch (a slice, an index tensor or a list)."""
        return PlannerBatch(**{f.name: getattr(self, f.name)[idx] for f in fields(self)})


def _stack(observations: Sequence[Mapping[str, np.ndarray]] | Mapping[str, np.ndarray], key: str) -> np.ndarray:
    if isinstance(observations, Mapping):
        arr = np.asarray(observations[key])
        nested_ndim = {"agent_history": 4, "agent_history_mask": 3, "agent_mask": 2, "agent_category": 2,
                       "current_state": 2, "map": 4, "map_mask": 2, "reference_lines": 4,
                       "reference_lines_mask": 2, "reference_line_points_mask": 3}[key]
        return arr if arr.ndim == nested_ndim else arr[None]
    return np.stack([np.asarray(o[key]) for o in observations])


def collate(observations: Sequence[Mapping[str, np.ndarray]] | Mapping[str, np.ndarray], config: PlannerConfig,
            device: torch.device | str = "cpu") -> PlannerBatch:
    """Observations (one dict, a list of dicts, or a dict of batched arrays; nested layout) to a batch.

    Agents and polylines beyond the planner's ``max_agents`` / ``max_polylines`` are dropped (the env
    sorts them nearest first); the env must not give fewer reference lines than the planner uses.

    Raises:
        ValueError: for a missing key, a flat layout or too few rows.
    """
    sample = observations if isinstance(observations, Mapping) else observations[0]
    missing = [k for k in OBS_KEYS if k not in sample]
    if missing:
        raise ValueError(f"observation lacks {missing}; the planner needs the nested layout of rift_env")
    arrays = {k: _stack(observations, k) for k in OBS_KEYS}
    if arrays["agent_history"].ndim != 4:
        raise ValueError("observations must use observation_layout='nested'")
    a, p, r = config.max_agents, config.max_polylines, config.max_reference_lines
    if arrays["reference_lines"].shape[1] < r:
        raise ValueError(f"observations hold {arrays['reference_lines'].shape[1]} reference lines, the planner "
                         f"needs {r}")

    def t(x, dtype=torch.float32):
        return torch.as_tensor(np.ascontiguousarray(x), dtype=dtype, device=device)

    return PlannerBatch(
        agent_history=t(arrays["agent_history"][:, :a]),
        agent_history_mask=t(arrays["agent_history_mask"][:, :a] > 0, torch.bool),
        agent_mask=t(arrays["agent_mask"][:, :a] > 0, torch.bool),
        agent_category=t(arrays["agent_category"][:, :a], torch.long),
        current_state=t(arrays["current_state"]),
        map=t(arrays["map"][:, :p]),
        map_mask=t(arrays["map_mask"][:, :p] > 0, torch.bool),
        reference_lines=t(arrays["reference_lines"][:, :r]),
        reference_lines_mask=t(arrays["reference_lines_mask"][:, :r] > 0, torch.bool),
        reference_line_points_mask=t(arrays["reference_line_points_mask"][:, :r] > 0, torch.bool),
    )


def concat_batches(batches: Sequence[PlannerBatch]) -> PlannerBatch:
    """The batches' rows, in order, as one batch (all of the same sizes)."""
    return PlannerBatch(**{f.name: torch.cat([getattr(b, f.name) for b in batches]) for f in fields(PlannerBatch)})


def to_actions(trajectories: torch.Tensor, channels: int = 2) -> np.ndarray:
    """Planner trajectories ``(..., T, 6)`` (x, y, cos, sin, vx, vy, vehicle frame) to env trajectory
    actions ``(..., T, channels)`` as float32 numpy (cos/sin normalised to unit length)."""
    if channels not in (2, 6):
        raise ValueError(f"channels must be 2 or 6, got {channels!r}")
    traj = trajectories.detach().to("cpu", torch.float32)
    if channels == 2:
        return traj[..., :2].numpy().copy()
    heading = torch.nn.functional.normalize(traj[..., 2:4], dim=-1, eps=1e-6)
    return torch.cat([traj[..., :2], heading, traj[..., 4:6]], dim=-1).numpy().copy()
