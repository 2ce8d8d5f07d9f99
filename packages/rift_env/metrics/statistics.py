"""Distribution statistics of the kinematic metrics (SPEC section 13): S-SW, S-WD and A-SW.

Both functions drop non-finite samples, return NaN with a note instead of raising when there are too
few samples, and draw a seeded subsample (without replacement) when there are more than
``max_samples``, so that the same samples and the same generator always give the same value.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.stats

MAX_SAMPLES = 5000
"""Default cap on the samples of one statistic (Shapiro-Wilk's p-value is exact up to 5000)."""
MIN_SAMPLES = 3
"""Fewest samples for which a statistic is computed (``scipy.stats.shapiro`` needs 3)."""
_SHAPIRO = getattr(scipy.stats.shapiro, "__wrapped__", scipy.stats.shapiro)
"""``scipy.stats.shapiro`` without its axis / NaN-policy wrapper, which costs twice the test itself on
5000 samples; :func:`shapiro_w` passes it a 1-D array of finite values, where the two are the same."""


@dataclass(frozen=True)
class Statistic:
    """A scalar statistic with the number of samples behind it.

    Attributes:
        value: the statistic, NaN when it is undefined.
        n: samples the value was computed from (finite ones, after subsampling).
        note: empty when the value was computed from all finite samples; otherwise why it is NaN or
            how the samples were chosen (e.g. ``"seeded subsample of 5000 of 12000"``).
    """

    value: float
    n: int
    note: str = ""

    @property
    def ok(self) -> bool:
        """Whether the value is defined (finite)."""
        return bool(np.isfinite(self.value))

    def __float__(self) -> float:
        return float(self.value)


def as_generator(rng: np.random.Generator | int | None) -> np.random.Generator:
    """A ``np.random.Generator`` from a generator, an integer seed, or None (seed 0)."""
    if isinstance(rng, np.random.Generator):
        return rng
    if rng is None:
        return np.random.default_rng(0)
    if isinstance(rng, (int, np.integer)) and not isinstance(rng, bool):
        return np.random.default_rng(int(rng))
    raise ValueError(f"rng must be a numpy Generator, an int seed or None, got {rng!r}")


def _subsample(n: int, rng: np.random.Generator | int | None, max_samples: int) -> tuple[np.ndarray | None, str]:
    if isinstance(max_samples, bool) or not isinstance(max_samples, (int, np.integer)) or max_samples < MIN_SAMPLES:
        raise ValueError(f"max_samples must be an int >= {MIN_SAMPLES}, got {max_samples!r}")
    if n <= max_samples:
        return None, ""
    index = np.sort(as_generator(rng).choice(n, size=int(max_samples), replace=False))
    return index, f"seeded subsample of {int(max_samples)} of {n}"


def shapiro_w(samples: np.ndarray, rng: np.random.Generator | int | None = None,
              max_samples: int = MAX_SAMPLES) -> Statistic:
    """Shapiro-Wilk W statistic of a sample (``scipy.stats.shapiro``); 1 means perfectly normal.

    Args:
        samples: values of any shape (flattened), e.g. CBV speeds [m/s] or signed longitudinal
            accelerations [m/s2]. Non-finite values are dropped.
        rng: generator (or int seed; None means seed 0) for the subsample drawn when more than
            ``max_samples`` finite samples are given.
        max_samples: cap on the samples used.

    Returns:
        A :class:`Statistic` with the dimensionless W in (0, 1]; NaN, with a note, for fewer than 3
        finite samples or for samples that are all equal (W is undefined).
    """
    x = np.asarray(samples, dtype=np.float64).ravel()
    x = x[np.isfinite(x)]
    if x.size < MIN_SAMPLES:
        return Statistic(float("nan"), int(x.size), f"fewer than {MIN_SAMPLES} samples ({x.size})")
    index, note = _subsample(x.size, rng, max_samples)
    if index is not None:
        x = x[index]
    if np.ptp(x) <= 1e-12 * max(1.0, float(np.max(np.abs(x)))):
        return Statistic(float("nan"), int(x.size), "all samples are equal: W is undefined")
    return Statistic(float(_SHAPIRO(x)[0]), int(x.size), note)


def wasserstein(speeds: np.ndarray, speed_limits: np.ndarray, rng: np.random.Generator | int | None = None,
                max_samples: int = MAX_SAMPLES) -> Statistic:
    """1-D Wasserstein distance between the distribution of speeds and that of the speed limits.

    The two arrays are paired samples (the speed limit of the lane where each speed was measured);
    pairs with a non-finite member are dropped, and the subsample keeps pairs together.

    Args:
        speeds: ``(N,)`` speeds [m/s] (any shape, flattened).
        speed_limits: ``(N,)`` speed limits [m/s] at the same samples.
        rng: generator (or int seed; None means seed 0) for the subsample drawn when more than
            ``max_samples`` pairs are given.
        max_samples: cap on the pairs used.

    Returns:
        A :class:`Statistic` with the distance [m/s]: for two samples of the same size the mean absolute
        difference of their order statistics (``mean(|sort(u) - sort(v)|)``), which is what
        ``scipy.stats.wasserstein_distance(speeds, speed_limits)`` computes, to rounding, in a fifth of
        the time (the bootstrap recomputes it thousands of times); NaN, with a note, for fewer than 3
        pairs.

    Raises:
        ValueError: when the two arrays hold different numbers of samples.
    """
    u = np.asarray(speeds, dtype=np.float64).ravel()
    v = np.asarray(speed_limits, dtype=np.float64).ravel()
    if u.shape != v.shape:
        raise ValueError(f"speeds and speed_limits must hold the same number of samples, got {u.size} and {v.size}")
    keep = np.isfinite(u) & np.isfinite(v)
    u, v = u[keep], v[keep]
    if u.size < MIN_SAMPLES:
        return Statistic(float("nan"), int(u.size), f"fewer than {MIN_SAMPLES} samples ({u.size})")
    index, note = _subsample(u.size, rng, max_samples)
    if index is not None:
        u, v = u[index], v[index]
    return Statistic(float(np.mean(np.abs(np.sort(u) - np.sort(v)))), int(u.size), note)
