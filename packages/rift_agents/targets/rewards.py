"""The rewards that RTR and RS learn from besides the env's: the sparse reward (a penalty at a collision
or an off-road step, 0 elsewhere) and RS's speed shaping."""

from __future__ import annotations

import numpy as np
import torch


def sparse_reward(collision: np.ndarray, offroad: np.ndarray, collision_penalty: float = -15.0,
                  offroad_penalty: float = -15.0) -> np.ndarray:
    """The sparse reward of RTR and RS: a penalty at a collision step and at every off-road step."""
    return (np.where(collision, collision_penalty, 0.0) + np.where(offroad, offroad_penalty, 0.0)).astype(np.float64)


def speed_shaping(teacher_speed: torch.Tensor, candidate_speed: torch.Tensor, weight: float = 0.2) -> torch.Tensor:
    """RS's shaping reward ``weight * (-|teacher speed - candidate speed|)``."""
    return -weight * (teacher_speed - candidate_speed).abs()
