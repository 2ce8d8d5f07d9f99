"""Forward simulation of candidate trajectories (SPEC section 7): a pure function over a snapshot.

:func:`forward_simulate` rolls out ``G`` candidate trajectories of one CBV for ``H`` steps:

* the CBV with the closed loop's tracking controller and bicycle model, vectorised over candidates
  (the PID memory starts from the snapshot's, so the first rolled-out state equals the state the
  closed loop reaches when that candidate is executed);
* every neighbour with its current acceleration and steering held constant (bicycle model, speed
  clamped at 0), computed once and shared by all candidates;
* per step and candidate: collision (oriented boxes inflated by ``inflation``, separating axes),
  off-road (exact drivable-area test), longitudinal, lateral and yaw acceleration, speed, and lateral
  offset and heading error against the candidate's reference line, all computed on the rollout;
* rewards from the state-wise reward model and discounted returns ``R = sum_t gamma^t r_t`` that stop
  after the first collision step (inclusive).

Nothing here touches a live simulation: inputs are arrays, outputs are a :class:`RolloutResult`. A
:class:`PendingRollout` holds all the inputs of one call, copied out of the world, so that the rollout of
a scene can run later (after the world has stepped on, in a worker's idle time) with the same result.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rift_env.rewards import RewardModel, StepFeatures
from rift_env.road.drivable import DrivableArea
from rift_env.sim.geometry import wrap_angle
from rift_env.sim.kernels import forecast, line_errors, nearest_lines, rollout, rollout_collisions
from rift_env.sim.tracking import TrackingGains, TrackingState, gains_array

MAX_HORIZON = 80


@dataclass(frozen=True)
class ForwardConfig:
    """Constants of the forward simulation."""

    horizon: int = 40
    """Steps rolled out (0.1 s each), at most 80."""
    gamma: float = 0.98
    """Discount of the returns."""
    inflation: float = 1.1
    """Length and width of every box are multiplied by this for the collision test."""
    neighbour_radius: float = 60.0
    """Vehicles within this distance of the CBV are simulated [m]."""

    def __post_init__(self) -> None:
        if isinstance(self.horizon, bool) or not isinstance(self.horizon, int) or not 1 <= self.horizon <= MAX_HORIZON:
            raise ValueError(f"horizon must be an int in [1, {MAX_HORIZON}], got {self.horizon!r}")
        if not 0.0 < self.gamma <= 1.0:
            raise ValueError(f"gamma must be in (0, 1], got {self.gamma!r}")
        if not self.inflation >= 1.0:
            raise ValueError(f"inflation must be >= 1, got {self.inflation!r}")
        if not self.neighbour_radius > 0.0:
            raise ValueError(f"neighbour_radius must be > 0, got {self.neighbour_radius!r}")




DEFAULT_FORWARD = ForwardConfig()
"""The defaults (horizon 40 steps, gamma 0.98, inflation 1.1, 60 m): the one source of those numbers for
the environments' ``forward_simulate`` methods and the collection of ``rift_agents``."""


@dataclass(frozen=True)
class SceneSnapshot:
    """The part of the scene a rollout needs, copied out of the live world.

    Attributes:
        ego: ``(4,)`` x, y [m], heading [rad], speed [m/s] of the CBV.
        ego_size: ``(2,)`` length, width [m].
        ego_yaw_rate: yaw rate over the last real step [rad/s] (for the first yaw acceleration).
        tracking: the CBV's PID memory (one entry).
        neighbours: ``(N, 6)`` x, y, heading, speed, acceleration, steering of the other vehicles.
        neighbour_size: ``(N, 2)`` their length and width.
        dt: time step [s].
    """

    ego: np.ndarray
    ego_size: np.ndarray
    ego_yaw_rate: float
    tracking: TrackingState
    neighbours: np.ndarray
    neighbour_size: np.ndarray
    dt: float


