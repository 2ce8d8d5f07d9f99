"""Time step and episode end: :class:`EpisodeConfig`."""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from rift_env.validation import check_int, check_range, store_field


@dataclass(frozen=True)
class EpisodeConfig:
    """The simulation step and when an episode ends (besides the scenario's ``episode_duration_s``)."""

    dt: float = 0.1
    """Simulation, policy and trajectory time step [s]."""
    blocked_speed: float = 0.1
    """The AV counts as blocked below this speed [m/s] ..."""
    blocked_duration_s: float = 3.0
    """... for longer than this [s]; the scenario then ends."""
    end_on_av_collision: bool = True
    """The scenario ends when the AV collides (the default: the variant of the paper and of SPEC, under
    which the driving score counts at most one collision). False: the AV drives on after a collision,
    as on the CARLA leaderboard, where every collision is an infraction of the driving score; the other
    vehicle leaves the road (a BV is removed, a CBV is released as ``"collision"``), the AV's crash
    flag is cleared and its planner or ``av_policy`` keeps driving it (docs/metrics.md)."""
    max_cycles: int | None = None
    """At most this many ``step()`` calls per episode; the last one truncates every agent (info
    ``scenario_end_reason="max_cycles"``). None: the scenario's own end only."""

    def __post_init__(self) -> None:
        set_ = functools.partial(store_field, self)
        set_("dt", check_range("dt", self.dt, 0.01, 0.5))
        set_("blocked_speed", check_range("blocked_speed", self.blocked_speed, 0.0))
        set_("blocked_duration_s", check_range("blocked_duration_s", self.blocked_duration_s, 0.0))
        if not isinstance(self.end_on_av_collision, (bool, np.bool_)):
            raise ValueError(f"end_on_av_collision must be a bool, got {self.end_on_av_collision!r}")
        set_("end_on_av_collision", bool(self.end_on_av_collision))
        if self.max_cycles is not None:
            set_("max_cycles", check_int("max_cycles", self.max_cycles, 1))
