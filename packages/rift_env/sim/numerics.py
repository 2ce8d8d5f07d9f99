"""Whether numpy's math functions give libm's floats on this machine.

The compiled kernels (numba) call libm's ``pow``, ``atan2``, ``asin``, ...; the python backend calls
numpy's, through highway-env. Where the two agree (the x86-64 CPUs without AVX-512 the tests ran on),
the compiled traffic core reproduces the python backend float for float. On CPUs with AVX-512, numpy
dispatches some of them to its own X86_V4 loops, which differ from libm in the last bit: each backend
stays deterministic, but their trajectories drift apart (about 1e-9 m in 100 steps), and an episode
may eventually take another turn. ``NPY_DISABLE_CPU_FEATURES=X86_V4``, set before numpy is imported,
turns that dispatch off.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

PROBED: dict[str, tuple[Callable[..., np.ndarray], Callable[..., float], int]] = {
    "power": (np.power, math.pow, 2),
    "arctan2": (np.arctan2, math.atan2, 2),
    "arcsin": (np.arcsin, math.asin, 1),
    "arctan": (np.arctan, math.atan, 1),
    "tan": (np.tan, math.tan, 1),
    "exp": (np.exp, math.exp, 1),
    "sin": (np.sin, math.sin, 1),
    "cos": (np.cos, math.cos, 1),
}
"""numpy's function, libm's (through :mod:`math`) and the number of arguments of the probed functions."""


def numpy_libm_mismatches(samples: int = 512) -> dict[str, int]:
    """For each function of :data:`PROBED`, on how many of ``samples`` fixed arguments in (-1, 1)
    (positive bases and exponents in [2, 6] for ``power``) numpy's value differs from libm's."""
    rng = np.random.default_rng(0)
    x, y = rng.uniform(-0.999, 0.999, samples), rng.uniform(-0.999, 0.999, samples)
    out = {}
    for name, (numpy_fn, libm_fn, arity) in PROBED.items():
        if name == "power":
            args = [np.abs(x) + 1e-3, 2.0 + 2.0 * (y + 1.0)]
        else:
            args = [x, y][:arity]
        got = numpy_fn(*args)
        expected = np.array([libm_fn(*(float(a[n]) for a in args)) for n in range(samples)])
        out[name] = int(np.count_nonzero(got != expected))
    return out


def numpy_math_is_libm(samples: int = 512) -> bool:
    """True where numpy's math functions of :data:`PROBED` give libm's floats on every probed argument."""
    return not any(numpy_libm_mismatches(samples).values())