@dataclass(frozen=True)
class RolloutResult:
    """Forward-simulation output for ``G`` candidates over ``H`` steps (world frame).

    Attributes:
        states: ``(G, H+1, 4)`` x, y, heading, speed; index 0 is the current state.
        neighbour_states: ``(N, H+1, 4)`` the neighbours' forecast.
        collision: ``(G, H)`` bool, overlap with an (inflated) neighbour box at step ``t+1``.
        offroad: ``(G, H)`` bool, centre outside the drivable area.
        longitudinal_acceleration: ``(G, H)`` applied acceleration [m/s2].
        lateral_acceleration: ``(G, H)`` speed x yaw rate [m/s2].
        yaw_acceleration: ``(G, H)`` [rad/s2].
        speed: ``(G, H)`` speed after the step [m/s].
        lateral_offset: ``(G, H)`` signed offset from the candidate's reference line (left > 0) [m].
        heading_error: ``(G, H)`` heading minus the line's heading, wrapped to (-pi, pi] [rad].
        rewards: ``(G, H)`` state-wise rewards.
        returns: ``(G,)`` discounted returns, stopped after the first collision step (inclusive).
        first_collision: ``(G,)`` index of the first collision step, -1 without collision.
        reference_line: ``(G,)`` index of the reference line each candidate was scored against.
    """

    states: np.ndarray
    neighbour_states: np.ndarray
    collision: np.ndarray
    offroad: np.ndarray
    longitudinal_acceleration: np.ndarray
    lateral_acceleration: np.ndarray
    yaw_acceleration: np.ndarray
    speed: np.ndarray
    lateral_offset: np.ndarray
    heading_error: np.ndarray
    rewards: np.ndarray
    returns: np.ndarray
    first_collision: np.ndarray
    reference_line: np.ndarray


def discounted_returns(rewards: np.ndarray, collision: np.ndarray, gamma: float) -> np.ndarray:
    """``sum_t gamma^t r_t`` over ``(G, H)`` rewards, counting steps up to the first collision (inclusive)."""
    before = np.cumsum(collision, axis=1) - collision  # collisions strictly before t
    alive = before == 0
    discount = gamma ** np.arange(rewards.shape[1])
    return (rewards * alive * discount).sum(axis=1)


