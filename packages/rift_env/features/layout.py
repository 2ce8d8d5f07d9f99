"""Observation layouts: how the arrays of :mod:`rift_env.features.observation` reach the agent.

``observation_layout`` (a field of :class:`~rift_env.config.ObservationConfig`):

* ``"nested"``: a ``Dict`` of the arrays in their own shapes (SPEC section 5);
* ``"flat"``: the same ``Dict`` with every array flattened to one dimension (row-major), as
  Stable-Baselines3 expects of ``Dict`` entries;
* ``"box"``: one ``float32`` ``Box`` vector, for libraries that take a single array (SuperSuit's
  ``black_death_v3`` and vector envs, RLlib's default encoders, TorchRL MLPs). It is the flat arrays
  concatenated in this order (:func:`box_fields` gives each one's slice):

  ============================== ===================== ==========================================
  field                          shape                 present
  ============================== ===================== ==========================================
  ``active``                     ``(1,)``              with ``agent_ids="slots"`` only
  ``agent_history``              ``(A, T, 8)``         always
  ``agent_history_mask``         ``(A, T)``            always
  ``agent_mask``                 ``(A,)``              always
  ``agent_category``             ``(A,)``              always
  ``current_state``              ``(4,)``              always
  ``map``                        ``(P, K, 7)``         always
  ``map_mask``                   ``(P,)``              always
  ``reference_lines``            ``(R, N, 4)``         always
  ``reference_lines_mask``       ``(R,)``              always
  ``reference_line_points_mask`` ``(R, N)``            always
  ``candidates``                 ``(G, trajectory_length, 2)`` ``action_type="candidates"``
  ``candidates_mask``            ``(G,)``              ``action_type="candidates"``
  ============================== ===================== ==========================================

  :func:`split_box` turns such a vector (or a batch of them) back into the nested arrays.

With ``agent_ids="slots"`` every layout also carries ``active`` (1 when the slot holds a CBV, 0 for
an empty slot, whose other entries are then all zero).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import cast

import numpy as np
from gymnasium import spaces

ACTIVE = "active"
NESTED_ORDER = ("agent_history", "agent_history_mask", "agent_mask", "agent_category", "current_state", "map",
                "map_mask", "reference_lines", "reference_lines_mask", "reference_line_points_mask", "candidates",
                "candidates_mask")
"""The order of the fields in the ``"box"`` layout (after ``active``, when present)."""


@dataclass(frozen=True)
class BoxField:
    """One array in the ``"box"`` layout: ``vector[start:stop]`` reshaped to ``shape``."""

    name: str
    shape: tuple[int, ...]
    start: int
    stop: int


def with_active(nested: spaces.Dict) -> spaces.Dict:
    """The nested space with the ``active`` flag of the slots (``Box(0, 1, (1,))``) first."""
    return spaces.Dict({ACTIVE: spaces.Box(0.0, 1.0, (1,), np.float32), **nested.spaces})


def _ordered(keys) -> list[str]:
    known = [ACTIVE, *NESTED_ORDER]
    unknown = sorted(set(keys) - set(known))
    if unknown:
        raise ValueError(f"observation fields {unknown} have no place in the 'box' layout; known: {known}")
    return [k for k in known if k in keys]


def box_fields_of(nested: spaces.Dict) -> tuple[BoxField, ...]:
    """The slices of the ``"box"`` layout of a nested observation space."""
    out, start = [], 0
    for name in _ordered(nested.spaces):
        shape = tuple(cast(spaces.Box, nested[name]).shape)
        size = int(np.prod(shape, dtype=np.int64))
        out.append(BoxField(name, shape, start, start + size))
        start += size
    return tuple(out)


def layout_space(layout: str, nested: spaces.Dict) -> spaces.Space:
    """The observation space of ``layout`` ("nested", "flat" or "box") for a nested ``Dict`` of ``Box``."""
    if layout == "nested":
        return nested
    if layout == "flat":
        boxes = cast("dict[str, spaces.Box]", nested.spaces)
        return spaces.Dict({k: spaces.Box(s.low.reshape(-1), s.high.reshape(-1), dtype=np.float32)
                            for k, s in boxes.items()})
    if layout == "box":
        names = _ordered(nested.spaces)
        boxes = cast("dict[str, spaces.Box]", nested.spaces)
        low = np.concatenate([boxes[k].low.reshape(-1) for k in names]).astype(np.float32)
        high = np.concatenate([boxes[k].high.reshape(-1) for k in names]).astype(np.float32)
        return spaces.Box(low, high, dtype=np.float32)
    raise ValueError(f"observation_layout must be 'nested', 'flat' or 'box', got {layout!r}")


def apply_layout(layout: str, arrays: dict[str, np.ndarray]) -> dict[str, np.ndarray] | np.ndarray:
    """A nested observation (``dict`` of arrays) in ``layout``."""
    if layout == "nested":
        return arrays
    if layout == "flat":
        return {k: v.reshape(-1) for k, v in arrays.items()}
    if layout == "box":
        return np.concatenate([np.asarray(arrays[k], np.float32).reshape(-1) for k in _ordered(arrays)])
    raise ValueError(f"observation_layout must be 'nested', 'flat' or 'box', got {layout!r}")


def split_box(fields: tuple[BoxField, ...], vector) -> dict[str, np.ndarray]:
    """The nested arrays of a ``"box"`` observation ``(..., D)`` (views; leading batch dimensions kept).

    Args:
        fields: :func:`box_fields` of the env's config (or :func:`box_fields_of` its nested space).
        vector: one observation ``(D,)`` or a batch ``(..., D)``.

    Raises:
        ValueError: when the last dimension is not the layout's size.
    """
    arr = np.asarray(vector)
    size = fields[-1].stop if fields else 0
    if arr.ndim < 1 or arr.shape[-1] != size:
        raise ValueError(f"a 'box' observation of this config has {size} elements in its last dimension, "
                         f"got shape {arr.shape}")
    lead = arr.shape[:-1]
    return {f.name: arr[..., f.start:f.stop].reshape(*lead, *f.shape) for f in fields}


def box_fields(cfg) -> tuple[BoxField, ...]:
    """The slices of the ``"box"`` layout for an :class:`~rift_env.config.EnvConfig` (whatever its
    ``observation_layout``), in the order of the module table."""
    from rift_env.features.observation import agent_nested_space

    return box_fields_of(agent_nested_space(cfg))
