from __future__ import annotations

import os

import pytest

# Headless rendering: pygame draws real frames only when SDL_VIDEODRIVER is unset.
os.environ.pop("SDL_VIDEODRIVER", None)


@pytest.fixture(scope="session")
def scenario():
    from rift_env.config import IntersectionConfig
    from rift_env.scenario.intersection import IntersectionScenario

    return IntersectionScenario.build(IntersectionConfig())
