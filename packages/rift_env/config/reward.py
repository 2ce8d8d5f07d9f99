"""The reward (SPEC section 8): :class:`RewardConfig`, the style and the thresholds of the reward model."""

from __future__ import annotations

import functools
from dataclasses import dataclass

from rift_env.validation import check_choice, check_interval, check_range, store_field

REWARD_STYLES = ("normal", "aggressive")
"""Values of :attr:`RewardConfig.reward_style`: the presets of :data:`rift_env.rewards.STYLES`."""


@dataclass(frozen=True)
class RewardConfig:
    """The driving style of the state-wise reward model and the thresholds its terms switch at
    (:func:`rift_env.rewards.reward_terms`; the weights are the style's
    :class:`~rift_env.rewards.RewardWeights`). ``theta`` is the heading error to the nearest reference
    line, ``v`` the speed, ``a`` the acceleration magnitude, ``w`` the yaw acceleration and ``dev`` the
    distance from the preferred lateral offset."""

    reward_style: str = "normal"
    """Driving style of the state-wise reward model: "normal" or "aggressive"."""
    comfort_acceleration: float = 4.0
    """The comfort term counts one violation when ``|a|`` exceeds this [m/s2] ..."""
    comfort_yaw_acceleration: float = 4.0
    """... and one when ``|w|`` exceeds this [rad/s2]."""
    align_heading_weight: float = 0.25
    """Weight of the heading share of the alignment term, ``1 - |theta| / (pi / 2)``: this much at
    ``theta = 0``, nothing at 90 degrees, negative beyond."""
    center_heading_cos: float = 0.5
    """The lane-centring term counts only while ``cos(theta)`` exceeds this (heading within 60 degrees of
    the line)."""
    center_bonus: float = 0.05
    """The lane-centring penalty is ``dev - center_bonus / exp(dev - center_bonus_offset)``: the distance
    less a bonus that is ``center_bonus`` at ``dev = center_bonus_offset`` and decays exponentially
    with ``dev`` ..."""
    center_bonus_offset: float = 0.5
    """... (see ``center_bonus``) [m]."""
    velocity_reward_range: tuple[float, float] = (3.0, 20.0)
    """The speed term rewards ``v`` only strictly inside this range [m/s]."""

    def __post_init__(self) -> None:
        set_ = functools.partial(store_field, self)
        set_("reward_style", check_choice("reward_style", self.reward_style, REWARD_STYLES))
        set_("comfort_acceleration", check_range("comfort_acceleration", self.comfort_acceleration, 0.0))
        set_("comfort_yaw_acceleration", check_range("comfort_yaw_acceleration", self.comfort_yaw_acceleration, 0.0))
        set_("align_heading_weight", check_range("align_heading_weight", self.align_heading_weight, 0.0))
        set_("center_heading_cos", check_range("center_heading_cos", self.center_heading_cos, -1.0, 1.0))
        set_("center_bonus", check_range("center_bonus", self.center_bonus, 0.0))
        set_("center_bonus_offset", check_range("center_bonus_offset", self.center_bonus_offset, 0.0))
        set_("velocity_reward_range", check_interval("velocity_reward_range", self.velocity_reward_range, 0.0))
