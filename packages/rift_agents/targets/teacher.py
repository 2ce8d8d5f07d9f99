"""The rule-based teacher's labels of SFT, RTR and RS: candidate speeds and the label nearest the
teacher (pure functions on numpy arrays).
"""

from __future__ import annotations

import numpy as np


def path_speed(points: np.ndarray, steps: int, dt: float = 0.1) -> np.ndarray:
    """Mean speed of trajectories ``(..., T, >=2)`` in the vehicle frame over their first ``steps``
    points: the path length from the origin (the vehicle) through those points over ``steps * dt``."""
    xy = np.asarray(points, dtype=np.float64)[..., :steps, :2]
    start = np.zeros_like(xy[..., :1, :])
    length = np.linalg.norm(np.diff(np.concatenate([start, xy], axis=-2), axis=-2), axis=-1).sum(axis=-1)
    return length / (steps * dt)


def teacher_labels(logits: np.ndarray, candidate_speed: np.ndarray, teacher_speed: np.ndarray, modes: int) -> np.ndarray:
    """SFT labels: keep the reference line of the model's best candidate and take its mode whose
    speed is closest to the teacher's.

    Args:
        logits: ``(N, G)`` candidate scores (``-inf`` for invalid candidates); ``G = R * modes``.
        candidate_speed: ``(N, G)`` mean speeds of the candidates.
        teacher_speed: ``(N,)`` the teacher's speeds.
        modes: longitudinal modes per reference line (``M``).

    Returns:
        ``(N,)`` candidate indices.
    """
    n, g = logits.shape
    line = np.argmax(logits, axis=1) // modes
    cols = line[:, None] * modes + np.arange(modes)[None, :]
    gap = np.abs(np.take_along_axis(candidate_speed, cols, axis=1) - np.asarray(teacher_speed)[:, None])
    gap = np.where(np.isfinite(np.take_along_axis(logits, cols, axis=1)), gap, np.inf)
    return cols[np.arange(n), np.argmin(gap, axis=1)]
