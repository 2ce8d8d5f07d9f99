"""Action format and limits (SPEC section 6): :class:`ActionConfig`."""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

from rift_env.validation import check_choice, check_int, check_range, store_field

ACTION_TYPES = ("trajectory", "candidates", "continuous")
"""Values of :attr:`ActionConfig.action_type`."""
AV_ACTION_TYPES = ("trajectory", "continuous")
"""Values of :attr:`ActionConfig.av_action_type`."""
TRAJECTORY_CHANNELS = (2, 6)
"""Values of :attr:`ActionConfig.trajectory_channels`."""
TRAJECTORY_POSITION_BOUND = 400.0
"""[m] Bound of the points of a trajectory action in the vehicle frame (``|x|, |y|``), and so of the
candidate trajectories of the observation."""
MAX_TRAJECTORY_LENGTH = 400
"""The largest :attr:`ActionConfig.trajectory_length` (points)."""


@dataclass(frozen=True)
class ActionConfig:
    """The actions of the CBVs (and the format of ``av_policy``'s), and the limits of the controls."""

    action_type: str = "trajectory"
    """One of :data:`ACTION_TYPES`."""
    trajectory_length: int = 80
    """Points of a trajectory action (0.1 s apart)."""
    trajectory_channels: int = 2
    """Channels of the trajectory action space: 2 (x, y) or 6 (x, y, cos, sin, vx, vy)."""
    max_acceleration: float = 5.0
    """Acceleration for a continuous action of +-1 [m/s2]; also the tracking controller's limit."""
    max_steering: float = math.pi / 4
    """Steering angle for a continuous action of +-1 [rad]; also the tracking controller's limit."""
    n_lon: int = 12
    """Longitudinal profiles per reference line of the candidate lattice."""
    av_action_type: str = "trajectory"
    """Action format of ``av_policy``: "trajectory" or "continuous"."""

    def __post_init__(self) -> None:
        set_ = functools.partial(store_field, self)
        set_("action_type", check_choice("action_type", self.action_type, ACTION_TYPES))
        set_("n_lon", check_int("n_lon", self.n_lon, 1, 64))
        set_("trajectory_length", check_int("trajectory_length", self.trajectory_length, 2, MAX_TRAJECTORY_LENGTH))
        set_("trajectory_channels", check_choice("trajectory_channels", self.trajectory_channels,
                                                  TRAJECTORY_CHANNELS))
        set_("max_acceleration", check_range("max_acceleration", self.max_acceleration, 0.1, 20.0))
        set_("max_steering", check_range("max_steering", self.max_steering, 0.01, math.pi / 3))
        set_("av_action_type", check_choice("av_action_type", self.av_action_type, AV_ACTION_TYPES))
