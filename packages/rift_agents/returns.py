"""Per-CBV-life returns of the executed actions (pure functions on numpy arrays).

A buffer interleaves the steps of several CBVs: row ``i`` belongs to life ``track[i]`` and the rows of
a life are in time order. :func:`successor_index` links every row to the next row of its life, and
:func:`discounted_returns` and :func:`gae` run backwards along those links. A life that ends without a
terminal event (the scenario ended, or the buffer filled up) is *truncated*: the return-to-go stops
there, and GAE bootstraps with the value of the state after its last stored row, ``V(s_{t+1})``
(the collection keeps that state: :attr:`rift_agents.rollout.Transitions.bootstrap_state`).
"""

from __future__ import annotations

import numpy as np


def successor_index(track: np.ndarray) -> np.ndarray:
    """``(N,)`` index of the next row of the same life, ``-1`` for a life's last row."""
    track = np.asarray(track)
    nxt = np.full(len(track), -1, dtype=np.int64)
    last: dict[int, int] = {}
    for i in range(len(track) - 1, -1, -1):
        key = int(track[i])
        nxt[i] = last.get(key, -1)
        last[key] = i
    return nxt


def discounted_returns(rewards: np.ndarray, successor: np.ndarray, gamma: float) -> np.ndarray:
    """Return-to-go ``G_t = r_t + gamma G_{t+1}`` along each life (0 after its last row)."""
    out = np.zeros(len(rewards), dtype=np.float64)
    for i in range(len(rewards) - 1, -1, -1):
        j = successor[i]
        out[i] = rewards[i] + (gamma * out[j] if j >= 0 else 0.0)
    return out


def gae(rewards: np.ndarray, values: np.ndarray, successor: np.ndarray, terminated: np.ndarray, gamma: float,
        lam: float, next_values: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Generalised advantage estimation along each life.

    ``delta_t = r_t + gamma V(s_{t+1}) - V(s_t)``, with ``V(s_{t+1}) = 0`` after a terminal row and, after
    a truncated one (a life's last row that is not terminal: the scenario ended or the buffer filled
    up), the value of the state *after* that row, ``next_values[t]``; ``A_t = delta_t + gamma lam A_{t+1}``.

    Args:
        rewards: ``(N,)`` rewards.
        values: ``(N,)`` value estimates ``V(s_t)``.
        successor: :func:`successor_index` of the rows' lives.
        terminated: ``(N,)`` bool, the life ended by a terminal event with this row.
        gamma: discount.
        lam: GAE lambda.
        next_values: ``(N,)`` ``V(s_{t+1})`` of the state that followed each row, read only at the last
            row of a truncated life; NaN (or None for all rows) where that state is unknown, which falls
            back to ``V(s_t)`` (transitions stored before the collection kept it).

    Returns:
        Advantages and value targets ``A + V``, both ``(N,)``.
    """
    n = len(rewards)
    values = np.asarray(values, dtype=np.float64)
    nxt_v = np.full(n, np.nan) if next_values is None else np.asarray(next_values, dtype=np.float64)
    adv = np.zeros(n, dtype=np.float64)
    for i in range(n - 1, -1, -1):
        j = successor[i]
        if j >= 0:
            delta = rewards[i] + gamma * values[j] - values[i]
            adv[i] = delta + gamma * lam * adv[j]
        else:
            if terminated[i]:
                bootstrap = 0.0
            else:
                bootstrap = nxt_v[i] if np.isfinite(nxt_v[i]) else values[i]
            adv[i] = rewards[i] + gamma * bootstrap - values[i]
    return adv, adv + values


def sparse_reward(collision: np.ndarray, offroad: np.ndarray, collision_penalty: float = -15.0,
                  offroad_penalty: float = -15.0) -> np.ndarray:
    """The sparse reward of RTR and RS: a penalty at a collision step and at every off-road step."""
    return (np.where(collision, collision_penalty, 0.0) + np.where(offroad, offroad_penalty, 0.0)).astype(np.float64)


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
