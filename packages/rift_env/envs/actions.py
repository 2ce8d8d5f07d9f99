"""Action spaces, validation and conversion to controls (SPEC section 6).

* ``"trajectory"``: ``(T, 2)`` (x, y) or ``(T, 6)`` (x, y, cos, sin, vx, vy) in the vehicle's frame,
  point ``t`` at time ``(t + 1) dt``. The tracking controller follows the path of the (x, y) points;
  the velocity channels, when given, set its speed reference; the heading channels are carried into
  the world frame with the rest (for rendering and logging) but do not steer: the path comes from the
  points.
* ``"candidates"``: ``Discrete(G)``, the index of one of the ``G`` candidates in the observation; it
  is executed as a trajectory action. Indices of padded candidates execute the trajectory shown at
  that index (a copy of a valid one).
* ``"continuous"``: ``(2,)`` in ``[-1, 1]``: acceleration and steering as fractions of
  ``max_acceleration`` and ``max_steering``.

Every action is checked: wrong shape, NaN, inf or values outside the space raise :class:`ValueError`
naming the agent; nothing is clipped silently.
"""

from __future__ import annotations

import numpy as np
from gymnasium import spaces

from rift_env.config import EnvConfig

TRAJECTORY_POSITION_BOUND = 400.0  # [m] bound of trajectory points in the vehicle frame
TRAJECTORY_SPEED_BOUND = 50.0  # [m/s] bound of trajectory velocity channels


def trajectory_space(length: int, channels: int) -> spaces.Box:
    low = np.array([-TRAJECTORY_POSITION_BOUND] * 2 + [-1.0] * 2 + [-TRAJECTORY_SPEED_BOUND] * 2, np.float32)
    return spaces.Box(np.broadcast_to(low[:channels], (length, channels)).copy(),
                      np.broadcast_to(-low[:channels], (length, channels)).copy(), dtype=np.float32)


def continuous_space() -> spaces.Box:
    return spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)


def action_space(cfg: EnvConfig, action_type: str | None = None) -> spaces.Space:
    action_type = action_type or cfg.action_type
    if action_type == "trajectory":
        return trajectory_space(cfg.trajectory_length, cfg.trajectory_channels)
    if action_type == "continuous":
        return continuous_space()
    if action_type == "candidates":
        return spaces.Discrete(cfg.num_candidates)
    raise ValueError(f"action_type must be 'trajectory', 'candidates' or 'continuous', got {action_type!r}")


def validate_trajectory(agent: str, action, length: int, batched: bool = False) -> np.ndarray:
    """Check a trajectory action ``(T, 2 | 6)`` (or, with ``batched``, a stack ``(G, T, 2 | 6)`` of
    them) and return it as float64."""
    what = f"trajectories of {agent}" if batched else f"action of {agent}"
    expected = f"(G, {length}, 2 | 6)" if batched else f"({length}, 2) or ({length}, 6)"
    try:
        arr = np.asarray(action, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{what} must be a numeric array of shape {expected}: {exc}") from None
    if arr.ndim != (3 if batched else 2) or arr.shape[-2:] not in ((length, 2), (length, 6)):
        raise ValueError(f"{what} must have shape {expected}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{what} contains NaN or inf")
    if np.any(np.abs(arr[..., :2]) > TRAJECTORY_POSITION_BOUND):
        raise ValueError(f"{what} has points beyond +-{TRAJECTORY_POSITION_BOUND} m")
    if arr.shape[-1] == 6:
        if np.any(np.abs(arr[..., 2:4]) > 1.0):
            raise ValueError(f"{what}: channels 2-3 (cos, sin of the heading) must lie in [-1, 1]")
        if np.any(np.abs(arr[..., 4:6]) > TRAJECTORY_SPEED_BOUND):
            raise ValueError(f"{what} has velocities beyond +-{TRAJECTORY_SPEED_BOUND} m/s")
    return arr


def validate_continuous(agent: str, action) -> np.ndarray:
    """Check a continuous action and return it as ``float64 (2,)``."""
    try:
        arr = np.asarray(action, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"action of {agent} must be a numeric array of shape (2,): {exc}") from None
    if arr.shape != (2,):
        raise ValueError(f"action of {agent} must have shape (2,), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"action of {agent} contains NaN or inf")
    if np.any(np.abs(arr) > 1.0 + 1e-6):
        raise ValueError(f"action of {agent} must lie in [-1, 1], got {arr.tolist()}")
    return arr


def validate_candidate_index(agent: str, action, count: int) -> int:
    """Check a ``"candidates"`` action: an integer index in ``[0, count)``."""
    arr = np.asarray(action)
    if arr.shape not in ((), (1,)) or not np.issubdtype(arr.dtype, np.integer):
        raise ValueError(f"action of {agent} must be an integer candidate index in [0, {count}), got {action!r}")
    index = int(arr.reshape(()))
    if not 0 <= index < count:
        raise ValueError(f"action of {agent} must be a candidate index in [0, {count}), got {index}")
    return index


def trajectory_to_world(traj: np.ndarray, position: np.ndarray, heading: float) -> np.ndarray:
    """Vehicle-frame trajectories ``(..., T, C)`` in the world frame (positions, headings and velocities)."""
    c, s = np.cos(heading), np.sin(heading)
    rot = np.array([[c, -s], [s, c]])
    out = traj.copy()
    out[..., :2] = traj[..., :2] @ rot.T + position
    if traj.shape[-1] >= 4:
        out[..., 2:4] = traj[..., 2:4] @ rot.T
    if traj.shape[-1] >= 6:
        out[..., 4:6] = traj[..., 4:6] @ rot.T
    return out