def forward_simulate(snapshot: SceneSnapshot, trajectories: np.ndarray, lines: np.ndarray, line_valid: np.ndarray,
                     line_mask: np.ndarray, drivable: DrivableArea, reward_model: RewardModel,
                     config: ForwardConfig = ForwardConfig(), gains: TrackingGains | None = None,
                     line_of: np.ndarray | None = None) -> RolloutResult:
    """Roll out candidate trajectories of one vehicle (see the module docstring).

    Args:
        snapshot: the scene.
        trajectories: ``(G, T, 2 | 6)`` world-frame candidates, point ``t`` at time ``(t + 1) dt``;
            ``T >= horizon``.
        lines: ``(R, P, 4)`` the vehicle's reference lines (world frame).
        line_valid: ``(R, P)`` mask of the lines' valid points.
        line_mask: ``(R,)`` mask of the valid lines.
        drivable: the road network's drivable area.
        reward_model: the state-wise reward model.
        config: horizon, discount, box inflation, neighbour radius.
        gains: the tracking controller (the closed loop's).
        line_of: ``(G,)`` reference line of each candidate; default the nearest valid line.

    Returns:
        A :class:`RolloutResult`.
    """
    gains = gains if gains is not None else TrackingGains()
    traj = np.asarray(trajectories, dtype=np.float64)
    if traj.ndim != 3 or traj.shape[2] not in (2, 6) or traj.shape[1] < config.horizon:
        raise ValueError(f"trajectories must have shape (G, T >= {config.horizon}, 2 | 6), got {traj.shape}")
    if not np.all(np.isfinite(traj)):
        raise ValueError("trajectories contain NaN or inf")
    if not np.any(line_mask):
        raise ValueError("at least one valid reference line is needed")
    g_count, horizon, dt = traj.shape[0], config.horizon, snapshot.dt
    if line_of is None:
        line_of = nearest_lines(np.ascontiguousarray(traj), np.ascontiguousarray(lines, dtype=np.float64),
                                np.ascontiguousarray(line_valid, dtype=np.bool_),
                                np.ascontiguousarray(line_mask, dtype=np.bool_), 8)
    line_of = np.asarray(line_of, dtype=np.int64)
    if line_of.shape != (g_count,) or not np.all(line_mask[line_of]):
        raise ValueError("line_of must give a valid reference line index for every candidate")

    # --- neighbours: once for all candidates --------------------------------------------------------
    near = np.linalg.norm(snapshot.neighbours[:, :2] - snapshot.ego[:2], axis=1) <= config.neighbour_radius
    nb = snapshot.neighbours[near]
    nb_size = snapshot.neighbour_size[near]
    nb_states = forecast(np.ascontiguousarray(nb, dtype=np.float64), horizon, float(dt),
                         np.ascontiguousarray(nb_size[:, 0], dtype=np.float64))  # [N, H+1, 4]

    # --- the CBV: compiled loop over candidates and steps ------------------------------------------
    length, width = float(snapshot.ego_size[0]), float(snapshot.ego_size[1])
    states, acc_log = rollout(np.ascontiguousarray(snapshot.ego, dtype=np.float64), np.ascontiguousarray(traj),
                              float(snapshot.tracking.integral[0]), float(snapshot.tracking.previous_error[0]),
                              float(dt), gains_array(gains), length, horizon)

    # --- per-step features on the rollout ------------------------------------------------------------
    nxt = states[:, 1:]  # [G, H, 4]
    yaw_rate = wrap_angle(np.diff(states[:, :, 2], axis=1)) / dt  # [G, H]
    prev_yaw = np.concatenate([np.full((g_count, 1), snapshot.ego_yaw_rate), yaw_rate[:, :-1]], axis=1)
    yaw_acc = (yaw_rate - prev_yaw) / dt
    lat_acc = nxt[..., 3] * yaw_rate  # speed after the step, as in the closed loop's features
    if len(nb):
        collision = rollout_collisions(states, length, width, nb_states, np.ascontiguousarray(nb_size[:, 0]),
                                       np.ascontiguousarray(nb_size[:, 1]), float(config.inflation))
    else:
        collision = np.zeros((g_count, horizon), dtype=bool)
    offroad = ~drivable.is_drivable(nxt[..., :2])
    offset, error = line_errors(states, np.ascontiguousarray(lines, dtype=np.float64),
                                np.ascontiguousarray(line_valid, dtype=np.bool_), line_of)
    features = StepFeatures(collision=collision, offroad=offroad, speed=nxt[..., 3],
                            acceleration=np.hypot(acc_log, lat_acc), yaw_acceleration=yaw_acc,
                            heading_error=error, lateral_offset=offset)
    rewards = reward_model(features)
    first = np.where(collision.any(axis=1), np.argmax(collision, axis=1), -1)
    return RolloutResult(states=states, neighbour_states=nb_states, collision=collision, offroad=offroad,
                         longitudinal_acceleration=acc_log, lateral_acceleration=lat_acc, yaw_acceleration=yaw_acc,
                         speed=nxt[..., 3], lateral_offset=offset, heading_error=error, rewards=rewards,
                         returns=discounted_returns(rewards, collision, config.gamma), first_collision=first,
                         reference_line=line_of)



@dataclass(frozen=True)
class PendingRollout:
    """The inputs of one :func:`forward_simulate` call, taken from the scene as it was
    (:meth:`rift_env.envs.core.RiftSimulation.prepare_rollout`): :meth:`run` gives the result the call
    would have given then, whatever the world has done since. The arrays are the caller's copies; the
    drivable area, reward model and gains are the env's (immutable) ones."""

    snapshot: SceneSnapshot
    trajectories: np.ndarray
    """``(G, T, 2 | 6)`` world-frame candidates."""
    lines: np.ndarray
    line_valid: np.ndarray
    line_mask: np.ndarray
    drivable: DrivableArea
    reward_model: RewardModel
    config: ForwardConfig
    gains: TrackingGains
    line_of: np.ndarray | None = None

    def run(self) -> RolloutResult:
        """The forward simulation of these inputs."""
        return forward_simulate(self.snapshot, self.trajectories, self.lines, self.line_valid, self.line_mask,
                                self.drivable, self.reward_model, self.config, self.gains, line_of=self.line_of)
