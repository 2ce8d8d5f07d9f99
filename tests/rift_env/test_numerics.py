"""The probe of numpy's math functions against libm's (``rift_env.sim.numerics``)."""

import math

import numpy as np

from rift_env.sim import numerics


def test_the_test_session_runs_numpy_with_libms_floats():
    """The backend-identity tests (test_backends, test_traffic_core, test_idm_profile) need numpy's math
    functions to be libm's; tests/conftest.py turns numpy's AVX-512 dispatch off where the CPU has it."""
    assert numerics.numpy_math_is_libm(), numerics.numpy_libm_mismatches()


def test_a_function_one_ulp_off_libm_is_counted_on_every_argument(monkeypatch):
    def sin_one_ulp_up(x):
        return np.nextafter(np.sin(x), np.inf)

    probed = {"sin": (np.sin, math.sin, 1), "sin_up": (sin_one_ulp_up, math.sin, 1)}
    monkeypatch.setattr(numerics, "PROBED", probed)
    assert numerics.numpy_libm_mismatches(64) == {"sin": 0, "sin_up": 64}
    assert not numerics.numpy_math_is_libm(64)
