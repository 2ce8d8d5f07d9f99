"""The state-wise reward model with driving styles (SPEC section 8).

``r = R_collision + R_offroad + R_comfort + R_align + R_center + R_velocity + R_timestep`` over per-step
features (:class:`StepFeatures`); every term is a pure, vectorised function of arrays of any shape.
Styles are named presets of :class:`RewardWeights`; the thresholds the terms switch at are fields of
:class:`~rift_env.config.RewardConfig`. :class:`RewardModel` accepts a style name, a weights object or
a reward config.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import cast

import numpy as np

from rift_env.config.reward import REWARD_STYLES, RewardConfig


@dataclass(frozen=True)
class RewardWeights:
    """Weights of the reward terms (defaults: the "normal" style)."""

    a_collision: float = 20.0
    """Collision penalty offset: ``-(a_collision + |v|)``."""
    a_boundary: float = 5.0
    """Off-road penalty."""
    a_comfort: float = 0.8
    """Penalty per comfort violation (``|a|`` above ``comfort_acceleration``, ``|w|`` above
    ``comfort_yaw_acceleration`` of :class:`~rift_env.config.RewardConfig`)."""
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
"""Named presets (SPEC section 8 table); their names are :data:`rift_env.config.REWARD_STYLES`."""
if tuple(STYLES) != REWARD_STYLES:
    raise RuntimeError(f"the reward presets {tuple(STYLES)} are not the styles of RewardConfig {REWARD_STYLES}")
DEFAULT_THRESHOLDS = RewardConfig()
"""The thresholds of the reward terms by default (those of ``RewardConfig()``)."""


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


def reward_terms(f: StepFeatures, w: RewardWeights, thresholds: RewardConfig = DEFAULT_THRESHOLDS
                 ) -> dict[str, np.ndarray]:
    """The seven terms of the reward, each an array of the features' shape.

    Args:
        f: the features.
        w: the weights (a style's preset or custom).
        thresholds: where the terms switch (the thresholds of a :class:`~rift_env.config.RewardConfig`;
            its ``reward_style`` is not read here).
    """
    v = np.abs(np.asarray(f.speed, dtype=np.float64))
    a = np.abs(np.asarray(f.acceleration, dtype=np.float64))
    yaw_acc = np.abs(np.asarray(f.yaw_acceleration, dtype=np.float64))
    theta = np.asarray(f.heading_error, dtype=np.float64)
    cos_t = np.cos(theta)
    x = np.asarray(f.lateral_offset, dtype=np.float64)
    dev = np.abs(x - w.a_bias)
    speed_signed = np.asarray(f.speed, dtype=np.float64)
    c = thresholds
    v_low, v_high = c.velocity_reward_range
    return {
        "collision": -(w.a_collision + v) * np.asarray(f.collision, dtype=np.float64),
        "offroad": -w.a_boundary * np.asarray(f.offroad, dtype=np.float64),
        "comfort": -w.a_comfort * ((a > c.comfort_acceleration).astype(np.float64)
                                   + (yaw_acc > c.comfort_yaw_acceleration).astype(np.float64)),
        "align": w.a_align * (np.minimum(cos_t, 0.0) + w.a_vel_align * np.minimum(speed_signed * cos_t, 0.0)
                              + c.align_heading_weight * (1.0 - np.abs(theta) / (np.pi / 2))),
        "center": -w.a_center * (cos_t > c.center_heading_cos) * (dev - c.center_bonus
                                                                  / np.exp(dev - c.center_bonus_offset)),
        "velocity": w.a_velocity * np.maximum(cos_t, 0.0) * ((v > v_low) & (v < v_high)) * v,
        "timestep": -w.a_timestep * ((v > 0.0) | (a > 0.0)).astype(np.float64),
    }


class RewardModel:
    """State-wise reward of a driving style.

    Args:
        style: a preset name ("normal", "aggressive"), a :class:`RewardWeights` or a
            :class:`~rift_env.config.RewardConfig` (its ``reward_style`` and thresholds).
        thresholds: the thresholds of the terms for a preset name or weights (a
            :class:`~rift_env.config.RewardConfig`, whose ``reward_style`` is not read; default
            :data:`DEFAULT_THRESHOLDS`); with a reward config as ``style``, its own.

    Raises:
        ValueError: for an unknown style name (the message lists the valid ones).
    """

    def __init__(self, style: str | RewardWeights | RewardConfig = "normal",
                 thresholds: RewardConfig | None = None) -> None:
        if isinstance(style, RewardConfig):
            if thresholds is not None:
                raise ValueError("give the thresholds in the RewardConfig, not as well as thresholds=")
            thresholds = style
        name = style.reward_style if isinstance(style, RewardConfig) else style
        if isinstance(name, RewardWeights):
            self.weights, self.style = name, "custom"
        elif isinstance(name, str) and name in STYLES:
            self.weights, self.style = STYLES[name], name
        else:
            raise ValueError(f"unknown reward style {style!r}; valid styles are {sorted(STYLES)} "
                             "or a RewardWeights object")
        self.thresholds = thresholds if thresholds is not None else DEFAULT_THRESHOLDS

    def terms(self, features: StepFeatures) -> dict[str, np.ndarray]:
        """The reward terms of ``features``, by name (each of the features' shape)."""
        return reward_terms(features, self.weights, self.thresholds)

    def __call__(self, features: StepFeatures) -> np.ndarray:
        """Total reward, an array of the features' shape."""
        return cast(np.ndarray, sum(self.terms(features).values()))

    def __repr__(self) -> str:
        return f"RewardModel({self.style!r})"
