"""Candidate trajectories for the ``"candidates"`` action type (SPEC section 6).

A *candidate generator* is any callable from a vehicle's (nested) observation to
``(trajectories (G, T, 2 | 6), mask (G,))`` in the vehicle's frame, ``G`` fixed for an env. The
built-in :class:`LatticeGenerator` crosses each reference line with ``n_lon`` longitudinal profiles
(target speeds from a stop to above the speed limit, reached at a bounded acceleration). Rows of
padded reference lines repeat the rows of the first line, so that every index of the action space is
an executable trajectory; the mask marks them as not distinct.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rift_env.policies import interpolate_polyline
from rift_env.sim import kernels


def speed_profile(v0: float, target: float, steps: int, dt: float, accel: float, decel: float) -> np.ndarray:
    """Distances travelled ``(steps,)`` at times ``dt, 2 dt, ...`` when going from ``v0`` to ``target``
    at constant ``accel`` (speeding up) or ``decel`` (slowing down), then holding ``target``."""
    return speed_profiles(v0, np.array([target], dtype=np.float64), steps, dt, accel, decel)[0]


def speed_profiles(v0: float, targets: np.ndarray, steps: int, dt: float, accel: float, decel: float) -> np.ndarray:
    """:func:`speed_profile` of every target speed ``(M,)``: ``(M, steps)`` [m] (one compiled loop)."""
    return kernels.speed_profiles(float(v0), np.ascontiguousarray(targets, dtype=np.float64), int(steps), float(dt),
                                  float(accel), float(decel))


@dataclass(frozen=True)
class LatticeGenerator:
    """Reference lines x longitudinal profiles.

    Args:
        n_lon: profiles per line; target speeds ``linspace(0, max_speed_factor * speed_limit, n_lon)``.
        horizon: points per trajectory (0.1 s apart).
        dt: time step [s].
        speed_limit: nominal speed limit [m/s].
        max_speed_factor: the fastest profile's target as a factor of ``speed_limit``.
        acceleration: rate used to speed up to the target speed [m/s2].
        deceleration: rate used to slow down to the target speed [m/s2].
        max_lines: reference lines considered (rows of the observation).
    """

    n_lon: int = 12
    horizon: int = 80
    dt: float = 0.1
    speed_limit: float = 13.9
    max_speed_factor: float = 1.25
    acceleration: float = 2.0
    deceleration: float = 3.0
    max_lines: int = 4

    def __post_init__(self) -> None:
        if not isinstance(self.n_lon, int) or self.n_lon < 1:
            raise ValueError(f"n_lon must be a positive int, got {self.n_lon!r}")
        if self.acceleration <= 0 or self.deceleration <= 0:
            raise ValueError("acceleration and deceleration must be > 0")

    @property
    def num_candidates(self) -> int:
        """Candidates per observation: ``max_lines * n_lon``."""
        return self.max_lines * self.n_lon

    @property
    def target_speeds(self) -> np.ndarray:
        """``(n_lon,)`` target speeds of the longitudinal profiles [m/s]."""
        return np.linspace(0.0, self.max_speed_factor * self.speed_limit, self.n_lon)

    def __call__(self, obs: dict) -> tuple[np.ndarray, np.ndarray]:
        """Candidates ``(max_lines * n_lon, horizon, 2)`` (line-major) and their mask."""
        line_mask = obs["reference_lines_mask"] > 0
        v0 = float(obs["current_state"][0])
        profiles = speed_profiles(v0, self.target_speeds, self.horizon, self.dt, self.acceleration,
                                  self.deceleration).reshape(-1)  # [M T]
        out = np.zeros((self.max_lines, self.n_lon, self.horizon, 2), dtype=np.float32)
        for r in range(self.max_lines):
            out[r] = interpolate_polyline(self._line_points(obs, r), profiles).reshape(self.n_lon, self.horizon, 2)
        mask = np.repeat(line_mask, self.n_lon).astype(np.float32)
        return out.reshape(self.max_lines * self.n_lon, self.horizon, 2), mask

    def candidate(self, obs: dict, line: int, speed_index: int) -> np.ndarray:
        """Row ``line * n_lon + speed_index`` of :meth:`__call__` alone, ``(horizon, 2)`` float32."""
        profile = speed_profile(float(obs["current_state"][0]), float(self.target_speeds[speed_index]), self.horizon,
                                self.dt, self.acceleration, self.deceleration)
        return interpolate_polyline(self._line_points(obs, line), profile).astype(np.float32)

    @staticmethod
    def _line_points(obs: dict, r: int) -> np.ndarray:
        """The valid points of reference line ``r`` (of the first valid line when ``r`` is padded)."""
        line_mask = obs["reference_lines_mask"] > 0
        src = r if line_mask[r] else (int(np.argmax(line_mask)) if line_mask.any() else 0)
        pts = obs["reference_lines"][src][obs["reference_line_points_mask"][src] > 0, :2].astype(np.float64)
        return pts if len(pts) >= 2 else np.array([[0.0, 0.0], [1.0, 0.0]])
