from __future__ import annotations

import os
import sys

import pytest


def _cpu_flags() -> set[str]:
    """The CPU's feature flags (Linux's /proc/cpuinfo; empty elsewhere)."""
    try:
        with open("/proc/cpuinfo") as cpuinfo:
            return next((set(line.split(":", 1)[1].split()) for line in cpuinfo if line.startswith("flags")), set())
    except OSError:
        return set()


# Headless rendering: pygame draws real frames only when SDL_VIDEODRIVER is unset.
os.environ.pop("SDL_VIDEODRIVER", None)

# One thread per test worker: pytest-xdist runs one worker per core, and torch's (or OpenMP's) own
# threads on top of that oversubscribe the cores (the planner tests take about 2.7x as long on 2 cores).
# Before torch is imported; a test that needs more threads sets them itself.
if "PYTEST_XDIST_WORKER" in os.environ:
    for variable in ("OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(variable, "1")

# The compiled traffic core (numba: libm's pow, atan2, asin, ...) reproduces the python backend
# (highway-env: numpy's) float for float where numpy's math functions are libm's. On CPUs with AVX-512,
# numpy dispatches some of them (power, arctan2, arcsin, ...) to its X86_V4 loops, which differ from
# libm in the last bit, and the two backends' trajectories drift apart by about 1e-9 in 100 steps. The
# tests that pin the backends' identity therefore run with numpy's AVX-512 dispatch off; it must be
# set before numpy is imported (docs/performance.md, "Bit for bit, and on which CPUs").
if "avx512f" in _cpu_flags() and "numpy" not in sys.modules:
    os.environ.setdefault("NPY_DISABLE_CPU_FEATURES", "X86_V4")


def pytest_report_header(config):
    """Says whether numpy's math functions are libm's here (the backend-identity tests need it)."""
    from rift_env.sim.numerics import numpy_math_is_libm

    return f"numpy's math functions are libm's: {numpy_math_is_libm()}"


@pytest.fixture(scope="session")
def scenario():
    from rift_env.config import IntersectionConfig
    from rift_env.scenario.intersection import IntersectionScenario

    return IntersectionScenario.build(IntersectionConfig())


def pytest_sessionstart(session):
    """Compile the traffic core's numba kernels once, in the process that starts the test workers: with
    an empty cache (a fresh clone) every worker, and every env-worker process a test spawns, would
    otherwise compile them again (about 45 s of CPU each) until one of them has written the cache."""
    if hasattr(session.config, "workerinput") or session.config.option.collectonly:
        return
    import rift_env

    env = rift_env.parallel_env(traffic_backend="compiled", num_vehicles=8)
    env.reset(seed=0)
    for _ in range(3):
        if not env.agents:
            break
        env.step({agent: env.action_space(agent).sample() for agent in env.agents})
    env.close()
