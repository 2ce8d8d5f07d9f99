"""Oriented-box overlap by the separating-axis theorem, vectorised over any batch shape."""

from __future__ import annotations

import numpy as np


def box_corners(x: np.ndarray, y: np.ndarray, heading: np.ndarray, length: np.ndarray | float,
                width: np.ndarray | float) -> np.ndarray:
    """Corners ``(..., 4, 2)`` of oriented boxes centred at ``(x, y)``, counter-clockwise."""
    c, s = np.cos(heading), np.sin(heading)
    hl, hw = np.asarray(length) / 2.0, np.asarray(width) / 2.0
    ex = np.stack([c * hl, s * hl], axis=-1)  # half-length axis
    ey = np.stack([-s * hw, c * hw], axis=-1)  # half-width axis
    centre = np.stack([x, y], axis=-1)
    return np.stack([centre + ex + ey, centre - ex + ey, centre - ex - ey, centre + ex - ey], axis=-2)


def boxes_overlap(x1: np.ndarray, y1: np.ndarray, h1: np.ndarray, l1: np.ndarray | float, w1: np.ndarray | float,
                  x2: np.ndarray, y2: np.ndarray, h2: np.ndarray, l2: np.ndarray | float, w2: np.ndarray | float,
                  ) -> np.ndarray:
    """Whether oriented boxes overlap (touching counts), elementwise over broadcast shapes.

    Separating-axis test on the two boxes' four edge normals: the boxes are disjoint iff on some axis
    the distance of the centres' projections exceeds the sum of the projected half-extents.
    """
    d = np.stack([np.asarray(x2) - x1, np.asarray(y2) - y1], axis=-1)
    axes = []
    for h in (h1, h2):
        c, s = np.cos(h), np.sin(h)
        axes.append(np.stack([c, s], axis=-1))
        axes.append(np.stack([-s, c], axis=-1))
    half = []
    for h, length, width in ((h1, l1, w1), (h2, l2, w2)):
        c, s = np.cos(h), np.sin(h)
        half.append((np.stack([c, s], axis=-1) * (np.asarray(length) / 2.0)[..., None],
                     np.stack([-s, c], axis=-1) * (np.asarray(width) / 2.0)[..., None]))
    separated = np.zeros(np.broadcast(np.asarray(x1), np.asarray(x2)).shape, dtype=bool)
    for axis in axes:
        dist = np.abs(np.sum(d * axis, axis=-1))
        reach = sum(np.abs(np.sum(vec * axis, axis=-1)) for pair in half for vec in pair)
        separated |= dist > reach
    return ~separated
