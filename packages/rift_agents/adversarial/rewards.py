"""The adversarial rewards and FREA's advantage: pure functions on numpy arrays.

Rows are CBV steps in collection order; a life's rows are linked by
:func:`rift_agents.targets.returns.successor_index` (``-1`` after its last row).
"""

from __future__ import annotations

import numpy as np

from rift_agents.adversarial.config import AdversarialConfig, FeasibilityConfig


def adversarial_reward(distance: np.ndarray, next_distance: np.ndarray, av_collision: np.ndarray,
                       collision: np.ndarray, offroad: np.ndarray, config: AdversarialConfig) -> np.ndarray:
    """The adversarial reward of every row (:class:`AdversarialConfig`).

    Args:
        distance: ``(N,)`` the CBV's centre distance to the AV before the step [m].
        next_distance: ``(N,)`` the same after the step; the approach term is 0 where either is not
            finite (unknown, or the CBV has left).
        av_collision: ``(N,)`` the CBV hit the AV.
        collision: ``(N,)`` it collided at all.
        offroad: ``(N,)`` it was off-road after the step.
        config: the reward's constants.
    """
    d0, d1 = np.asarray(distance, dtype=np.float64), np.asarray(next_distance, dtype=np.float64)
    known = np.isfinite(d0) & np.isfinite(d1)
    closing = np.zeros(known.shape, dtype=np.float64)
    closing[known] = np.clip(d0[known] - d1[known], -config.approach_clip, config.approach_clip)
    hit_av = np.asarray(av_collision, dtype=bool)
    hit_other = np.asarray(collision, dtype=bool) & ~hit_av
    return (config.approach_weight * closing + config.av_collision_reward * hit_av
            - config.other_collision_penalty * hit_other
            - config.offroad_penalty * np.asarray(offroad, dtype=np.float64))


def constraint(gap: np.ndarray, config: FeasibilityConfig) -> np.ndarray:
    """``h(s)``: ``violation_value`` where the AV's gap is at most ``threshold`` [m], else ``safe_value``
    (an unknown gap, ``inf`` or NaN, counts as safe)."""
    gap = np.asarray(gap, dtype=np.float64)
    return np.where(np.nan_to_num(gap, nan=np.inf) <= config.threshold, config.violation_value, config.safe_value)


def reachability_targets(h: np.ndarray, next_value: np.ndarray, done: np.ndarray, gamma: float) -> np.ndarray:
    """Targets of the discounted reachability value: ``(1 - gamma) h + gamma max(h, V_h(s'))``, and ``h``
    where ``done`` (the row ends its CBV's life: no successor is followed)."""
    h, v1 = np.asarray(h, dtype=np.float64), np.asarray(next_value, dtype=np.float64)
    return np.where(np.asarray(done, dtype=bool), h, (1.0 - gamma) * h + gamma * np.maximum(h, v1))


def feasibility_shaping(next_value: np.ndarray, config: AdversarialConfig) -> np.ndarray:
    """FPPO-RS's shaping term ``-shaping_weight * clip(V_h(s'), 0, M) / M`` (0 where the AV stays
    feasible, ``V_h(s') <= 0``; ``M`` = ``violation_value``)."""
    m = config.feasibility.violation_value
    v1 = np.asarray(next_value, dtype=np.float64)
    return -config.shaping_weight * np.clip(v1, 0.0, m) / m


def feasibility_advantages(value: np.ndarray, next_value: np.ndarray, h: np.ndarray, successor: np.ndarray,
                           gamma: float, lam: float) -> np.ndarray:
    """FREA's feasibility advantage: GAE along each life of ``delta = V_h(s) - max(h(s), V_h(s'))``
    (positive where the step leads to a safer AV state), ``A_t = delta_t + gamma lam A_{t+1}``."""
    v0, v1 = np.asarray(value, dtype=np.float64), np.asarray(next_value, dtype=np.float64)
    delta = v0 - np.maximum(np.asarray(h, dtype=np.float64), v1)
    out = np.zeros(len(delta), dtype=np.float64)
    for i in range(len(delta) - 1, -1, -1):
        j = successor[i]
        out[i] = delta[i] + (gamma * lam * out[j] if j >= 0 else 0.0)
    return out


def standardize(x: np.ndarray, eps: float = 1e-8) -> np.ndarray:
    """``(x - mean) / (std + eps)`` (population std); zeros for fewer than two values."""
    x = np.asarray(x, dtype=np.float64)
    if len(x) < 2:
        return np.zeros_like(x)
    return (x - x.mean()) / (x.std() + eps)


def frea_advantages(reward_advantages: np.ndarray, feasibility_advantages: np.ndarray, value: np.ndarray,
                    next_value: np.ndarray) -> np.ndarray:
    """FREA's feasibility-dependent advantage from the two standardised advantages: the adversarial one
    where the AV is feasible now and after the step (``V_h(s) <= 0`` and ``V_h(s') <= 0``), the
    feasibility one everywhere else (infeasible now, or the step leaves the feasible region)."""
    feasible_now = np.asarray(value) <= 0.0
    feasible_next = np.asarray(next_value) <= 0.0
    return np.where(feasible_now & feasible_next, reward_advantages, feasibility_advantages).astype(np.float64)
