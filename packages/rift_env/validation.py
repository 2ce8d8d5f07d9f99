"""Checks shared by the frozen configs: each raises :class:`ValueError` naming the field.

Numbers may be Python or numpy scalars (``np.int64(24)``, ``np.float32(0.1)``); booleans are never
numbers here, and integer fields take integers only (``2.0`` is refused). The checks return the value
as a plain Python type, which configs store with :func:`store_field`.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Mapping
from typing import Any


def as_float(name: str, value: Any) -> float:
    """``value`` as a finite Python float; any real number (``int``, ``float``, numpy scalars) but bool."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ValueError(f"{name} must be a finite real number, got {value!r} ({type(value).__name__})")
    try:
        out = float(value)
    except (OverflowError, ValueError, TypeError):
        out = math.inf
    if not math.isfinite(out):
        shown = repr(value) if len(repr(value)) <= 40 else f"{repr(value)[:37]}..."
        raise ValueError(f"{name} must be a finite real number, got {shown}")
    return out


def check_range(name: str, value: Any, low: float | None = None, high: float | None = None,
                 *, low_open: bool = False) -> float:
    """Check a real number against ``[low, high]`` (``(low, high]`` with ``low_open``); return it as float."""
    x = as_float(name, value)
    if low is not None and (x < low or (low_open and x == low)):
        bound = f"> {low}" if low_open else f">= {low}"
        raise ValueError(f"{name} must be {bound}, got {value!r}")
    if high is not None and x > high:
        raise ValueError(f"{name} must be <= {high}, got {value!r}")
    return x


def check_int(name: str, value: Any, low: int, high: int | None = None) -> int:
    """Check an integer (``int`` or a numpy integer, not bool, not a float such as ``2.0``) against
    ``[low, high]``; return it as a Python int."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise ValueError(f"{name} must be an integer, got {value!r} ({type(value).__name__})")
    x = int(value)
    if x < low or (high is not None and x > high):
        allowed = f"in [{low}, {high}]" if high is not None else f">= {low}"
        raise ValueError(f"{name} must be an integer {allowed}, got {x}")
    return x


def check_interval(name: str, value: Any, low: float, high: float | None = None) -> tuple[float, float]:
    """Check a ``(low, high)`` pair of real numbers within ``[low, high]``; return it as a tuple of floats."""
    if not (isinstance(value, (tuple, list)) and len(value) == 2):
        raise ValueError(f"{name} must be a (low, high) pair, got {value!r}")
    pair = (check_range(f"{name}[0]", value[0], low, high), check_range(f"{name}[1]", value[1], low, high))
    if pair[0] > pair[1]:
        raise ValueError(f"{name} must satisfy low <= high, got {value!r}")
    return pair


def check_choice(name: str, value: Any, choices: tuple) -> Any:
    """Check that ``value`` is one of ``choices`` (same type: ``2.0`` is not the integer choice ``2``)."""
    for choice in choices:
        if type(choice) is str and isinstance(value, str) and value == choice:
            return choice
        if type(choice) is int and isinstance(value, numbers.Integral) and not isinstance(value, bool) \
                and int(value) == choice:
            return choice
    raise ValueError(f"{name} must be one of {list(choices)}, got {value!r}")


def check_callable(name: str, value: Any) -> None:
    """Raise :class:`ValueError` unless ``value`` is callable or None (``name`` in the message)."""
    if value is not None and not callable(value):
        raise ValueError(f"{name} must be a callable or None, got {value!r}")


def store_field(obj: Any, name: str, value: Any) -> None:
    """Store a checked value on a frozen dataclass (plain Python types only)."""
    object.__setattr__(obj, name, value)




class FrozenDict(dict):
    """A dict that refuses changes: the mapping fields of frozen configs (keyword overrides).

    It is a ``dict`` for every reader (``json``, ``dataclasses.asdict``, ``**`` unpacking) and pickles
    and copies as one; every mutating method raises ``TypeError``.
    """

    def _refuse(self, *args: Any, **kwargs: Any) -> None:
        raise TypeError(f"this mapping is part of a frozen config and cannot be changed: {dict(self)!r}")

    __setitem__ = __delitem__ = __ior__ = clear = pop = popitem = setdefault = update = _refuse  # type: ignore[assignment]

    def __reduce__(self) -> tuple[type, tuple[dict]]:
        return type(self), (dict(self),)


def frozen_mapping(name: str, value: Any) -> FrozenDict:
    """``value`` (a mapping with string keys) as a :class:`FrozenDict`, for a frozen config's field ``name``.

    Raises:
        ValueError: for a value that is not a mapping or a key that is not a string.
    """
    if not isinstance(value, Mapping):
        raise ValueError(f"{name} must be a mapping of keyword overrides, got {value!r}")
    bad = [k for k in value if not isinstance(k, str)]
    if bad:
        raise ValueError(f"{name} must have string keys, got {bad!r}")
    return value if isinstance(value, FrozenDict) else FrozenDict(value)
