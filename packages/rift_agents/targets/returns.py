"""Per-CBV-life returns of the executed actions (pure functions on numpy arrays).

A buffer interleaves the steps of several CBVs: row ``i`` belongs to life ``track[i]`` and the rows of
a life are in time order. :func:`successor_index` links every row to the next row of its life, and
:func:`returns_to_go` and :func:`gae` run backwards along those links. A life that ends without a
terminal event (the scenario ended, or the buffer filled up) is *truncated*: the return-to-go stops
there, and GAE bootstraps with the value of the state after its last stored row, ``V(s_{t+1})``
(the collection keeps that state: :attr:`rift_agents.collection.transitions.Transitions.bootstrap_state`).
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


def returns_to_go(rewards: np.ndarray, successor: np.ndarray, gamma: float) -> np.ndarray:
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


