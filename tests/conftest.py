from __future__ import annotations

import os

import pytest

# Headless rendering: pygame draws real frames only when SDL_VIDEODRIVER is unset.
os.environ.pop("SDL_VIDEODRIVER", None)

# One thread per test worker: pytest-xdist runs one worker per core, and torch's (or OpenMP's) own
# threads on top of that oversubscribe the cores (the planner tests take about 2.7x as long on 2 cores).
# Before torch is imported; a test that needs more threads sets them itself.
if "PYTEST_XDIST_WORKER" in os.environ:
    for variable in ("OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(variable, "1")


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
