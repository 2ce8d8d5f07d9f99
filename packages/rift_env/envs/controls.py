"""One action-to-controls conversion for every vehicle an action drives (the CBVs and the AV).

A pure function of the vehicle's pose, its tracking memory and the action: it validates the action in
its ``action_type`` format and returns the acceleration and steering of the next step, with the world
trajectory and the tracking memory after the step for trajectory actions. Nothing is changed, so a step
converts every action first and commits them only when all are valid.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from rift_env.envs.actions import (
    trajectory_to_world,
    validate_candidate_index,
    validate_continuous,
    validate_trajectory,
)
from rift_env.sim.tracking import TrackingGains, TrackingState, track


@dataclass(frozen=True)
class Controls:
    """A validated action converted into the controls of one step.

    Attributes:
        acceleration: [m/s2].
        steering: [rad].
        trajectory: the planned trajectory in the world frame ``(T, C)``, or None for a continuous action.
        tracking: the tracking controller's memory after this step, or None to keep it (continuous).
    """

    acceleration: float
    steering: float
    trajectory: np.ndarray | None
    tracking: TrackingState | None

    @property
    def control(self) -> tuple[float, float]:
        """(acceleration, steering)."""
        return self.acceleration, self.steering


@dataclass(frozen=True)
class ControlLimits:
    """What the conversion reads of the env's config.

    Attributes:
        max_acceleration: [m/s2] of a continuous action of 1.
        max_steering: [rad] of a continuous action of 1.
        trajectory_length: points of a trajectory action.
        num_candidates: the candidates an index may pick.
        dt: the step [s].
    """

    max_acceleration: float
    max_steering: float
    trajectory_length: int
    num_candidates: int
    dt: float


def action_to_controls(action, action_type: str, pose: tuple[float, float, float, float], tracking: TrackingState,
                       limits: ControlLimits, gains: TrackingGains, candidates: Callable[[], np.ndarray], *,
                       agent: str, what: str | None = None) -> Controls:
    """Validate an action and convert it into the next step's controls, changing nothing.

    Args:
        action: the action in the ``action_type`` format: a vehicle-frame trajectory ``(T, 2 | 6)``,
            an index into the vehicle's candidates, or a continuous ``(2,)`` in ``[-1, 1]`` (scaled by
            the limits).
        action_type: "trajectory", "candidates" or "continuous".
        pose: the vehicle's x, y [m], heading [rad] and speed [m/s].
        tracking: its tracking controller's memory before the step.
        limits: the config's limits and sizes.
        gains: the tracking controller's gains.
        candidates: the vehicle's candidate trajectories ``(G, T, C)`` (vehicle frame), called only
            for a "candidates" action.
        agent: who acts, for error messages.
        what: the subject of error messages (e.g. naming the policy that produced the action).

    Raises:
        ValueError: for an invalid action or action type.
    """
    if action_type == "continuous":
        u = validate_continuous(agent, action, what=what)
        return Controls(float(u[0] * limits.max_acceleration), float(u[1] * limits.max_steering), None, None)
    if action_type == "candidates":
        action = candidates()[validate_candidate_index(agent, action, limits.num_candidates)]
    elif action_type != "trajectory":
        raise ValueError(f"action_type must be 'trajectory', 'candidates' or 'continuous', got {action_type!r}")
    x, y, heading, speed = pose
    traj = trajectory_to_world(validate_trajectory(agent, action, limits.trajectory_length, what=what),
                               np.array([x, y]), heading)
    acc, steer, after = track(np.array([x]), np.array([y]), np.array([heading]), np.array([speed]), traj[None],
                              tracking, limits.dt, gains)
    return Controls(float(acc[0]), float(steer[0]), traj, after)
