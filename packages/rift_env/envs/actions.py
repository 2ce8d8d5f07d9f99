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
naming the agent (and the first bad index); nothing is clipped silently. The same checks apply to the
outputs of the policies given to the environments (``av_policy``, ``background_cbv_policy``,
``candidate_generator``, see :mod:`rift_env.config.policies` and :func:`validate_candidates`), whose
errors name the callable.
"""

from __future__ import annotations

import numpy as np
from gymnasium import spaces

from rift_env.config import TRAJECTORY_POSITION_BOUND, EnvConfig
from rift_env.sim.geometry import from_frame, rotate

TRAJECTORY_SPEED_BOUND = 50.0  # [m/s] bound of trajectory velocity channels


def trajectory_space(length: int, channels: int) -> spaces.Box:
    """The trajectory action space: ``(length, channels)`` points in the vehicle frame, positions within
    :data:`TRAJECTORY_POSITION_BOUND` [m], headings as cos/sin in [-1, 1] and velocities within
    :data:`TRAJECTORY_SPEED_BOUND` [m/s] (the first ``channels`` of x, y, cos, sin, vx, vy)."""
    low = np.array([-TRAJECTORY_POSITION_BOUND] * 2 + [-1.0] * 2 + [-TRAJECTORY_SPEED_BOUND] * 2, np.float32)
    return spaces.Box(np.broadcast_to(low[:channels], (length, channels)).copy(),
                      np.broadcast_to(-low[:channels], (length, channels)).copy(), dtype=np.float32)


def continuous_space() -> spaces.Box:
    """The continuous action space: ``(2,)`` acceleration and steering in [-1, 1]."""
    return spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)


def action_space(cfg: EnvConfig, action_type: str | None = None) -> spaces.Space:
    """The action space of ``action_type`` (None: the config's ``action_type``).

    Raises:
        ValueError: for an unknown action type.
    """
    action_type = action_type or cfg.action.action_type
    if action_type == "trajectory":
        return trajectory_space(cfg.action.trajectory_length, cfg.action.trajectory_channels)
    if action_type == "continuous":
        return continuous_space()
    if action_type == "candidates":
        return spaces.Discrete(cfg.num_candidates)
    raise ValueError(f"action_type must be 'trajectory', 'candidates' or 'continuous', got {action_type!r}")


def _where(bad: np.ndarray) -> str:
    """The first index of a boolean array where it is True, as ``"index 3"`` or ``"index (3, 1)"``."""
    index = tuple(int(i) for i in np.argwhere(bad)[0])
    return f"index {index[0]}" if len(index) == 1 else f"index {index}"


def check_trajectory_values(what: str, arr: np.ndarray) -> None:
    """Check the values of trajectories ``(..., T, 2 | 6)``: finite, points within
    +-:data:`TRAJECTORY_POSITION_BOUND` m, headings' cos and sin in [-1, 1], velocities within
    +-:data:`TRAJECTORY_SPEED_BOUND` m/s. Errors start with ``what`` and give the first bad index."""
    finite = np.isfinite(arr)
    if not np.all(finite):
        raise ValueError(f"{what} contains NaN or inf at {_where(~finite)}")
    far = np.abs(arr[..., :2]) > TRAJECTORY_POSITION_BOUND
    if np.any(far):
        raise ValueError(f"{what} has points beyond +-{TRAJECTORY_POSITION_BOUND} m at {_where(far)}")
    if arr.shape[-1] == 6:
        bad_heading = np.abs(arr[..., 2:4]) > 1.0
        if np.any(bad_heading):
            raise ValueError(f"{what}: channels 2-3 (cos, sin of the heading) must lie in [-1, 1], "
                             f"not at {_where(bad_heading)} (channel offset 2)")
        fast = np.abs(arr[..., 4:6]) > TRAJECTORY_SPEED_BOUND
        if np.any(fast):
            raise ValueError(f"{what} has velocities beyond +-{TRAJECTORY_SPEED_BOUND} m/s at {_where(fast)} "
                             "(channel offset 4)")


def _numeric(what: str, action, expected: str) -> np.ndarray:
    try:
        arr = np.asarray(action, dtype=np.float64)
    except (TypeError, ValueError, OverflowError) as exc:
        raise ValueError(f"{what} must be a numeric array of shape {expected}: {exc}") from None
    return arr


def validate_trajectory(agent: str, action, length: int, batched: bool = False, what: str | None = None
                        ) -> np.ndarray:
    """Check a trajectory action ``(T, 2 | 6)`` (or, with ``batched``, a stack ``(G, T, 2 | 6)`` of
    them) and return it as a new float64 array.

    Args:
        agent: who the action is for, as it appears in error messages.
        action: the action.
        length: ``T``.
        batched: a stack of trajectories.
        what: the subject of error messages (default ``"action of <agent>"``), e.g. naming the
            callable that produced it.
    """
    what = what or (f"trajectories of {agent}" if batched else f"action of {agent}")
    expected = f"(G, {length}, 2 | 6)" if batched else f"({length}, 2) or ({length}, 6)"
    arr = _numeric(what, action, expected)
    if arr.ndim != (3 if batched else 2) or arr.shape[-2:] not in ((length, 2), (length, 6)):
        raise ValueError(f"{what} must have shape {expected}, got {arr.shape}")
    check_trajectory_values(what, arr)
    return arr.copy() if arr is action else arr


def validate_continuous(agent: str, action, what: str | None = None) -> np.ndarray:
    """Check a continuous action: ``(2,)`` finite values in ``[-1, 1]``; return it as ``float64 (2,)``."""
    what = what or f"action of {agent}"
    arr = _numeric(what, action, "(2,)")
    if arr.shape != (2,):
        raise ValueError(f"{what} must have shape (2,), got {arr.shape}")
    finite = np.isfinite(arr)
    if not np.all(finite):
        raise ValueError(f"{what} contains NaN or inf at {_where(~finite)}")
    if np.any(np.abs(arr) > 1.0 + 1e-6):
        raise ValueError(f"{what} must lie in [-1, 1], got {arr.tolist()}")
    return arr.copy() if arr is action else arr


def validate_candidate_index(agent: str, action, count: int) -> int:
    """Check a ``"candidates"`` action: an integer index in ``[0, count)`` (a Python or numpy integer,
    or a one-element integer array; not bool, not a float)."""
    arr = np.asarray(action)
    if arr.shape not in ((), (1,)) or not np.issubdtype(arr.dtype, np.integer):
        raise ValueError(f"action of {agent} must be an integer candidate index in [0, {count}), got {action!r}")
    index = int(arr.reshape(()))
    if not 0 <= index < count:
        raise ValueError(f"action of {agent} must be a candidate index in [0, {count}), got {index}")
    return index


def validate_candidates(trajectories, mask, count: int, length: int, source: str = "candidate_generator"
                        ) -> tuple[np.ndarray, np.ndarray]:
    """Check the output of a candidate generator and return ``(trajectories float64 (G, T, C),
    mask float32 (G,))``.

    Trajectories are checked as trajectory actions (shape ``(count, length, 2 | 6)``, finite, within
    the action space's bounds, every row executable). The mask must have shape ``(count,)`` and hold
    only 0 and 1 (booleans or numbers): it flags which candidates are distinct options, and a
    fraction would mean something different to a planner that thresholds at 0 and one at 0.5, so it
    is refused rather than rounded. At least one candidate must be valid (mask 1).

    Raises:
        ValueError: naming ``source`` and the field, e.g. ``"candidate_generator returned a mask with
            NaN at index 3"``.
    """
    expected = f"({count}, {length}, 2 | 6)"
    traj = _numeric(f"{source} returned trajectories that", trajectories, expected)
    if traj.shape not in ((count, length, 2), (count, length, 6)):
        raise ValueError(f"{source} must return trajectories of shape {expected}, got {traj.shape}")
    check_trajectory_values(f"{source} returned trajectories that", traj)
    if isinstance(mask, np.ndarray) and mask.dtype == np.bool_:
        mask = mask.astype(np.float64)
    m = _numeric(f"{source} returned a mask that", mask, f"({count},)")
    if m.shape != (count,):
        raise ValueError(f"{source} must return a mask of shape ({count},), got {m.shape}")
    finite = np.isfinite(m)
    if not np.all(finite):
        raise ValueError(f"{source} returned a mask with NaN or inf at {_where(~finite)}")
    binary = (m == 0.0) | (m == 1.0)
    if not np.all(binary):
        k = int(np.argmin(binary))
        raise ValueError(f"{source} returned a mask with {float(m[k])!r} at index {k}; mask values must be 0 or 1")
    if not np.any(m == 1.0):
        raise ValueError(f"{source} returned a mask without any valid candidate (all zeros)")
    return (traj.copy() if traj is trajectories else traj), m.astype(np.float32)


def validate_line_of(agent: str, line_of, count: int, line_mask: np.ndarray) -> np.ndarray:
    """Check ``line_of`` of a forward simulation: ``(count,)`` integers indexing valid reference lines
    (``line_mask`` ``(R,)`` bool); return it as int64."""
    arr = np.asarray(line_of)
    if arr.shape != (count,):
        raise ValueError(f"line_of for {agent} must have shape ({count},) (one line per candidate), got {arr.shape}")
    if not (np.issubdtype(arr.dtype, np.integer) or (arr.size == 0 and arr.dtype == np.float64)):
        raise ValueError(f"line_of for {agent} must hold integers, got dtype {arr.dtype}")
    arr = arr.astype(np.int64)
    r = len(line_mask)
    outside = (arr < 0) | (arr >= r)
    if np.any(outside):
        k = int(np.argmax(outside))
        raise ValueError(f"line_of for {agent} must index reference lines in [0, {r}), got {int(arr[k])} at index {k}")
    padded = ~np.asarray(line_mask, dtype=bool)[arr]
    if np.any(padded):
        k = int(np.argmax(padded))
        valid = np.flatnonzero(line_mask).tolist()
        raise ValueError(f"line_of for {agent} names padded reference line {int(arr[k])} at index {k}; "
                         f"valid lines: {valid}")
    return arr


def trajectory_to_world(traj: np.ndarray, position: np.ndarray, heading: float) -> np.ndarray:
    """Vehicle-frame trajectories ``(..., T, C)`` in the world frame (positions, headings and velocities;
    :func:`rift_env.sim.geometry.from_frame` and :func:`~rift_env.sim.geometry.rotate`)."""
    out = traj.copy()
    out[..., :2] = from_frame(traj[..., :2], position, heading)
    if traj.shape[-1] >= 4:
        out[..., 2:4] = rotate(traj[..., 2:4], heading)
    if traj.shape[-1] >= 6:
        out[..., 4:6] = rotate(traj[..., 4:6], heading)
    return out
