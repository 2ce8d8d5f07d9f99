"""The state-wise reward model with driving styles (SPEC section 8).

``r = R_collision + R_offroad + R_comfort + R_align + R_center + R_velocity + R_timestep`` over per-step
features (:class:`StepFeatures`); every term is a pure, vectorised function of arrays of any shape.
Styles are named presets of :class:`RewardWeights`; :class:`RewardModel` accepts a style name or a
weights object.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import cast

import numpy as np


@dataclass(frozen=True)
class RewardWeights:
    """Weights of the reward terms (defaults: the "normal" style)."""

    a_collision: float = 20.0
    """Collision penalty offset: ``-(a_collision + |v|)``."""
    a_boundary: float = 5.0
    """Off-road penalty."""
    a_comfort: float = 0.8
    """Penalty per comfort violation (``|a| > 4`` and ``|w| > 4``)."""
    a_align: float = 0.5
    """Heading-alignment weight."""
    a_vel_align: float = 0.05
    """Weight of the backwards-motion term inside the alignment reward."""
    a_center: float = 0.6
    """Lane-centring weight."""
    a_bias: float = 0.0
    """Preferred lateral offset [m]."""
    a_velocity: float = 0.1
    """Speed reward weight."""
    a_timestep: float = 0.1
    """Per-step cost while moving."""

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value):
                raise ValueError(f"RewardWeights.{f.name} must be a finite number, got {value!r}")


STYLES: dict[str, RewardWeights] = {
    "normal": RewardWeights(),
    "aggressive": RewardWeights(a_collision=5.0, a_velocity=0.2),
}
"""Named presets (SPEC section 8 table)."""


@dataclass(frozen=True)
class StepFeatures:
    """Per-step features of a vehicle, arrays of one shape (scalars allowed).

    Attributes:
        collision: whether the vehicle collided at this step.
        offroad: whether its centre is outside the drivable area.
        speed: ``v`` [m/s].
        acceleration: ``a``, magnitude of the acceleration [m/s2].
        yaw_acceleration: ``w`` [rad/s2].
        heading_error: ``theta``, heading minus the reference line's heading, wrapped to (-pi, pi] [rad].
        lateral_offset: ``x``, signed distance from the reference line [m].
    """

    collision: np.ndarray
    offroad: np.ndarray
    speed: np.ndarray
    acceleration: np.ndarray
    yaw_acceleration: np.ndarray
    heading_error: np.ndarray
    lateral_offset: np.ndarray


def reward_terms(f: StepFeatures, w: RewardWeights) -> dict[str, np.ndarray]:
    """The seven terms of the reward, each an array of the features' shape."""
    v = np.abs(np.asarray(f.speed, dtype=np.float64))
    a = np.abs(np.asarray(f.acceleration, dtype=np.float64))
    yaw_acc = np.abs(np.asarray(f.yaw_acceleration, dtype=np.float64))
    theta = np.asarray(f.heading_error, dtype=np.float64)
    cos_t = np.cos(theta)
    x = np.asarray(f.lateral_offset, dtype=np.float64)
    dev = np.abs(x - w.a_bias)
    speed_signed = np.asarray(f.speed, dtype=np.float64)
    return {
        "collision": -(w.a_collision + v) * np.asarray(f.collision, dtype=np.float64),
        "offroad": -w.a_boundary * np.asarray(f.offroad, dtype=np.float64),
        "comfort": -w.a_comfort * ((a > 4.0).astype(np.float64) + (yaw_acc > 4.0).astype(np.float64)),
        "align": w.a_align * (np.minimum(cos_t, 0.0) + w.a_vel_align * np.minimum(speed_signed * cos_t, 0.0)
                              + 0.25 * (1.0 - np.abs(theta) / (np.pi / 2))),
        "center": -w.a_center * (cos_t > 0.5) * (dev - 0.05 / np.exp(dev - 0.5)),
        "velocity": w.a_velocity * np.maximum(cos_t, 0.0) * ((v > 3.0) & (v < 20.0)) * v,
        "timestep": -w.a_timestep * ((v > 0.0) | (a > 0.0)).astype(np.float64),
    }


class RewardModel:
    """State-wise reward of a driving style.

    Args:
        style: a preset name ("normal", "aggressive") or a :class:`RewardWeights`.

    Raises:
        ValueError: for an unknown style name (the message lists the valid ones).
    """

    def __init__(self, style: str | RewardWeights = "normal") -> None:
        if isinstance(style, RewardWeights):
            self.weights, self.style = style, "custom"
        elif isinstance(style, str) and style in STYLES:
            self.weights, self.style = STYLES[style], style
        else:
            raise ValueError(f"unknown reward style {style!r}; valid styles are {sorted(STYLES)} "
                             "or a RewardWeights object")

    def terms(self, features: StepFeatures) -> dict[str, np.ndarray]:
        """The reward terms of ``features``, by name (each of the features' shape)."""
        return reward_terms(features, self.weights)

    def __call__(self, features: StepFeatures) -> np.ndarray:
        """Total reward, an array of the features' shape."""
        return cast(np.ndarray, sum(self.terms(features).values()))

    def __repr__(self) -> str:
        return f"RewardModel({self.style!r})"
